// A progress bar with rate and time left on a terminal; periodic log lines otherwise.
#pragma once

#include <atomic>
#include <chrono>
#include <cstdint>
#include <mutex>
#include <string>

namespace handrig {

class Progress {
 public:
  Progress(std::string label, int64_t total, std::string unit = "items");
  ~Progress();
  Progress(const Progress&) = delete;
  Progress& operator=(const Progress&) = delete;

  // Thread-safe.
  void Add(int64_t n = 1);
  void Finish();
  int64_t done() const { return done_.load(); }
  double elapsed_s() const;

 private:
  void Draw(bool final);

  std::string label_;
  std::string unit_;
  int64_t total_;
  std::atomic<int64_t> done_{0};
  std::chrono::steady_clock::time_point start_;
  std::chrono::steady_clock::time_point last_draw_;
  std::mutex mutex_;
  bool tty_;
  bool finished_ = false;
};

}  // namespace handrig
