// Typed ids: a camera id cannot be passed where a frame id is expected.
#pragma once

#include <compare>
#include <cstdint>
#include <functional>

namespace handrig {

template <typename Tag>
struct Id {
  int64_t value = -1;
  constexpr Id() = default;
  constexpr explicit Id(int64_t v) : value(v) {}
  constexpr bool valid() const { return value >= 0; }
  constexpr auto operator<=>(const Id&) const = default;
};

using session_id_t = Id<struct SessionTag>;
using camera_id_t = Id<struct CameraTag>;
using calibration_id_t = Id<struct CalibrationTag>;
using recording_id_t = Id<struct RecordingTag>;
using sequence_id_t = Id<struct SequenceTag>;
using frame_id_t = Id<struct FrameTag>;
using model_id_t = Id<struct ModelTag>;
using run_id_t = Id<struct RunTag>;

}  // namespace handrig

template <typename Tag>
struct std::hash<handrig::Id<Tag>> {
  size_t operator()(const handrig::Id<Tag>& id) const noexcept { return std::hash<int64_t>()(id.value); }
};
