#include "tests/test_util.h"

#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <random>
#include <sstream>
#include <stdexcept>

namespace handrig::test {

namespace fs = std::filesystem;

TempDir::TempDir() {
  std::random_device rd;
  for (int attempt = 0; attempt < 100; ++attempt) {
    const fs::path p = fs::temp_directory_path() / ("handrig-test-" + std::to_string(getpid()) + "-" +
                                                    std::to_string(rd() % 1000000));
    if (fs::create_directory(p)) {
      path_ = p;
      return;
    }
  }
  throw std::runtime_error("cannot create a temporary folder");
}

TempDir::~TempDir() {
  std::error_code ec;
  fs::remove_all(path_, ec);
}

fs::path BinDir() {
  const char* build = std::getenv("HANDRIG_BUILD_DIR");
  if (build) return fs::path(build) / "bin";
  return fs::current_path() / "build" / "bin";
}

fs::path SourceDir() {
  const char* src = std::getenv("HANDRIG_SOURCE_DIR");
  return src ? fs::path(src) : fs::current_path();
}

int Run(const std::string& command, std::string* output) {
  const std::string full = command + " 2>&1";
  FILE* pipe = popen(full.c_str(), "r");
  if (!pipe) return -1;
  std::string out;
  char buf[4096];
  size_t n;
  while ((n = fread(buf, 1, sizeof(buf), pipe)) > 0) out.append(buf, n);
  const int status = pclose(pipe);
  if (output) *output = out;
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

std::string ReadFile(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

void WriteFile(const fs::path& path, const std::string& bytes) {
  std::ofstream out(path, std::ios::binary);
  out << bytes;
}

bool TestingPostgres() {
  const char* b = std::getenv("HANDRIG_TEST_BACKEND");
  return b && std::string(b) == "postgresql";
}

std::string ShellQuote(const std::string& text) {
  std::string out = "'";
  for (char c : text) out += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return out + "'";
}

std::string CatalogTarget(const TempDir& dir, const std::string& name) {
  if (!TestingPostgres()) return (dir / name).string();
  static int counter = 0;
  const std::string db = "hr" + std::to_string(getpid()) + "n" + std::to_string(++counter) + "_" + name;
  std::string out;
  if (Run("createdb " + ShellQuote(db), &out) != 0)
    throw std::runtime_error("createdb " + db + " failed (is a PostgreSQL server in PG* of the environment?): " + out);
  return "postgresql:///" + db;
}

int ExecSql(const std::string& target, const std::string& sql, std::string* output) {
  if (target.rfind("postgresql://", 0) == 0)
    return Run("psql -q -v ON_ERROR_STOP=1 -d " + ShellQuote(target) + " -c " + ShellQuote(sql), output);
  return Run("sqlite3 " + ShellQuote(target) + " " + ShellQuote(sql), output);
}

}  // namespace handrig::test
