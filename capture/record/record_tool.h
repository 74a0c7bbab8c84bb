// handrig-record: record a rig (`record`), check a rig config (`check`), register a crashed recording
// (`recover DIR`) and register recorded or synthetic footage for offline replay (`replay --session DIR`).
#pragma once

namespace handrig {

int RunRecord(int argc, char** argv);

}  // namespace handrig
