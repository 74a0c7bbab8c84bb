// Internal to core/: the catalogue's PostgreSQL backend (libpq). A small RAII layer over PGconn and PGresult, the
// translation of the catalogue's SQL (written once, in SQLite's spelling where the two dialects agree) into
// PostgreSQL's, and what differs per engine: the schema's types, the meta table that holds the schema version,
// the write lock, bulk COPY. Nothing of libpq leaves core/ (docs/team.md, docs/catalogue.md).
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

struct pg_conn;
struct pg_result;

namespace handrig {

class Catalog;
struct CheckReport;

// True for what libpq takes as a connection URI: postgresql://... or postgres://...
bool IsPostgresUri(std::string_view target);
// The URI with any password replaced by "****" (user:secret@host and ?password=...): what logs and messages show.
std::string MaskPostgresUri(std::string_view uri);

// One row set of a statement, in libpq's binary result format.
struct PgResultDeleter {
  void operator()(pg_result* r) const;
};
using PgResult = std::unique_ptr<pg_result, PgResultDeleter>;

class PgConnection {
 public:
  // Connects; InputError naming the server (host:port, the database) and what failed: unreachable within the
  // connect timeout (HANDRIG_PG_CONNECT_TIMEOUT_S, default 10 s, unless the URI sets connect_timeout), a wrong
  // password, a missing database or role.
  PgConnection(const std::string& uri, bool read_only);
  ~PgConnection();
  PgConnection(const PgConnection&) = delete;
  PgConnection& operator=(const PgConnection&) = delete;

  const std::string& display() const { return display_; }  // the masked URI
  std::string server() const;                               // "host:port/database"
  pg_conn* conn() const { return conn_; }

  // Runs SQL (one or more statements, no parameters); InputError on failure naming `context`.
  void Exec(const std::string& sql, const char* context) const;
  // Runs one statement and returns its result (ok or tuples); InputError otherwise.
  PgResult Query(const std::string& sql, const char* context) const;
  // Throws the InputError (or Bug) a failed result means, naming the catalogue and `context`.
  [[noreturn]] void Fail(const pg_result* r, const std::string& context) const;

  // Outside a transaction: reconnects when the server went away since (true when it did); CatalogOffline when
  // it cannot be reached.
  bool EnsureConnected();

  // Named server-side statement for (sql, parameter types), prepared on first use.
  const std::string& Prepared(const std::string& sql, const std::vector<unsigned>& types) const;
  // A table's columns in their order (read once per connection).
  const std::vector<std::string>& Columns(const std::string& table) const;

  int transaction_depth = 0;   // kept by Catalog::Transaction
  int64_t last_changes = 0;    // rows the last statement changed (INSERT/UPDATE/DELETE)
  int64_t last_insert_id = 0;  // RETURNING of the last INSERT into a table with an id column

 private:
  pg_conn* conn_ = nullptr;
  std::string display_;
  bool read_only_ = false;
  mutable std::map<std::string, std::string> prepared_;
  mutable std::map<std::string, std::vector<std::string>> columns_;
};

// A statement of the catalogue on PostgreSQL: binds in binary, runs on the first Step, then walks the rows.
class PgStatement {
 public:
  PgStatement(PgConnection& connection, const char* sql);

  void BindNull(int i);
  void BindInt(int i, int64_t v);
  void BindReal(int i, double v);
  void BindText(int i, std::string_view v);
  void BindBlob(int i, const void* data, size_t bytes);

  bool Step();
  void Reset();      // drops the rows and the bindings
  void ResetRows();  // drops the rows, keeps the bindings

  bool IsNull(int col) const;
  int64_t Int(int col) const;
  double Real(int col) const;
  std::string_view Bytes(int col) const;  // text or bytea, raw
  int ColumnCount() const;
  std::string ColumnName(int col) const;
  int KindOf(int col) const;  // as Statement::Kind: 0 NULL, 1 integer, 2 real, 3 text, 4 blob

 private:
  void Bind(int i, unsigned type, std::string value, bool null);
  void Execute();
  int64_t Int64At(int row) const;  // column 0 of `row`, an int8

  PgConnection& connection_;
  std::string sql_;  // translated
  std::string context_;
  bool returns_id_ = false;
  std::vector<unsigned> types_;
  std::vector<std::string> values_;
  std::vector<char> nulls_;
  PgResult result_;
  int row_ = -1;
  int rows_ = 0;
};

// The catalogue's SQL in PostgreSQL's spelling: ?N and ? parameters as $N, INSERT OR REPLACE / OR IGNORE as
// INSERT ... ON CONFLICT, and RETURNING of the id column for inserts into tables that have one.
std::string TranslateToPostgres(std::string_view sql, bool* returns_id = nullptr);
// A schema script (core/catalog_schema.h) in PostgreSQL's types: BIGINT, DOUBLE PRECISION, BYTEA, identity ids.
std::string PostgresSchema(std::string_view sqlite_schema);

// Schema version of the catalogue in the server's database; nullopt when the database holds no catalogue (no
// handrig_meta table). InputError when it holds other tables but no catalogue, or another application's.
std::optional<int> PostgresSchemaVersion(const PgConnection& connection, bool* other_tables);
// Creates or migrates the catalogue's tables under the write lock (the caller holds the transaction).
void MigratePostgres(PgConnection& connection, int from_version);
// The write lock every writing transaction takes (a transaction-scoped advisory lock: writers take turns, as on
// SQLite, so that a read-then-write of a transaction sees no other writer's change in between).
void LockPostgresForWriting(const PgConnection& connection);
// As LockPostgresForWriting, but gives up after `wait_ms`: false when another writer held it all that time.
bool TryLockPostgresForWriting(const PgConnection& connection, int wait_ms);

// Rows in COPY's binary format, every column of the table in its order (NULL where absent).
class PgCopyRows {
 public:
  PgCopyRows();
  PgCopyRows& Row(int fields);
  PgCopyRows& Int(int64_t v);
  PgCopyRows& OptInt(const std::optional<int64_t>& v);
  PgCopyRows& Null();
  PgCopyRows& Real(double v);  // NULL when not finite, as a bound double
  PgCopyRows& OptReal(const std::optional<double>& v) { return v ? Real(*v) : Null(); }
  PgCopyRows& Bytes(const void* data, size_t bytes);
  PgCopyRows& Text(const std::string& s) { return Bytes(s.data(), s.size()); }
  template <typename C>
  PgCopyRows& Array(const C& c) { return Bytes(c.data(), c.size() * sizeof(c[0])); }
  const std::string& data() const { return buf_; }
  int64_t rows() const { return rows_; }

 private:
  std::string buf_;
  int64_t rows_ = 0;
};
// INSERT OR REPLACE of many rows with COPY (the bulk paths: import, the frame map, 3D joints), inside the
// caller's transaction: straight into the table, or through a staging table when rows of the same key exist.
void UpsertByCopy(const PgConnection& connection, const std::string& table, const PgCopyRows& rows);
// `n` new values of a table's identity column, in order (ids for rows then written with COPY).
std::vector<int64_t> NextIdentityValues(const PgConnection& connection, const std::string& table,
                                        const std::string& column, size_t n);
struct Keypoints2dRow;
void CopyKeypoints2d(const PgConnection& connection, std::span<const Keypoints2dRow> rows);

// handrig-catalog check on PostgreSQL: the schema, the blob contract and the project's rules.
CheckReport CheckPostgresCatalog(const Catalog& catalog);

}  // namespace handrig
