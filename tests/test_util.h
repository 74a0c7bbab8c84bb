// Shared test helpers: temporary folders, running executables, reading files.
#pragma once

#include <filesystem>
#include <string>

namespace handrig::test {

// A fresh folder under the system temp dir, removed when the object dies.
class TempDir {
 public:
  TempDir();
  ~TempDir();
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  const std::filesystem::path& path() const { return path_; }
  std::filesystem::path operator/(const std::string& name) const { return path_ / name; }

 private:
  std::filesystem::path path_;
};

// The build folder's bin/ (where the executables live) and the source root.
std::filesystem::path BinDir();
std::filesystem::path SourceDir();

// Runs a shell command, returns its exit status; stdout+stderr go to *output when given.
int Run(const std::string& command, std::string* output = nullptr);

std::string ReadFile(const std::filesystem::path& path);

// The backend the catalogue tests tagged [backends] run on: SQLite by default; PostgreSQL when
// HANDRIG_TEST_BACKEND=postgresql (ctest's test_*_postgresql entries run them under pg_virtualenv, whose PG*
// variables name a throwaway server).
bool TestingPostgres();
// Where such a test keeps its catalogue: dir/name (SQLite), or the URI of a new, empty database on the server
// (PostgreSQL), whose name ends in `name` so that messages naming the catalogue name it on both.
std::string CatalogTarget(const TempDir& dir, const std::string& name = "c.db");
// Runs SQL on a catalogue behind its back (damage for tests): sqlite3 on a file, psql on a URI. 0 on success.
int ExecSql(const std::string& target, const std::string& sql, std::string* output = nullptr);
// Quotes a string for the shell: 'text' with every ' escaped.
std::string ShellQuote(const std::string& text);
void WriteFile(const std::filesystem::path& path, const std::string& bytes);

}  // namespace handrig::test
