#include "tests/footage/footage_util.h"

#include <sys/wait.h>
#include <unistd.h>

#include <stdexcept>

namespace handrig::test {

cv::Mat FootageFrame(int index, int width, int height, int channels) {
  cv::Mat frame(height, width, channels == 1 ? CV_8UC1 : CV_8UC3);
  cv::RNG rng(4321 + index);
  rng.fill(frame, cv::RNG::UNIFORM, 0, 256);
  for (int y = 0; y < height; ++y)
    for (int x = 0; x < width / 2; ++x) frame.ptr(y)[x * channels] = static_cast<uint8_t>((x + y + 7 * index) & 255);
  return frame;
}

void WriteFootage(const std::filesystem::path& path, const VideoWriterOptions& options, int n) {
  VideoWriter writer(path, options);
  for (int i = 0; i < n; ++i) writer.Write(FootageFrame(i, options.width, options.height, options.channels));
  writer.Close();
}

void WriteFootageAndCrash(const std::filesystem::path& path, const VideoWriterOptions& options, int n) {
  const pid_t pid = fork();
  if (pid < 0) throw std::runtime_error("fork failed");
  if (pid == 0) {
    int code = 0;
    try {
      auto* writer = new VideoWriter(path, options);  // never closed nor destroyed: the process just ends
      for (int i = 0; i < n; ++i) writer->Write(FootageFrame(i, options.width, options.height, options.channels));
    } catch (...) {
      code = 3;
    }
    _exit(code);
  }
  int status = 0;
  waitpid(pid, &status, 0);
  if (!WIFEXITED(status) || WEXITSTATUS(status) != 0) throw std::runtime_error("the writer child failed");
}

bool SameImage(const cv::Mat& a, const cv::Mat& b) {
  return a.size() == b.size() && a.type() == b.type() && cv::norm(a, b, cv::NORM_INF) == 0;
}

}  // namespace handrig::test
