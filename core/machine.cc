#include "core/machine.h"

#include <sched.h>

#include <algorithm>
#include <thread>

#include "core/error.h"

namespace handrig {

int AvailableCores() {
  cpu_set_t set;
  CPU_ZERO(&set);
  if (sched_getaffinity(0, sizeof(set), &set) == 0) {
    const int n = CPU_COUNT(&set);
    if (n > 0) return n;
  }
  return std::max(1u, std::thread::hardware_concurrency());
}

int MaxThreads() { return kThreadsPerCore * AvailableCores(); }

void CheckThreads(int value, const std::string& option) {
  if (value < 0) ThrowInput("{} {}: must not be negative (0: every core)", option, value);
  const int bound = MaxThreads();
  if (value > bound)
    ThrowInput("{} {}: at most {} ({} per core; this machine has {} core(s) available to this process; 0 uses every "
               "core)",
               option, value, bound, kThreadsPerCore, AvailableCores());
}

}  // namespace handrig
