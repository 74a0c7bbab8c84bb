// handrig-annotate: the Qt6 annotation tool over a session's six least-occluded views (docs/annotator.md).
#pragma once

namespace handrig {

// handrig-annotate --catalog PATH --session NAME [--sequence NAME] [--frame N] [--annotator NAME]
//                  [--screenshot PNG] [--script FILE]
int RunAnnotate(int argc, char** argv);

}  // namespace handrig
