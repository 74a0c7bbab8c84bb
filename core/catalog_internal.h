// Internal to core/: the RAII prepared statement and SQLite error mapping used by the catalogue's code.
// Modules never include this; core files that add catalogue queries (core/catalog_*.cc) do.
#pragma once

#include <sqlite3.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "core/catalog.h"
#include "core/catalog_postgres.h"
#include "core/error.h"

namespace handrig {

// The blob contract (docs/catalogue.md): each blob column's size, checked by `handrig-catalog check`.
struct BlobRule {
  const char* table;
  const char* column;
  int64_t bytes;  // exact size; -1: multiple of `unit`
  int64_t unit;
  bool nullable;
};
std::span<const BlobRule> BlobRules();

// Tables whose `name` column holds names CheckName accepts (session, camera, sequence, model), with their keys:
// checked by `handrig-catalog check` on both engines.
struct NamedTable {
  const char* table;
  const char* key;
};
inline constexpr NamedTable kNamedTables[] = {
    {"sessions", "session_id"}, {"cameras", "camera_id"}, {"sequences", "sequence_id"}, {"models", "model_id"}};

// Columns of names people type (annotators; a take's category), checked against the text rule
// (core/safe_text.h TextNameProblem) by `handrig-catalog check` on both engines.
struct TextColumn {
  const char* table;
  const char* key;
  const char* column;
  bool may_be_empty;
};
inline constexpr TextColumn kTextNameColumns[] = {{"annotations", "annotation_id", "annotator", false},
                                                  {"frame_claims", "frame_id", "annotator", false},
                                                  {"frame_status", "frame_id", "annotator", false},
                                                  {"view_choices", "frame_id", "annotator", false},
                                                  {"sequences", "sequence_id", "category", true}};

// A table's primary key columns (every table of the schema has one, of integers).
const std::vector<std::string>& PrimaryKeyColumns(const std::string& table);

// Maps an SQLite result code to InputError (corrupt, full, busy, constraint, I/O) or Bug.
[[noreturn]] void ThrowSqlite(sqlite3* db, int rc, const std::filesystem::path& path, const char* context);

template <typename T>
std::vector<T> BlobTo(const void* data, int bytes) {
  std::vector<T> out(bytes / sizeof(T));
  // Not for bytes > 0 alone: a blob shorter than one value gives no element and no buffer (fuzz_catalog_blobs).
  if (!out.empty()) std::memcpy(out.data(), data, out.size() * sizeof(T));
  return out;
}

// A prepared statement from the cache, reset and unbound when it goes out of scope. The same SQL runs on both
// backends: on PostgreSQL it is translated once (core/catalog_postgres.h) and bound in binary.
class Statement {
 public:
  Statement(const Catalog& catalog, const char* sql) : catalog_(catalog), sql_(sql) {
    if (catalog.pg_) {
      catalog.Reconnect();
      pg_ = catalog.PreparePg(sql);
    } else {
      stmt_ = catalog.Prepare(sql);
    }
  }
  // A statement of SQL built at run time (the cache keys on the text's address, which a later text may reuse):
  // prepared for this object alone and finalized with it.
  enum UncachedTag { kUncached };
  Statement(const Catalog& catalog, const char* sql, UncachedTag) : catalog_(catalog), sql_(sql), owned_(true) {
    if (catalog.pg_) {
      owned_pg_ = std::make_unique<PgStatement>(*catalog.pg_, sql);
      pg_ = owned_pg_.get();
      return;
    }
    const int rc = sqlite3_prepare_v2(catalog.handle(), sql, -1, &stmt_, nullptr);
    if (rc != SQLITE_OK) {
      sqlite3_finalize(stmt_);
      ThrowSqlite(catalog.handle(), rc, catalog.path(), "preparing a statement");
    }
  }
  ~Statement() {
    if (pg_) {
      pg_->Reset();
      return;
    }
    if (owned_) {
      sqlite3_finalize(stmt_);
      return;
    }
    sqlite3_reset(stmt_);
    sqlite3_clear_bindings(stmt_);
  }
  Statement(const Statement&) = delete;
  Statement& operator=(const Statement&) = delete;

  Statement& Bind(int i, int64_t v) {
    if (pg_) return pg_->BindInt(i, v), *this;
    return Check(sqlite3_bind_int64(stmt_, i, v));
  }
  Statement& Bind(int i, int v) { return Bind(i, static_cast<int64_t>(v)); }
  Statement& Bind(int i, double v) {
    if (!std::isfinite(v)) return BindNull(i);
    if (pg_) return pg_->BindReal(i, v), *this;
    return Check(sqlite3_bind_double(stmt_, i, v));
  }
  Statement& Bind(int i, const std::string& v) {
    if (pg_) return pg_->BindText(i, v), *this;
    return Check(sqlite3_bind_text(stmt_, i, v.data(), static_cast<int>(v.size()), SQLITE_TRANSIENT));
  }
  Statement& Bind(int i, const char* v) { return Bind(i, std::string(v)); }
  template <typename Tag>
  Statement& Bind(int i, Id<Tag> id) { return Bind(i, id.value); }
  template <typename T>
  Statement& Bind(int i, const std::optional<T>& v) {
    if (!v) return BindNull(i);
    return Bind(i, *v);
  }
  Statement& BindNull(int i) {
    if (pg_) return pg_->BindNull(i), *this;
    return Check(sqlite3_bind_null(stmt_, i));
  }
  Statement& BindBlob(int i, const void* data, size_t bytes) {
    if (pg_) return pg_->BindBlob(i, data, bytes), *this;
    // SQLITE_STATIC is safe: the statement is stepped before the caller's data goes away.
    return Check(sqlite3_bind_blob(stmt_, i, bytes ? data : "", static_cast<int>(bytes), SQLITE_STATIC));
  }
  template <typename C>
  Statement& BindArray(int i, const C& c) { return BindBlob(i, c.data(), c.size() * sizeof(c[0])); }

