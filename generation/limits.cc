#include "generation/limits.h"

#include <sched.h>
#include <unistd.h>
#include <zip.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <memory>
#include <sstream>
#include <thread>
#include <vector>

#include "core/error.h"
#include "core/paths.h"

namespace handrig {

int UsableCores() {
  cpu_set_t set;
  CPU_ZERO(&set);
  if (sched_getaffinity(0, sizeof(set), &set) == 0) {
    const int n = CPU_COUNT(&set);
    if (n > 0) return n;
  }
  return static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
}

namespace {

// The first number of a one-line file ("max" or missing: -1).
int64_t ReadCgroupNumber(const char* path) {
  std::ifstream in(path);
  std::string word;
  if (!(in >> word) || word == "max") return -1;
  try {
    return std::stoll(word);
  } catch (const std::exception&) {
    return -1;
  }
}

// A key's number in a "key value" file such as memory.stat (-1: missing).
int64_t ReadStat(const char* path, const std::string& wanted) {
  std::ifstream in(path);
  std::string key;
  int64_t value = 0;
  while (in >> key >> value) {
    if (key == wanted) return value;
  }
  return -1;
}

}  // namespace

int64_t AvailableMemoryBytes() {
  int64_t available = -1;
  std::ifstream meminfo("/proc/meminfo");
  std::string key, unit;
  int64_t value = 0;
  while (meminfo >> key >> value >> unit) {
    if (key == "MemAvailable:") {
      available = value * 1024;
      break;
    }
  }
  if (available < 0) {
    const long pages = sysconf(_SC_AVPHYS_PAGES), size = sysconf(_SC_PAGESIZE);
    available = pages > 0 && size > 0 ? static_cast<int64_t>(pages) * size : int64_t{1} << 30;
  }
  // A cgroup's limit (v2, then v1) binds a container before the machine's memory does.
  // Its usage counts the page cache; the inactive part is reclaimed before the limit bites.
  int64_t limit = ReadCgroupNumber("/sys/fs/cgroup/memory.max");
  int64_t used = ReadCgroupNumber("/sys/fs/cgroup/memory.current");
  int64_t reclaimable = ReadStat("/sys/fs/cgroup/memory.stat", "inactive_file");
  if (limit < 0) {
    limit = ReadCgroupNumber("/sys/fs/cgroup/memory/memory.limit_in_bytes");
    used = ReadCgroupNumber("/sys/fs/cgroup/memory/memory.usage_in_bytes");
    reclaimable = ReadStat("/sys/fs/cgroup/memory/memory.stat", "total_inactive_file");
  }
  if (reclaimable > 0 && used > 0) used = std::max<int64_t>(0, used - reclaimable);
  if (limit > 0 && limit < (int64_t{1} << 60)) available = std::min(available, std::max<int64_t>(0, limit - used));
  return available;
}

std::string HumanBytes(double bytes) {
  const char* units[] = {"B", "kB", "MB", "GB", "TB", "PB", "EB"};
  int u = 0;
  while (bytes >= 1000 && u < 6) bytes /= 1000, ++u;
  if (u == 0) return fmt::format("{:.0f} {}", bytes, units[u]);
  return fmt::format("{:.1f} {}", bytes, units[u]);
}

int CheckThreads(int threads, std::string_view option) {
  const int cores = UsableCores();
  if (threads < 0) ThrowInput("{}: {} must not be negative (0 = every core)", option, threads);
  if (threads > cores) {
    ThrowInput("{}: {} is more than the {} cores this process may use (at most {}; 0 = every core)", option, threads,
               cores, cores);
  }
  return threads > 0 ? threads : cores;
}

void CheckMemory(std::string_view option, int64_t value, std::string_view unit, double bytes_each, double fixed,
                 std::string_view what) {
  const double available = static_cast<double>(AvailableMemoryBytes());
  const double need = bytes_each * static_cast<double>(value) + fixed;
  if (need <= available) return;
  const double most = bytes_each > 0 ? std::floor((available - fixed) / bytes_each) : 0;
  if (most < 1) {
    ThrowInput("{}: {} {} need about {} ({}); only {} of memory are available, too little for even 1", option, value,
               unit, HumanBytes(need), what, HumanBytes(available));
  }
  ThrowInput("{}: {} {} need about {} ({}); {} of memory are available: at most {}", option, value, unit,
             HumanBytes(need), what, HumanBytes(available), static_cast<int64_t>(most));
}

int64_t VerifyZipArchive(const std::filesystem::path& path, std::string_view what) {
  ExpectFile(path, std::string(what));
  int err = 0;
  // ZIP_CHECKCONS: the central directory must agree with every local header and the archive's size.
  std::unique_ptr<zip_t, int (*)(zip_t*)> zip(zip_open(path.c_str(), ZIP_RDONLY | ZIP_CHECKCONS, &err), zip_close);
  if (!zip) {
    zip_error_t error;
    zip_error_init_with_code(&error, err);
    const std::string reason = zip_error_strerror(&error);
    zip_error_fini(&error);
    ThrowInput(
        "{}: damaged {}: not a readable zip archive ({}); the file was truncated or changed after it was "
        "written",
        path.string(), what, reason);
  }
  const zip_int64_t n = zip_get_num_entries(zip.get(), 0);
  if (n <= 0) ThrowInput("{}: damaged {}: the archive has no entries", path.string(), what);
  std::vector<char> buffer(1 << 20);
  for (zip_int64_t i = 0; i < n; ++i) {
    const char* raw_name = zip_get_name(zip.get(), static_cast<zip_uint64_t>(i), ZIP_FL_ENC_RAW);
    const std::string name = raw_name != nullptr ? raw_name : fmt::format("#{}", i);
    std::unique_ptr<zip_file_t, int (*)(zip_file_t*)> file(zip_fopen_index(zip.get(), static_cast<zip_uint64_t>(i), 0),
                                                           zip_fclose);
    if (!file) {
      ThrowInput("{}: damaged {}: entry '{}' cannot be opened ({})", path.string(), what, name,
                 zip_strerror(zip.get()));
    }
    // libzip compares the CRC-32 of the bytes read with the directory's when the entry has been read to its end.
    while (true) {
      const zip_int64_t got = zip_fread(file.get(), buffer.data(), buffer.size());
      if (got == 0) break;
      if (got < 0) {
        const std::string reason = zip_error_strerror(zip_file_get_error(file.get()));
        ThrowInput("{}: damaged {}: entry '{}' fails its check ({}); the file was changed after it was written",
                   path.string(), what, name, reason);
      }
    }
  }
  return n;
}

}  // namespace handrig
