// `handrig-generate`: train, sample, eval and info for the two-hand motion generator.
#pragma once

#include <filesystem>
#include <string>
#include <vector>

#include "generation/generator.h"

namespace handrig {

int RunGenerate(int argc, char** argv);

// Writes one sample as an NPZ with handrig-catalog export's keys and layout: fit_joints [F, 2, 21, 3]
// (metres), global_orient [F, 2, 3], hand_pose [F, 2, 45], transl [F, 2, 3], betas [F, 2, B].
void WriteMotionNpz(const std::filesystem::path& path, const float* joints, int frames,
                    const std::vector<std::array<HandParams, 2>>& hands);

// Writes a video (MJPEG in Matroska) of both skeletons seen from the front, the side and above, side by
// side; joints F x 42 x 3 in metres.
void WriteSkeletonVideo(const std::filesystem::path& path, const float* joints, int frames, double fps);

}  // namespace handrig