  // Steps once: true when a row is available.
  bool Step() {
    if (pg_) return pg_->Step();
    const int rc = sqlite3_step(stmt_);
    if (rc == SQLITE_ROW) return true;
    if (rc == SQLITE_DONE) return false;
    ThrowSqlite(catalog_.handle(), rc, catalog_.path(), sql_context().c_str());
  }
  void Run() {
    while (Step()) {
    }
    if (pg_) pg_->ResetRows();
    else sqlite3_reset(stmt_);
  }
  void Reset() {
    if (pg_) return pg_->Reset();
    sqlite3_reset(stmt_);
    sqlite3_clear_bindings(stmt_);
  }

  bool IsNull(int col) const {
    if (pg_) return pg_->IsNull(col);
    return sqlite3_column_type(stmt_, col) == SQLITE_NULL;
  }
  int64_t Int(int col) const { return pg_ ? pg_->Int(col) : sqlite3_column_int64(stmt_, col); }
  double Real(int col) const { return pg_ ? pg_->Real(col) : sqlite3_column_double(stmt_, col); }
  std::string Text(int col) const {
    const std::string_view b = Bytes(col);
    return std::string(b.data() ? b.data() : "", b.size());
  }
  std::optional<double> OptReal(int col) const { return IsNull(col) ? std::nullopt : std::optional(Real(col)); }
  // A row's shape, for code that reads any table (handrig-catalog copy): the number of columns, each one's name,
  // and the kind of one value (NULL, integer, real, text, blob).
  enum class Kind { kNull, kInt, kReal, kText, kBlob };
  int ColumnCount() const { return pg_ ? pg_->ColumnCount() : sqlite3_column_count(stmt_); }
  std::string ColumnName(int col) const {
    if (pg_) return pg_->ColumnName(col);
    const char* n = sqlite3_column_name(stmt_, col);
    return n ? n : "";
  }
  Kind KindOf(int col) const {
    if (pg_) return static_cast<Kind>(pg_->KindOf(col));
    switch (sqlite3_column_type(stmt_, col)) {
      case SQLITE_INTEGER:
        return Kind::kInt;
      case SQLITE_FLOAT:
        return Kind::kReal;
      case SQLITE_TEXT:
        return Kind::kText;
      case SQLITE_BLOB:
        return Kind::kBlob;
      default:
        return Kind::kNull;
    }
  }
  std::string_view Raw(int col) const { return Bytes(col, KindOf(col) == Kind::kBlob); }
  std::optional<int64_t> OptInt(int col) const { return IsNull(col) ? std::nullopt : std::optional(Int(col)); }
  // A variable-length blob of T; InputError when its size is not a whole number of values.
  template <typename T>
  std::vector<T> Blob(int col) const {
    const std::string_view b = Bytes(col, /*blob=*/true);
    if (b.size() % sizeof(T) != 0)
      ThrowInput("{}: a blob of {} bytes is not a whole number of {}-byte values (the blob contract, "
                 "docs/catalogue.md)", catalog_.path().string(), b.size(), sizeof(T));
    return BlobTo<T>(b.data(), static_cast<int>(b.size()));
  }
  // Copies a fixed-size blob into `out`; throws InputError when its size breaks the contract.
  template <typename C>
  void BlobInto(int col, C& out, const char* what) const {
    const std::string_view b = Bytes(col, /*blob=*/true);
    const size_t want = out.size() * sizeof(out[0]);
    if (b.size() != want)
      ThrowInput("{}: {} blob has {} bytes, the contract says {}", catalog_.path().string(), what, b.size(), want);
    if (want) std::memcpy(out.data(), b.data(), want);
  }

 private:
  // A column's bytes: text, or (blob) the blob's.
  std::string_view Bytes(int col, bool blob = false) const {
    if (pg_) return pg_->Bytes(col);
    if (blob) {
      const void* p = sqlite3_column_blob(stmt_, col);
      return {static_cast<const char*>(p), static_cast<size_t>(sqlite3_column_bytes(stmt_, col))};
    }
    const auto* p = sqlite3_column_text(stmt_, col);
    if (!p) return {};
    return {reinterpret_cast<const char*>(p), static_cast<size_t>(sqlite3_column_bytes(stmt_, col))};
  }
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
  sqlite3_stmt* stmt_ = nullptr;
  PgStatement* pg_ = nullptr;
  const char* sql_;
  bool owned_ = false;
  std::unique_ptr<PgStatement> owned_pg_;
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
