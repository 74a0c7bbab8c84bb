#include "core/stop_signals.h"

#include <fmt/format.h>
#include <signal.h>

#include <atomic>
#include <csignal>
#include <cstdlib>
#include <cstring>

namespace handrig {

namespace {
std::atomic<int> g_signal{0};
void OnSignal(int signal) {
  int none = 0;
  g_signal.compare_exchange_strong(none, signal);  // the first signal is the one reported
}
}  // namespace

StopSignals::StopSignals() {
  g_signal = 0;
  old_int_ = std::signal(SIGINT, OnSignal);
  old_term_ = std::signal(SIGTERM, OnSignal);
}

StopSignals::~StopSignals() {
  std::signal(SIGINT, old_int_);
  std::signal(SIGTERM, old_term_);
}

int PendingStopSignal() { return g_signal.load(std::memory_order_relaxed); }

std::string SignalName(int signal) {
  if (signal == SIGINT) return "SIGINT";
  if (signal == SIGTERM) return "SIGTERM";
  return fmt::format("signal {}", signal);
}

void TestSignalAfterBatch(int64_t batches_committed) {
  static const char* spec = std::getenv("HANDRIG_TEST_SIGNAL_AFTER_BATCHES");
  if (!spec || !*spec) return;
  char* end = nullptr;
  const long long n = std::strtoll(spec, &end, 10);
  if (n != batches_committed || *end != ':') return;
  const char* name = end + 1;
  const int signal = !std::strcmp(name, "INT")    ? SIGINT
                     : !std::strcmp(name, "TERM") ? SIGTERM
                     : !std::strcmp(name, "KILL") ? SIGKILL
                                                  : 0;
  if (signal) ::raise(signal);
}

}  // namespace handrig
