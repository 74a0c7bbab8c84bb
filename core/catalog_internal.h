// Internal to core/: the RAII prepared statement and SQLite error mapping used by the catalogue's code.
// Modules never include this; core files that add catalogue queries (core/catalog_*.cc) do.
#pragma once

#include <sqlite3.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "core/catalog.h"
#include "core/error.h"

namespace handrig {

// Maps an SQLite result code to InputError (corrupt, full, busy, constraint, I/O) or Bug.
[[noreturn]] void ThrowSqlite(sqlite3* db, int rc, const std::filesystem::path& path, const char* context);

template <typename T>
std::vector<T> BlobTo(const void* data, int bytes) {
  std::vector<T> out(bytes / sizeof(T));
  // Not for bytes > 0 alone: a blob shorter than one value gives no element and no buffer (fuzz_catalog_blobs).
  if (!out.empty()) std::memcpy(out.data(), data, out.size() * sizeof(T));
  return out;
}

// A prepared statement from the cache, reset and unbound when it goes out of scope.
class Statement {
 public:
  Statement(const Catalog& catalog, const char* sql) : catalog_(catalog), stmt_(catalog.Prepare(sql)), sql_(sql) {}
  ~Statement() {
    sqlite3_reset(stmt_);
    sqlite3_clear_bindings(stmt_);
  }
  Statement(const Statement&) = delete;
  Statement& operator=(const Statement&) = delete;

  Statement& Bind(int i, int64_t v) { return Check(sqlite3_bind_int64(stmt_, i, v)); }
  Statement& Bind(int i, int v) { return Check(sqlite3_bind_int64(stmt_, i, v)); }
  Statement& Bind(int i, double v) {
    return std::isfinite(v) ? Check(sqlite3_bind_double(stmt_, i, v)) : Check(sqlite3_bind_null(stmt_, i));
  }
  Statement& Bind(int i, const std::string& v) {
    return Check(sqlite3_bind_text(stmt_, i, v.data(), static_cast<int>(v.size()), SQLITE_TRANSIENT));
  }
  Statement& Bind(int i, const char* v) { return Bind(i, std::string(v)); }
  template <typename Tag>
  Statement& Bind(int i, Id<Tag> id) { return Bind(i, id.value); }
  template <typename T>
  Statement& Bind(int i, const std::optional<T>& v) {
    if (!v) return Check(sqlite3_bind_null(stmt_, i));
    return Bind(i, *v);
  }
  Statement& BindBlob(int i, const void* data, size_t bytes) {
    // SQLITE_STATIC is safe: the statement is stepped before the caller's data goes away.
    return Check(sqlite3_bind_blob(stmt_, i, bytes ? data : "", static_cast<int>(bytes), SQLITE_STATIC));
  }
  template <typename C>
  Statement& BindArray(int i, const C& c) { return BindBlob(i, c.data(), c.size() * sizeof(c[0])); }

  // Steps once: true when a row is available.
  bool Step() {
    const int rc = sqlite3_step(stmt_);
    if (rc == SQLITE_ROW) return true;
    if (rc == SQLITE_DONE) return false;
    ThrowSqlite(catalog_.handle(), rc, catalog_.path(), sql_context().c_str());
  }
  void Run() {
    while (Step()) {
    }
    sqlite3_reset(stmt_);
  }
  void Reset() {
    sqlite3_reset(stmt_);
    sqlite3_clear_bindings(stmt_);
  }

  bool IsNull(int col) const { return sqlite3_column_type(stmt_, col) == SQLITE_NULL; }
  int64_t Int(int col) const { return sqlite3_column_int64(stmt_, col); }
  double Real(int col) const { return sqlite3_column_double(stmt_, col); }
  std::string Text(int col) const {
    const auto* p = sqlite3_column_text(stmt_, col);
    return p ? std::string(reinterpret_cast<const char*>(p), sqlite3_column_bytes(stmt_, col)) : std::string();
  }
  std::optional<double> OptReal(int col) const { return IsNull(col) ? std::nullopt : std::optional(Real(col)); }
  std::optional<int64_t> OptInt(int col) const { return IsNull(col) ? std::nullopt : std::optional(Int(col)); }
  // A variable-length blob of T; InputError when its size is not a whole number of values.
  template <typename T>
  std::vector<T> Blob(int col) const {
    const int bytes = sqlite3_column_bytes(stmt_, col);
    if (bytes % sizeof(T) != 0)
      ThrowInput("{}: a blob of {} bytes is not a whole number of {}-byte values (the blob contract, "
                 "docs/catalogue.md)", catalog_.path().string(), bytes, sizeof(T));
    return BlobTo<T>(sqlite3_column_blob(stmt_, col), bytes);
  }
  // Copies a fixed-size blob into `out`; throws InputError when its size breaks the contract.
  template <typename C>
  void BlobInto(int col, C& out, const char* what) const {
    const int bytes = sqlite3_column_bytes(stmt_, col);
    const size_t want = out.size() * sizeof(out[0]);
    if (static_cast<size_t>(bytes) != want)
      ThrowInput("{}: {} blob has {} bytes, the contract says {}", catalog_.path().string(), what, bytes, want);
    if (bytes) std::memcpy(out.data(), sqlite3_column_blob(stmt_, col), want);
  }

 private:
  Statement& Check(int rc) {
    if (rc != SQLITE_OK) ThrowSqlite(catalog_.handle(), rc, catalog_.path(), sql_context().c_str());
    return *this;
  }
  std::string sql_context() const {
    std::string s(sql_);
    const size_t cut = s.find_first_of("(\n");
    return "running '" + s.substr(0, std::min<size_t>(cut, 60)) + "'";
  }

  const Catalog& catalog_;
  sqlite3_stmt* stmt_;
  const char* sql_;
};

// A keypoints2d row from a statement whose columns 0-3 are frame_id, camera_id, source, points.
inline Keypoints2dRow ReadKeypoints2dRow(const Statement& st) {
  Keypoints2dRow r;
  r.frame = frame_id_t(st.Int(0));
  r.camera = camera_id_t(st.Int(1));
  r.source = static_cast<KeypointSource>(st.Int(2));
  st.BlobInto(3, r.points, "keypoints2d.points");
  return r;
}

}  // namespace handrig
