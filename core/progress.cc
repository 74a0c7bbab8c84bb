#include "core/progress.h"

#include <spdlog/spdlog.h>
#include <unistd.h>

#include <cstdio>

namespace handrig {

namespace {
std::string FormatSeconds(double s) {
  if (!(s >= 0) || s > 1e7) return "--:--";
  const int total = static_cast<int>(s + 0.5);
  char buf[32];
  if (total >= 3600) std::snprintf(buf, sizeof(buf), "%d:%02d:%02d", total / 3600, total / 60 % 60, total % 60);
  else std::snprintf(buf, sizeof(buf), "%02d:%02d", total / 60, total % 60);
  return buf;
}
}  // namespace

Progress::Progress(std::string label, int64_t total, std::string unit)
    : label_(std::move(label)), unit_(std::move(unit)), total_(total), start_(std::chrono::steady_clock::now()),
      last_draw_(start_), tty_(isatty(STDERR_FILENO) != 0) {}

Progress::~Progress() { Finish(); }

double Progress::elapsed_s() const {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
}

void Progress::Add(int64_t n) {
  done_ += n;
  const auto now = std::chrono::steady_clock::now();
  const auto interval = tty_ ? std::chrono::milliseconds(200) : std::chrono::milliseconds(5000);
  if (now - last_draw_ < interval) return;
  std::unique_lock lock(mutex_, std::try_to_lock);
  if (!lock.owns_lock() || finished_ || now - last_draw_ < interval) return;
  last_draw_ = now;
  Draw(false);
}

void Progress::Finish() {
  std::lock_guard lock(mutex_);
  if (finished_) return;
  finished_ = true;
  // Short jobs finish silently; long ones end with a final line.
  if (elapsed_s() > 1.0) Draw(true);
}

void Progress::Draw(bool final) {
  const int64_t done = done_.load();
  const double t = elapsed_s();
  const double rate = t > 0 ? done / t : 0;
  const double left = rate > 0 && total_ > 0 ? (total_ - done) / rate : -1;
  const double frac = total_ > 0 ? std::min(1.0, static_cast<double>(done) / total_) : 0;
  if (tty_) {
    constexpr int kWidth = 30;
    const int filled = static_cast<int>(frac * kWidth);
    std::string bar(filled, '#');
    bar.resize(kWidth, '.');
    std::fprintf(stderr, "\r%s [%s] %3.0f%% %lld/%lld %s, %.0f/s, %s left   %s", label_.c_str(), bar.c_str(),
                 frac * 100, static_cast<long long>(done), static_cast<long long>(total_), unit_.c_str(), rate,
                 FormatSeconds(left).c_str(), final ? "\n" : "");
    std::fflush(stderr);
  } else {
    spdlog::info("{}: {}/{} {} ({:.0f}%), {:.0f}/s, {} {}", label_, done, total_, unit_, frac * 100, rate,
                 final ? "took" : "left", FormatSeconds(final ? t : left));
  }
}

}  // namespace handrig
