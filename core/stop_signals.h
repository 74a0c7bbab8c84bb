// SIGINT and SIGTERM for the stages that commit in batches (handrig-import, handrig-triangulate): a signal sets a
// flag that the stage reads before each batch; the batch is not written, the run is marked interrupted and the
// process exits 128 + the signal (130, 143), saying what the catalogue holds.
#pragma once

#include <cstdint>
#include <stdexcept>
#include <string>

namespace handrig {

// Installs the handlers for its lifetime (the previous ones come back afterwards); clears any earlier signal.
class StopSignals {
 public:
  StopSignals();
  ~StopSignals();
  StopSignals(const StopSignals&) = delete;
  StopSignals& operator=(const StopSignals&) = delete;

 private:
  void (*old_int_)(int);
  void (*old_term_)(int);
};

// The signal received since StopSignals was installed (SIGINT, SIGTERM), 0 when none (or none installed).
int PendingStopSignal();

// A stage stopped by a signal; the message says what the catalogue holds. Exit code 128 + signal.
class Interrupted : public std::runtime_error {
 public:
  Interrupted(int signal, const std::string& what) : std::runtime_error(what), signal_(signal) {}
  int signal() const { return signal_; }
  int exit_code() const { return 128 + signal_; }

 private:
  int signal_;
};

// "SIGINT", "SIGTERM", else "signal N".
std::string SignalName(int signal);

// Test hook, for tests of what a stopped stage leaves (docs/catalogue.md "Unfinished runs"): with
// HANDRIG_TEST_SIGNAL_AFTER_BATCHES=N:SIG in the environment (SIG one of INT, TERM, KILL), the stage sends itself
// that signal right after committing its N-th batch (N = 0: just before its first batch). Without the variable:
// nothing.
void TestSignalAfterBatch(int64_t batches_committed);

}  // namespace handrig
