// What the machine has, for bounding count-like options (threads) before any work: a value beyond the bound is
// refused naming the option, the value and the bound, never tried (100000 threads would hang or be killed).
#pragma once

#include <string>

namespace handrig {

// CPU cores this process may run on (its affinity mask; hardware_concurrency when that is unknown), at least 1.
int AvailableCores();

// The most worker threads an option may ask for: kThreadsPerCore per available core.
inline constexpr int kThreadsPerCore = 4;
int MaxThreads();

// `value` (0: every core) is within 0..MaxThreads(); InputError "<option> <value>: ..." otherwise.
void CheckThreads(int value, const std::string& option);

}  // namespace handrig
