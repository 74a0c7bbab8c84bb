// Test footage: frames that differ everywhere from their neighbours, written through VideoWriter.
#pragma once

#include <filesystem>
#include <opencv2/core.hpp>

#include "capture/video_io.h"

namespace handrig::test {

// Noise plus a gradient that moves with `index`.
cv::Mat FootageFrame(int index, int width, int height, int channels);

// Writes frames 0..n-1 and closes the file.
void WriteFootage(const std::filesystem::path& path, const VideoWriterOptions& options, int n);

// Writes frames 0..n-1 in a child process that then dies without closing the file (as kill -9 would
// leave it: no Matroska cues, no trailer).
void WriteFootageAndCrash(const std::filesystem::path& path, const VideoWriterOptions& options, int n);

bool SameImage(const cv::Mat& a, const cv::Mat& b);

}  // namespace handrig::test
