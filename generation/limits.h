// What the machine has, for bounding count-like options (threads, batch sizes, sample counts) before any
// work starts, and the checks of files and numbers the generator trusts: zip archives verified entry by
// entry (CRC-32) before libtorch reads them. No libtorch here: stages and tests may include it.
#pragma once

#include <cstdint>
#include <filesystem>
#include <string>
#include <string_view>

namespace handrig {

// CPUs this process may run on (sched_getaffinity; hardware_concurrency when that fails), at least 1.
int UsableCores();
// Bytes of memory available to a new allocation without swapping: MemAvailable of /proc/meminfo, capped
// by what the cgroup's memory limit leaves (its usage less the inactive page cache) when one is set.
int64_t AvailableMemoryBytes();
// "9.8 GB", "512 MB", "3.1 TB": for messages.
std::string HumanBytes(double bytes);

// `threads` (0 = every usable core) when within 0..UsableCores(); InputError naming `option`, the value and
// the bound otherwise. Returns the thread count to use.
int CheckThreads(int threads, std::string_view option);
// InputError "<option>: <value> <unit> need about X (estimated ...); Y are available: at most N" when
// `bytes_each * value + fixed` exceeds the available memory. `what` says what was estimated.
void CheckMemory(std::string_view option, int64_t value, std::string_view unit, double bytes_each, double fixed,
                 std::string_view what);

// Reads every entry of the zip archive at `path` in full, so libzip checks each entry's CRC-32 (and the
// archive's directory) before anything trusts its bytes; InputError naming the file (and the entry) when it
// is not a zip archive, is truncated or an entry's bytes differ from what was written. `what` names the file's
// kind ("generator checkpoint"). Returns the number of entries.
int64_t VerifyZipArchive(const std::filesystem::path& path, std::string_view what);

}  // namespace handrig
