#include "core/catalog.h"
#include "core/catalog_rig.h"

#include <libpq-fe.h>
#include <sqlite3.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstring>
#include <ctime>
#include <fstream>
#include <set>
#include <unordered_map>

#include "core/catalog_check.h"
#include "core/catalog_internal.h"
#include "core/catalog_postgres.h"
#include "core/catalog_runs.h"
#include "core/catalog_schema.h"
#include "core/catalog_storage.h"
#include "core/error.h"
#include "core/paths.h"
#include "core/safe_text.h"

namespace handrig {

namespace fs = std::filesystem;

// ---------------------------------------------------------------------------------------------------
// Helpers

std::string NowUtc() {
  const std::time_t t = std::chrono::system_clock::to_time_t(std::chrono::system_clock::now());
  std::tm tm{};
  gmtime_r(&t, &tm);
  char buf[32];
  std::strftime(buf, sizeof(buf), "%Y-%m-%dT%H:%M:%SZ", &tm);
  return buf;
}

void CheckName(const std::string& name, const std::string& what) {
  if (name.empty() || name.size() > 64) ThrowInput("{} '{}': must be 1 to 64 characters", what, name);
  if (name[0] == '.' || name[0] == '-') ThrowInput("{} '{}': must not start with '.' or '-'", what, name);
  for (char c : name) {
    const bool ok = (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '_' ||
                    c == '-' || c == '.';
    if (!ok) ThrowInput("{} '{}': only letters, digits, '_', '-' and '.' are allowed", what, name);
  }
}

[[noreturn]] void ThrowSqlite(sqlite3* db, int rc, const fs::path& path, const char* context) {
  const std::string msg = db ? sqlite3_errmsg(db) : sqlite3_errstr(rc);
  switch (rc & 0xff) {
    case SQLITE_CORRUPT:
    case SQLITE_NOTADB:
      ThrowInput("{}: the catalogue is corrupt ({}) while {}", path.string(), msg, context);
    case SQLITE_FULL:
      ThrowInput("{}: {} while {}; nothing of this transaction was stored", path.string(),
                 StorageProblem(db, rc, path), context);
    case SQLITE_CONSTRAINT:
      ThrowInput("{}: {} violates the catalogue's constraints: {}", path.string(), context, msg);
    case SQLITE_BUSY:
    case SQLITE_LOCKED:
      ThrowInput("{}: the catalogue is busy (another process holds a write lock) while {}", path.string(), context);
    case SQLITE_READONLY:
    case SQLITE_IOERR:
    case SQLITE_CANTOPEN:
    case SQLITE_PERM:
      // A full disk or a file that cannot be written shows as an I/O error too: the errno says which.
      if (const std::string storage = StorageProblem(db, rc, path); !storage.empty())
        ThrowInput("{}: {} while {}; nothing of this transaction was stored", path.string(), storage, context);
      ThrowInput("{}: I/O error ({}) while {}", path.string(), msg, context);
    default:
      ThrowBug(fmt::format("{}: SQLite error {} ({}) while {}", path.string(), rc, msg, context));
  }
}

class Catalog::StatementCache {
 public:
  ~StatementCache() {
    for (auto& [sql, stmt] : map) sqlite3_finalize(stmt);
  }
  std::unordered_map<const char*, sqlite3_stmt*> map;
  std::unordered_map<const char*, std::unique_ptr<PgStatement>> pg;
};

// ---------------------------------------------------------------------------------------------------
// Opening

namespace {

// Problems a catalogue's schema has for its version (missing tables, tables of a later version, a version
// <= 0 over existing tables), and the first rows breaking the foreign keys, the blob contract or the
// project's rules (at most `limit` rows per check; 0: schema only). Defined with Catalog::Check below.
std::vector<std::string> SchemaProblems(sqlite3* db, int64_t version);
std::vector<std::string> ContentProblems(sqlite3* db, int limit, int64_t* blobs_checked);

// Inspects an existing file read-only; never writes. Returns true when it is an empty SQLite database.
// `check_contents` false (handrig-catalog check): corruption and damage are left to the caller to list.
bool ProbeExisting(const fs::path& path, bool check_contents) {
  std::error_code ec;
  if (!fs::is_regular_file(path, ec)) ThrowInput("{}: not a regular file", path.string());
  const auto size = fs::file_size(path, ec);
  if (ec) ThrowInput("{}: cannot read ({})", path.string(), ec.message());
  if (size == 0)
    ThrowInput("{}: empty file, not a handrig catalogue (left as it is; an init of handrig before issue 19 that "
               "failed leaves one: remove it and run init again)", path.string());
  char header[16] = {};
  {
    std::ifstream in(path, std::ios::binary);
    in.read(header, sizeof(header));
    if (!in) ThrowInput("{}: not a handrig catalogue (too short to be SQLite; left as it is)", path.string());
  }
  if (std::memcmp(header, "SQLite format 3\0", 16) != 0)
    ThrowInput("{}: not a handrig catalogue (not an SQLite database; left as it is)", path.string());

  // Read-only, as a published dataset can be read (a read-only file, folder or mount: core/catalog_storage.h).
  sqlite3* db = OpenCatalogForReading(path);
  auto pragma_int = [&](const char* sql) -> int64_t {
    sqlite3_stmt* st = nullptr;
    int r = sqlite3_prepare_v2(db, sql, -1, &st, nullptr);
    int64_t value = 0;
    if (r == SQLITE_OK) r = sqlite3_step(st);
    if (r == SQLITE_ROW) value = sqlite3_column_int64(st, 0);
    else if (r != SQLITE_DONE) {
      const std::string msg = sqlite3_errmsg(db);
      // A full disk or a file system that refuses a read is not damage in the file.
      const std::string storage = StorageProblem(db, r, path);
      sqlite3_finalize(st);
      sqlite3_close(db);
      if (!storage.empty()) ThrowInput("{}: cannot read the catalogue: {}; the file was left as it is", path.string(), storage);
      ThrowInput("{}: corrupt catalogue ({}); the file was left as it is", path.string(), msg);
    }
    sqlite3_finalize(st);
    return value;
  };
  // Every read below in one read transaction: another process migrating or writing between two of them
  // would otherwise make a consistent file look damaged (version 1 read before its commit, the v2 tables
  // after it). The first SELECT takes the snapshot (or, without WAL, a shared lock the writer waits for).
  sqlite3_exec(db, "BEGIN", nullptr, nullptr, nullptr);
  const int64_t tables = pragma_int("SELECT count(*) FROM sqlite_master");
  const int64_t app_id = pragma_int("PRAGMA application_id");
  const int64_t version = pragma_int("PRAGMA user_version");
  const int64_t page_count = pragma_int("PRAGMA page_count");
  const int64_t page_size = pragma_int("PRAGMA page_size");
  std::string check_result = "ok";
  const bool small = size < (64u << 20);
  if (small && tables > 0) {
    sqlite3_stmt* st = nullptr;
    int r = sqlite3_prepare_v2(db, "PRAGMA quick_check(1)", -1, &st, nullptr);
    if (r == SQLITE_OK) r = sqlite3_step(st);
    if (r == SQLITE_ROW) {
      check_result = reinterpret_cast<const char*>(sqlite3_column_text(st, 0));
    } else {
      check_result = sqlite3_errmsg(db);
      const std::string storage = StorageProblem(db, r, path);
      if (!storage.empty()) {
        sqlite3_finalize(st);
        sqlite3_close(db);
        ThrowInput("{}: cannot read the catalogue: {}; the file was left as it is", path.string(), storage);
      }
    }
    sqlite3_finalize(st);
  }
  // A handrig catalogue whose schema or rows are damaged (a dropped table, a version of 0 over existing
  // tables, rows of a deleted camera, blobs of the wrong size or type): the schema always, the rows (foreign
  // keys, blobs, rules: one row each) where quick_check runs too; `handrig-catalog check` scans everything.
  std::vector<std::string> damage;
  if (check_contents && check_result == "ok" && tables > 0 && app_id == kCatalogApplicationId &&
      version <= kCatalogSchemaVersion) {
    damage = SchemaProblems(db, version);
    if (damage.empty() && small) {
      int64_t unused = 0;
      damage = ContentProblems(db, 1, &unused);
    }
  }
  // The file's size is measured again inside the read transaction: a writer that checkpointed since the
  // first measurement has grown it to the page count this snapshot reads.
  const fs::path wal = path.string() + "-wal";
  const bool wal_has_data = fs::exists(wal, ec) && fs::file_size(wal, ec) > 0;
  const auto size_now = fs::file_size(path, ec);
  sqlite3_exec(db, "COMMIT", nullptr, nullptr, nullptr);
  sqlite3_close(db);
  if (!ec && !wal_has_data && static_cast<int64_t>(size_now) < page_count * page_size)
    ThrowInput("{}: corrupt catalogue (truncated: {} bytes, {} expected); the file was left as it is",
               path.string(), size_now, page_count * page_size);
  // quick_check also reports broken CHECK and NOT NULL constraints; `check` lists them with everything else.
  if (check_result != "ok" && check_contents)
    ThrowInput("{}: corrupt catalogue ({}); the file was left as it is", path.string(), check_result);
  if (tables == 0 && app_id == 0) return true;
  if (app_id != kCatalogApplicationId)
    ThrowInput("{}: an SQLite database but not a handrig catalogue (application_id {:#x}); left as it is",
               path.string(), app_id);
  if (version > kCatalogSchemaVersion)
    ThrowInput("{}: catalogue schema v{} is newer than this handrig understands (v{}); upgrade handrig. "
               "The file was left as it is", path.string(), version, kCatalogSchemaVersion);
  if (!damage.empty())
    ThrowInput("{}: damaged catalogue: {}{}; the file was left as it is (handrig-catalog check lists every "
               "problem)", path.string(), damage.front(),
               damage.size() > 1 ? fmt::format(" (and {} more)", damage.size() - 1) : std::string());
  return false;
}

}  // namespace

Catalog::Catalog(const fs::path& path, OpenMode mode) : path_(path), mode_(mode), cache_(new StatementCache) {
  if (IsPostgresUri(path.string())) {
    path_ = MaskPostgresUri(path.string());
    OpenPostgres(path.string());
    return;
  }
  std::error_code ec;
  // ":memory:" and URIs (tests, the fuzzer) are SQLite's own names, not files.
  const bool plain_file = !path.empty() && path != ":memory:" && path.string().rfind("file:", 0) != 0;
  // Something at the path that is not a regular file (a FIFO would block the probe's read; a directory, a
  // device, a link loop) is refused by name; a dangling link is not "no catalogue here" either.
  if (plain_file && fs::symlink_status(path, ec).type() != fs::file_type::not_found) ExpectFile(path, "--catalog");
  bool exists = plain_file && fs::exists(path, ec);
  if (plain_file && !exists && mode != OpenMode::kCreate)
    ThrowInput("{}: no catalogue here (create one with 'handrig-catalog init --catalog {}')", path.string(),
               path.string());
  if (plain_file && !exists && path.has_parent_path() && !fs::exists(path.parent_path()))
    ThrowInput("{}: folder {} does not exist", path.string(), path.parent_path().string());
  // A writer on a catalogue it cannot write (a published dataset: a read-only file, folder or mount) is told so
  // before anything is tried; readers open it read-only (core/catalog_storage.h).
  if (plain_file && mode != OpenMode::kReadOnly) {
    if (const std::string why = CatalogReadOnlyReason(path); !why.empty()) {
      if (!exists) ThrowInput("{}: cannot create the catalogue: read-only ({})", path.string(), why);
      ThrowInput("{}: the catalogue is read-only ({}); this command writes to it. Commands that only read "
                 "(handrig-catalog info, check, list, export) work on it",
                 path.string(), why);
    }
    // One file shared by machines over a network file system is not safe for SQLite (core/catalog_storage.h).
    const fs::path where = exists ? path : path.has_parent_path() ? path.parent_path() : fs::path(".");
    if (const std::string why = NetworkFileSystemProblem(where); !why.empty()) {
      if (!exists) ThrowInput("{}: cannot create the catalogue: {}", path.string(), why);
      ThrowInput("{}: refused for writing: {}", path.string(), why);
    }
  }
  if (exists) ProbeExisting(path, /*check_contents=*/true);

  auto configure = [&] {
    sqlite3_busy_timeout(db_, 15000);
    sqlite3_extended_result_codes(db_, 0);
    Exec("PRAGMA foreign_keys=ON");
    Exec("PRAGMA cache_size=-65536");  // 64 MiB page cache
  };
  // A new catalogue is made whole at a temporary name beside it and linked into place: a failed init (a full
  // disk) leaves nothing behind to block the next one, and two inits at once make one file.
  if (plain_file && !exists) {
    std::string tmp;
    const int fd = CreateTempBeside(path, &tmp);
    if (fd < 0) ThrowInput("{}: cannot create the catalogue: {}", path.string(), WriteErrorText(path, errno));
    close(fd);
    auto remove_tmp = [&] {
      for (const char* suffix : {"", "-journal", "-wal", "-shm"}) fs::remove(tmp + suffix, ec);
    };
    try {
      const int rc = sqlite3_open_v2(tmp.c_str(), &db_, SQLITE_OPEN_READWRITE | SQLITE_OPEN_NOMUTEX, nullptr);
      if (rc != SQLITE_OK) ThrowSqlite(db_, rc, path_, "creating the catalogue");
      configure();
      // Made with a rollback journal, which is gone once each transaction commits, then switched to WAL: the
      // file is complete on its own when it is renamed.
      Exec("PRAGMA journal_mode=DELETE");
      Migrate();
      Exec("PRAGMA journal_mode=WAL");
      cache_.reset(new StatementCache);
      const int close_rc = sqlite3_close(db_);
      db_ = nullptr;
      if (close_rc != SQLITE_OK) ThrowInput("{}: cannot create the catalogue (closing it failed)", path.string());
      if (fs::exists(tmp + "-wal", ec) && fs::file_size(tmp + "-wal", ec) > 0)
        ThrowInput("{}: cannot create the catalogue: its write-ahead log could not be merged ({} free on the "
                   "file system of {})",
                   path.string(), FreeSpaceText(tmp), fs::path(tmp).parent_path().string());
      if (link(tmp.c_str(), path.c_str()) != 0) {
        const int error = errno;
        if (error != EEXIST && (error == EPERM || error == ENOTSUP || error == EOPNOTSUPP) && !fs::exists(path, ec)) {
          // File systems without hard links: a plain rename (a concurrent init may win in between; then its
          // file is replaced by an equal empty catalogue).
          if (std::rename(tmp.c_str(), path.c_str()) != 0)
            ThrowInput("{}: cannot create the catalogue: {}", path.string(), WriteErrorText(path, errno));
        } else if (error != EEXIST) {
          ThrowInput("{}: cannot create the catalogue: {}", path.string(), WriteErrorText(path, error));
        }
        // EEXIST: another process made the catalogue meanwhile; it is opened below as an existing one.
      }
      remove_tmp();
    } catch (...) {
      cache_.reset(new StatementCache);
      if (db_) sqlite3_close(db_);
      db_ = nullptr;
      remove_tmp();
      throw;
    }
    exists = true;
    ProbeExisting(path, /*check_contents=*/true);
  }

  if (mode == OpenMode::kReadOnly && plain_file) {
    db_ = OpenCatalogForReading(path);
  } else {
    const int flags = mode == OpenMode::kReadOnly
                          ? SQLITE_OPEN_READONLY
                          : SQLITE_OPEN_READWRITE | (plain_file ? 0 : SQLITE_OPEN_CREATE | SQLITE_OPEN_URI);
    const int rc = sqlite3_open_v2(path.c_str(), &db_, flags | SQLITE_OPEN_NOMUTEX, nullptr);
    if (rc != SQLITE_OK) {
      const std::string msg = sqlite3_errmsg(db_);
      const std::string storage = StorageProblem(db_, rc, path);
      sqlite3_close(db_);
      db_ = nullptr;
      if (!storage.empty()) ThrowInput("{}: cannot open the catalogue: {}", path.string(), storage);
      ThrowInput("{}: cannot open catalogue ({})", path.string(), msg);
    }
  }
  configure();
  if (mode != OpenMode::kReadOnly) {
    Exec("PRAGMA journal_mode=WAL");
    Exec("PRAGMA synchronous=NORMAL");
    Exec("PRAGMA wal_autocheckpoint=8192");
    Migrate();
  }
}

Catalog::~Catalog() {
  cache_.reset();
  if (db_) sqlite3_close(db_);
}

void Catalog::OpenPostgres(const std::string& uri) {
  pg_ = std::make_unique<PgConnection>(uri, mode_ == OpenMode::kReadOnly);
  bool other_tables = false;
  const std::optional<int> version = PostgresSchemaVersion(*pg_, &other_tables);
  if (!version) {
    if (other_tables)
      ThrowInput("{}: the database holds tables but no handrig catalogue (no handrig_meta table); left as it is. "
                 "Give handrig a database of its own (docs/team.md)", path_.string());
    if (mode_ != OpenMode::kCreate)
      ThrowInput("{}: no catalogue in this database (create one with 'handrig-catalog init --catalog URI')",
                 path_.string());
  }
  if (version && *version > kCatalogSchemaVersion)
    ThrowInput("{}: catalogue schema v{} is newer than this handrig understands (v{}); upgrade handrig. "
               "The database was left as it is", path_.string(), *version, kCatalogSchemaVersion);
  if (mode_ != OpenMode::kReadOnly) Migrate();
}

void Catalog::Reconnect() const {
  // The server came back after it went away: a new session, LISTEN again; the change is reported as one.
  if (pg_ && transaction_depth_ == 0 && pg_->EnsureConnected() && watching_) {
    watching_ = false;
    missed_changes_ = true;
  }
}

bool Catalog::ChangedElsewhere() {
  if (pg_) {
    Reconnect();
    if (!watching_) {
      pg_->Exec("LISTEN handrig_changes", "watching for changes");
      watching_ = true;
      const bool missed = missed_changes_;
      missed_changes_ = false;
      return missed;
    }
    if (!PQconsumeInput(pg_->conn())) pg_->Fail(nullptr, "watching for changes");
    bool changed = false;
    const int self = PQbackendPID(pg_->conn());
    while (PGnotify* n = PQnotifies(pg_->conn())) {
      if (n->be_pid != self) changed = true;
      PQfreemem(n);
    }
    return changed;
  }
  Statement st(*this, "PRAGMA data_version");
  const int64_t version = st.Step() ? st.Int(0) : 0;
  st.Reset();
  const bool changed = watching_ && version != data_version_;
  watching_ = true;
  data_version_ = version;
  return changed;
}

std::string CatalogDisplayName(const std::string& target) {
  return IsPostgresUri(target) ? MaskPostgresUri(target) : target;
}

std::string CatalogServer(const Catalog& catalog) { return catalog.pg() ? catalog.pg()->server() : std::string(); }

int64_t Catalog::LastInsertId() const { return pg_ ? pg_->last_insert_id : sqlite3_last_insert_rowid(db_); }
int64_t Catalog::Changes() const { return pg_ ? pg_->last_changes : sqlite3_changes64(db_); }

PgStatement* Catalog::PreparePg(const char* sql) const {
  auto it = cache_->pg.find(sql);
  if (it != cache_->pg.end()) return it->second.get();
  auto st = std::make_unique<PgStatement>(*pg_, sql);
  return cache_->pg.emplace(sql, std::move(st)).first->second.get();
}

void Catalog::Exec(const char* sql) const {
  if (pg_) return pg_->Exec(sql, "running a statement");
  char* err = nullptr;
  const int rc = sqlite3_exec(db_, sql, nullptr, nullptr, &err);
  if (rc != SQLITE_OK) {
    sqlite3_free(err);
    ThrowSqlite(db_, rc, path_, sql);
  }
}

sqlite3_stmt* Catalog::Prepare(const char* sql) const {
  auto it = cache_->map.find(sql);
  if (it != cache_->map.end()) return it->second;
  sqlite3_stmt* stmt = nullptr;
  const int rc = sqlite3_prepare_v3(db_, sql, -1, SQLITE_PREPARE_PERSISTENT, &stmt, nullptr);
  if (rc != SQLITE_OK) ThrowSqlite(db_, rc, path_, "preparing a statement");
  cache_->map.emplace(sql, stmt);
  return stmt;
}

int Catalog::schema_version() const {
  if (pg_) {
    bool other = false;
    return PostgresSchemaVersion(*pg_, &other).value_or(0);
  }
  Statement st(*this, "PRAGMA user_version");
  return st.Step() ? static_cast<int>(st.Int(0)) : 0;
}

void Catalog::Migrate() {
  if (schema_version() >= kCatalogSchemaVersion) return;
  Transaction tx(this);
  if (pg_) {
    // Under the write lock: another program may have created or migrated the catalogue meanwhile.
    const int version = schema_version();
    if (version < kCatalogSchemaVersion) MigratePostgres(*pg_, version);
    tx.Commit();
    return;
  }
  // Read again under the write lock: another process may have migrated between the first read and BEGIN
  // IMMEDIATE, and its tables must not be created twice.
  const int version = schema_version();
  if (version >= kCatalogSchemaVersion) {
    tx.Commit();
    return;
  }
  // Never create tables over existing ones: a version that does not match the tables present is damage the
  // probe reports (another process may have changed the file since): refuse, leaving it as it is.
  if (const auto problems = SchemaProblems(db_, version); !problems.empty())
    ThrowInput("{}: damaged catalogue: {}; not migrated, the file was left as it is", path_.string(), problems.front());
  if (version < 1) {
    Exec(schema::kV1);
    Exec(fmt::format("PRAGMA application_id={}", kCatalogApplicationId).c_str());
  }
  if (version < 2) Exec(schema::kV2);
  if (version < 3) Exec(schema::kV3);
  Exec(fmt::format("PRAGMA user_version={}", kCatalogSchemaVersion).c_str());
  tx.Commit();
}

// ---------------------------------------------------------------------------------------------------
// Transactions

Catalog::Transaction::Transaction(Catalog* catalog) : catalog_(catalog), owner_(catalog->transaction_depth_ == 0) {
  if (owner_ && catalog_->pg_) {
    catalog_->Reconnect();
    catalog_->Exec("BEGIN");
    try {
      LockPostgresForWriting(*catalog_->pg_);
    } catch (...) {
      catalog_->pg_->Exec("ROLLBACK", "rolling back");
      throw;
    }
  } else if (owner_) {
    catalog_->Exec("BEGIN IMMEDIATE");
  }
  ++catalog_->transaction_depth_;
}

Catalog::Transaction::Transaction(Catalog* catalog, Adopt) : catalog_(catalog), owner_(true) {
  ++catalog_->transaction_depth_;
}

std::optional<Catalog::Transaction> Catalog::TryBegin(int wait_ms) {
  if (transaction_depth_ > 0) return Transaction(this);
  if (pg_) {
    Reconnect();
    Exec("BEGIN");
    bool locked = false;
    try {
      locked = TryLockPostgresForWriting(*pg_, wait_ms);
    } catch (...) {
      pg_->Exec("ROLLBACK", "rolling back");
      throw;
    }
    if (!locked) {
      pg_->Exec("ROLLBACK", "rolling back");
      return std::nullopt;
    }
    return Transaction(this, Transaction::Adopt{});
  }
  sqlite3_busy_timeout(db_, wait_ms);
  struct Restore {
    sqlite3* db;
    ~Restore() { sqlite3_busy_timeout(db, 15000); }
  } restore{db_};
  const int rc = sqlite3_exec(db_, "BEGIN IMMEDIATE", nullptr, nullptr, nullptr);
  if ((rc & 0xff) == SQLITE_BUSY || (rc & 0xff) == SQLITE_LOCKED) return std::nullopt;
  if (rc != SQLITE_OK) ThrowSqlite(db_, rc, path_, "BEGIN IMMEDIATE");
  return Transaction(this, Transaction::Adopt{});
}

Catalog::Transaction::Transaction(Transaction&& other) noexcept
    : catalog_(other.catalog_), owner_(other.owner_), done_(other.done_) {
  other.done_ = true;
  other.owner_ = false;
  other.catalog_ = nullptr;
}

void Catalog::Transaction::Commit() {
  HR_CHECK(!done_, "transaction committed twice");
  done_ = true;
  --catalog_->transaction_depth_;
  // On PostgreSQL every committed write tells the others (Catalog::ChangedElsewhere); delivered at the commit.
  if (owner_) catalog_->Exec(catalog_->pg_ ? "NOTIFY handrig_changes; COMMIT" : "COMMIT");
}

Catalog::Transaction::~Transaction() {
  if (done_ || !catalog_) return;
  --catalog_->transaction_depth_;
  if (owner_ && catalog_->pg_) {
    try {
      catalog_->pg_->Exec("ROLLBACK", "rolling back");
    } catch (const std::exception&) {
      // The server went away: the transaction is gone with the connection.
    }
  } else if (owner_) {
    sqlite3_exec(catalog_->db_, "ROLLBACK", nullptr, nullptr, nullptr);
  }
}

// ---------------------------------------------------------------------------------------------------
// Sessions and cameras

session_id_t Catalog::AddSession(const SessionInfo& s) {
  CheckName(s.name, "session name");
  if (FindSession(s.name)) ThrowInput("{}: session '{}' already exists", path_.string(), s.name);
  Statement st(*this,
               "INSERT INTO sessions(name, root_dir, source, created_at, options_json) VALUES(?1, ?2, ?3, ?4, ?5)");
  st.Bind(1, s.name).Bind(2, s.root_dir).Bind(3, s.source.empty() ? std::string("unknown") : s.source);
  st.Bind(4, s.created_at.empty() ? NowUtc() : s.created_at).Bind(5, s.options_json.empty() ? "{}" : s.options_json);
  st.Run();
  return session_id_t(LastInsertId());
}

namespace {
SessionInfo ReadSession(const Statement& st) {
  return {session_id_t(st.Int(0)), st.Text(1), st.Text(2), st.Text(3), st.Text(4), st.Text(5)};
}
}  // namespace

std::optional<SessionInfo> Catalog::FindSession(const std::string& name) const {
  Statement st(*this,
               "SELECT session_id, name, root_dir, source, created_at, options_json FROM sessions WHERE name = ?1");
  st.Bind(1, name);
  if (!st.Step()) return std::nullopt;
  return ReadSession(st);
}

SessionInfo Catalog::GetSession(session_id_t id) const {
  Statement st(*this,
               "SELECT session_id, name, root_dir, source, created_at, options_json FROM sessions WHERE session_id=?1");
  st.Bind(1, id);
  if (!st.Step()) ThrowInput("{}: no session with id {}", path_.string(), id.value);
  return ReadSession(st);
}

std::vector<SessionInfo> Catalog::Sessions() const {
  Statement st(*this,
               "SELECT session_id, name, root_dir, source, created_at, options_json FROM sessions ORDER BY session_id");
  std::vector<SessionInfo> out;
  while (st.Step()) out.push_back(ReadSession(st));
  return out;
}

void Catalog::SetSessionRoot(session_id_t id, const std::string& root_dir) {
  Statement st(*this, "UPDATE sessions SET root_dir = ?2 WHERE session_id = ?1");
  st.Bind(1, id).Bind(2, root_dir).Run();
}

camera_id_t Catalog::AddCamera(const CameraInfo& c) {
  CheckName(c.name, "camera name");
  Statement st(*this,
               "INSERT INTO cameras(session_id, name, width, height, backend, serial) VALUES(?1, ?2, ?3, ?4, ?5, ?6)");
  st.Bind(1, c.session).Bind(2, c.name).Bind(3, c.width).Bind(4, c.height).Bind(5, c.backend).Bind(6, c.serial);
  st.Run();
  return camera_id_t(LastInsertId());
}

namespace {
CameraInfo ReadCamera(const Statement& st) {
  CameraInfo c;
  c.id = camera_id_t(st.Int(0));
  c.session = session_id_t(st.Int(1));
  c.name = st.Text(2);
  c.width = static_cast<int>(st.Int(3));
  c.height = static_cast<int>(st.Int(4));
  c.backend = st.Text(5);
  c.serial = st.Text(6);
  return c;
}
}  // namespace

std::vector<CameraInfo> Catalog::Cameras(session_id_t session) const {
  Statement st(*this,
               "SELECT camera_id, session_id, name, width, height, backend, serial FROM cameras WHERE session_id = ?1 "
               "ORDER BY camera_id");
  st.Bind(1, session);
  std::vector<CameraInfo> out;
  while (st.Step()) out.push_back(ReadCamera(st));
  return out;
}

std::vector<CameraInfo> Catalog::AllCameras() const {
  Statement st(*this,
               "SELECT camera_id, session_id, name, width, height, backend, serial FROM cameras ORDER BY camera_id");
  std::vector<CameraInfo> out;
  while (st.Step()) out.push_back(ReadCamera(st));
  return out;
}

// ---------------------------------------------------------------------------------------------------
// Calibrations

namespace {
// cam_from_world blob: 1x7 float64 (qw qx qy qz tx ty tz).
std::array<double, 7> PoseBlob(const Rigid3d& p) {
  const Eigen::Quaterniond q = p.rotation.normalized();
  return {q.w(), q.x(), q.y(), q.z(), p.translation.x(), p.translation.y(), p.translation.z()};
}
Rigid3d PoseFromBlob(const std::array<double, 7>& b) {
  Rigid3d p;
  p.rotation = Eigen::Quaterniond(b[0], b[1], b[2], b[3]).normalized();
  p.translation = Eigen::Vector3d(b[4], b[5], b[6]);
  return p;
}
void CheckParameters(const CameraParameters& c, const fs::path& path) {
  for (double v : c.intrinsics)
    if (!std::isfinite(v)) ThrowInput("{}: camera {}: intrinsics are not finite", path.string(), c.camera.value);
  for (double v : c.distortion)
    if (!std::isfinite(v)) ThrowInput("{}: camera {}: distortion is not finite", path.string(), c.camera.value);
  if (!c.cam_from_world.translation.allFinite() || !c.cam_from_world.rotation.coeffs().allFinite())
    ThrowInput("{}: camera {}: pose is not finite", path.string(), c.camera.value);
  const std::string where = fmt::format("{}: camera {}", path.string(), c.camera.value);
  const size_t n = static_cast<size_t>(NumDistortion(ParseLensModel(c.model, where)));
  for (size_t i = n; i < c.distortion.size(); ++i)
    if (c.distortion[i] != 0.0)
      ThrowInput("{}: {} distortion values for model {} (it has {})", where, c.distortion.size(), c.model, n);
}
}  // namespace

calibration_id_t Catalog::AddCalibration(const CalibrationInfo& info, const std::vector<CameraParameters>& cameras) {
  for (const auto& c : cameras) CheckParameters(c, path_);
  Transaction tx(this);
  int version = 1;
  {
    Statement st(*this, "SELECT COALESCE(MAX(version), 0) + 1 FROM calibrations WHERE session_id = ?1");
    st.Bind(1, info.session);
    if (st.Step()) version = static_cast<int>(st.Int(0));
  }
  {
    Statement st(*this,
                 "INSERT INTO calibrations(session_id, version, method, rms_px, created_at, options_json) "
                 "VALUES(?1, ?2, ?3, ?4, ?5, ?6)");
    st.Bind(1, info.session).Bind(2, version).Bind(3, info.method).Bind(4, info.rms_px);
    st.Bind(5, info.created_at.empty() ? NowUtc() : info.created_at);
    st.Bind(6, info.options_json.empty() ? "{}" : info.options_json).Run();
  }
  const calibration_id_t id(LastInsertId());
  Statement st(*this,
               "INSERT INTO camera_parameters(calibration_id, camera_id, model, intrinsics, distortion, cam_from_world, "
               "rms_px) VALUES(?1, ?2, ?3, ?4, ?5, ?6, ?7)");
  for (const auto& c : cameras) {
    const auto pose = PoseBlob(c.cam_from_world);
    st.Bind(1, id).Bind(2, c.camera).Bind(3, c.model).BindArray(4, c.intrinsics).BindArray(5, c.distortion);
    st.BindArray(6, pose).Bind(7, c.rms_px).Run();
  }
  tx.Commit();
  return id;
}

std::vector<CalibrationInfo> Catalog::Calibrations(session_id_t session) const {
  Statement st(*this,
               "SELECT calibration_id, session_id, version, method, rms_px, created_at, options_json FROM calibrations "
               "WHERE session_id = ?1 ORDER BY version");
  st.Bind(1, session);
  std::vector<CalibrationInfo> out;
  while (st.Step())
    out.push_back({calibration_id_t(st.Int(0)), session_id_t(st.Int(1)), static_cast<int>(st.Int(2)), st.Text(3),
                   st.OptReal(4), st.Text(5), st.Text(6)});
  return out;
}

std::optional<CalibrationInfo> Catalog::LatestCalibration(session_id_t session) const {
  auto all = Calibrations(session);
  if (all.empty()) return std::nullopt;
  return all.back();
}

namespace {
const char* kParamsSql =
    "SELECT camera_id, model, intrinsics, distortion, cam_from_world, rms_px FROM camera_parameters "
    "WHERE calibration_id = ?1 ORDER BY camera_id";
const char* kGtCamerasSql =
    "SELECT camera_id, model, intrinsics, distortion, cam_from_world, NULL FROM ground_truth_cameras "
    "WHERE session_id = ?1 ORDER BY camera_id";
CameraParameters ReadParameters(const Statement& st) {
  CameraParameters c;
  c.camera = camera_id_t(st.Int(0));
  c.model = st.Text(1);
  st.BlobInto(2, c.intrinsics, "camera_parameters.intrinsics");
  c.distortion = st.Blob<double>(3);
  std::array<double, 7> pose{};
  st.BlobInto(4, pose, "camera_parameters.cam_from_world");
  c.cam_from_world = PoseFromBlob(pose);
  c.rms_px = st.OptReal(5);
  return c;
}
}  // namespace

std::vector<CameraParameters> Catalog::CalibrationCameras(calibration_id_t calibration) const {
  Statement st(*this, kParamsSql);
  st.Bind(1, calibration);
  std::vector<CameraParameters> out;
  while (st.Step()) out.push_back(ReadParameters(st));
  return out;
}

CameraParameters ParametersOf(camera_id_t camera, const Camera& c) {
  CameraParameters p;
  p.camera = camera;
  p.model = LensModelName(c.model);
  p.intrinsics = c.intrinsics;
  p.distortion.assign(c.distortion.begin(), c.distortion.begin() + NumDistortion(c.model));
  p.cam_from_world = c.cam_from_world;
  return p;
}

Rig Catalog::LoadRig(session_id_t session, std::optional<calibration_id_t> calibration) const {
  PartialRig partial = LoadPartialRig(*this, session, calibration);
  if (!partial.uncalibrated.empty())
    ThrowInput("{}: camera '{}' has no parameters in calibration {}{}", path_.string(), partial.uncalibrated.front(),
               partial.calibration.value,
               partial.uncalibrated.size() > 1 ? fmt::format(" ({} cameras lack them)", partial.uncalibrated.size())
                                               : std::string());
  return std::move(partial.rig);
}

PartialRig LoadPartialRig(const Catalog& catalog, session_id_t session, std::optional<calibration_id_t> calibration) {
  const std::string path = catalog.path().string();
  if (!calibration) {
    const auto latest = catalog.LatestCalibration(session);
    if (!latest)
      ThrowInput("{}: session '{}' has no calibration (run handrig-calibrate first)", path,
                 catalog.GetSession(session).name);
    calibration = latest->id;
  }
  const auto params = catalog.CalibrationCameras(*calibration);
  PartialRig out;
  out.calibration = *calibration;
  for (const auto& cam : catalog.Cameras(session)) {
    auto it = std::find_if(params.begin(), params.end(), [&](const CameraParameters& p) { return p.camera == cam.id; });
    Camera c;
    c.name = cam.name;
    c.width = cam.width;
    c.height = cam.height;
    if (it == params.end()) {
      c.intrinsics = {double(std::max(cam.width, 1)), double(std::max(cam.width, 1)), (cam.width - 1) / 2.0,
                      (cam.height - 1) / 2.0};
      out.rig.cameras.push_back(c);
      out.calibrated.push_back(false);
      out.uncalibrated.push_back(cam.name);
      continue;
    }
    c.intrinsics = it->intrinsics;
    const std::string where = fmt::format("{}: calibration {}, camera '{}'", path, calibration->value, cam.name);
    c.model = ParseLensModel(it->model, where);
    // Trailing zeros beyond the model's count are no distortion (fixed-size arrays written whole); anything
    // else means the row does not match its model.
    const size_t n = static_cast<size_t>(NumDistortion(c.model));
    for (size_t i = 0; i < it->distortion.size(); ++i) {
      if (i < n) {
        c.distortion[i] = it->distortion[i];
      } else if (it->distortion[i] != 0.0) {
        ThrowInput("{}: {} distortion values stored for model {} (it has {})", where, it->distortion.size(), it->model,
                   n);
      }
    }
    c.cam_from_world = it->cam_from_world;
    out.rig.cameras.push_back(c);
    out.calibrated.push_back(true);
  }
  return out;
}

int PartialRig::num_calibrated() const { return static_cast<int>(std::count(calibrated.begin(), calibrated.end(), true)); }

// ---------------------------------------------------------------------------------------------------
// Recordings

recording_id_t Catalog::AddRecording(const RecordingInfo& r) {
  Statement st(*this,
               "INSERT INTO recordings(session_id, camera_id, kind, segment, path, sidecar_path, codec, frame_count, "
               "dropped, complete) VALUES(?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)");
  st.Bind(1, r.session).Bind(2, r.camera).Bind(3, r.kind).Bind(4, r.segment).Bind(5, r.path).Bind(6, r.sidecar_path);
  st.Bind(7, r.codec).Bind(8, r.frame_count).Bind(9, r.dropped).Bind(10, r.complete ? 1 : 0).Run();
  return recording_id_t(LastInsertId());
}

std::vector<RecordingInfo> Catalog::Recordings(session_id_t session) const {
  Statement st(*this,
               "SELECT recording_id, session_id, camera_id, kind, segment, path, sidecar_path, codec, frame_count, "
               "dropped, complete FROM recordings WHERE session_id = ?1 ORDER BY kind, camera_id, segment");
  st.Bind(1, session);
  std::vector<RecordingInfo> out;
  while (st.Step()) {
    RecordingInfo r;
    r.id = recording_id_t(st.Int(0));
    r.session = session_id_t(st.Int(1));
    r.camera = camera_id_t(st.Int(2));
    r.kind = st.Text(3);
    r.segment = static_cast<int>(st.Int(4));
    r.path = st.Text(5);
    r.sidecar_path = st.Text(6);
    r.codec = st.Text(7);
    r.frame_count = st.Int(8);
    r.dropped = st.Int(9);
    r.complete = st.Int(10) != 0;
    out.push_back(r);
  }
  return out;
}

void Catalog::PutFrameImages(std::span<const FrameImage> images) {
  Transaction tx(this);
  if (pg_) {
    PgCopyRows copy;
    for (const auto& im : images) {
      copy.Row(7).Int(im.frame.value).Int(im.camera.value);
      copy.OptInt(im.recording ? std::optional<int64_t>(im.recording->value) : std::nullopt).OptInt(im.position);
      copy.OptInt(im.camera_frame_id).OptInt(im.device_timestamp_ns).OptInt(im.host_timestamp_ns);
    }
    UpsertByCopy(*pg_, "frame_images", copy);
    tx.Commit();
    return;
  }
  Statement st(*this,
               "INSERT OR REPLACE INTO frame_images(frame_id, camera_id, recording_id, position, camera_frame_id, "
               "device_timestamp_ns, host_timestamp_ns) VALUES(?1, ?2, ?3, ?4, ?5, ?6, ?7)");
  for (const auto& im : images) {
    st.Bind(1, im.frame).Bind(2, im.camera).Bind(3, im.recording).Bind(4, im.position).Bind(5, im.camera_frame_id);
    st.Bind(6, im.device_timestamp_ns).Bind(7, im.host_timestamp_ns).Run();
  }
  tx.Commit();
}

std::vector<FrameImage> Catalog::FrameImagesOfFrame(frame_id_t frame) const {
  Statement st(*this,
               "SELECT frame_id, camera_id, recording_id, position, camera_frame_id, device_timestamp_ns, "
               "host_timestamp_ns FROM frame_images WHERE frame_id = ?1 ORDER BY camera_id");
  st.Bind(1, frame);
  std::vector<FrameImage> out;
  while (st.Step()) {
    FrameImage im;
    im.frame = frame_id_t(st.Int(0));
    im.camera = camera_id_t(st.Int(1));
    if (auto r = st.OptInt(2)) im.recording = recording_id_t(*r);
    im.position = st.OptInt(3);
    im.camera_frame_id = st.OptInt(4);
    im.device_timestamp_ns = st.OptInt(5);
    im.host_timestamp_ns = st.OptInt(6);
    out.push_back(im);
  }
  return out;
}

// ---------------------------------------------------------------------------------------------------
// Sequences and frames

sequence_id_t Catalog::AddSequence(const SequenceInfo& s) {
  CheckName(s.name, "sequence name");
  if (FindSequence(s.name)) ThrowInput("{}: sequence '{}' already exists", path_.string(), s.name);
  if (!(s.fps > 0) || !std::isfinite(s.fps)) ThrowInput("sequence '{}': fps {} is not positive", s.name, s.fps);
  Statement st(*this, "INSERT INTO sequences(session_id, name, category, fps) VALUES(?1, ?2, ?3, ?4)");
  st.Bind(1, s.session).Bind(2, s.name).Bind(3, s.category).Bind(4, s.fps).Run();
  return sequence_id_t(LastInsertId());
}

namespace {
const char* kSequenceSelect =
    "SELECT s.sequence_id, s.session_id, s.name, s.category, s.fps, "
    "(SELECT count(*) FROM frames f WHERE f.sequence_id = s.sequence_id) FROM sequences s ";
SequenceInfo ReadSequence(const Statement& st) {
  return {sequence_id_t(st.Int(0)), session_id_t(st.Int(1)), st.Text(2), st.Text(3), st.Real(4), st.Int(5)};
}
}  // namespace

std::optional<SequenceInfo> Catalog::FindSequence(const std::string& name) const {
  static const std::string sql = std::string(kSequenceSelect) + "WHERE s.name = ?1";
  Statement st(*this, sql.c_str());
  st.Bind(1, name);
  if (!st.Step()) return std::nullopt;
  return ReadSequence(st);
}

std::vector<SequenceInfo> Catalog::Sequences(std::optional<session_id_t> session) const {
  static const std::string all = std::string(kSequenceSelect) + "ORDER BY s.sequence_id";
  static const std::string one = std::string(kSequenceSelect) + "WHERE s.session_id = ?1 ORDER BY s.sequence_id";
  Statement st(*this, session ? one.c_str() : all.c_str());
  if (session) st.Bind(1, *session);
  std::vector<SequenceInfo> out;
  while (st.Step()) out.push_back(ReadSequence(st));
  return out;
}

std::vector<frame_id_t> Catalog::AddFrames(std::span<const FrameInfo> frames) {
  Transaction tx(this);
  if (pg_ && frames.size() > 8) {
    // Ids drawn from the identity's sequence, then one COPY of the rows with them.
    const std::vector<int64_t> drawn = NextIdentityValues(*pg_, "frames", "frame_id", frames.size());
    std::vector<frame_id_t> ids(drawn.begin(), drawn.end());
    PgCopyRows copy;
    for (size_t i = 0; i < frames.size(); ++i) {
      const auto& f = frames[i];
      copy.Row(5).Int(ids[i].value).Int(f.sequence.value).Int(f.index).OptReal(f.timestamp_s).Int(f.needs_review);
    }
    UpsertByCopy(*pg_, "frames", copy);
    tx.Commit();
    return ids;
  }
  Statement st(*this,
               "INSERT INTO frames(sequence_id, frame_index, timestamp_s, needs_review) VALUES(?1, ?2, ?3, ?4)");
  std::vector<frame_id_t> ids;
  ids.reserve(frames.size());
  for (const auto& f : frames) {
    st.Bind(1, f.sequence).Bind(2, f.index).Bind(3, f.timestamp_s).Bind(4, f.needs_review ? 1 : 0).Run();
    ids.emplace_back(LastInsertId());
  }
  tx.Commit();
  return ids;
}

std::vector<FrameInfo> Catalog::Frames(sequence_id_t sequence) const {
  Statement st(*this,
               "SELECT frame_id, sequence_id, frame_index, timestamp_s, needs_review FROM frames WHERE sequence_id = ?1 "
               "ORDER BY frame_index");
  st.Bind(1, sequence);
  std::vector<FrameInfo> out;
  while (st.Step())
    out.push_back({frame_id_t(st.Int(0)), sequence_id_t(st.Int(1)), st.Int(2), st.OptReal(3), st.Int(4) != 0});
  return out;
}

void Catalog::SetNeedsReview(frame_id_t frame, bool needs_review) {
  Statement st(*this, "UPDATE frames SET needs_review = ?2 WHERE frame_id = ?1");
  st.Bind(1, frame).Bind(2, needs_review ? 1 : 0).Run();
}

// ---------------------------------------------------------------------------------------------------
// Keypoints

void Catalog::PutKeypoints2d(std::span<const Keypoints2dRow> rows) {
  Transaction tx(this);
  if (pg_) {
    CopyKeypoints2d(*pg_, rows);
    tx.Commit();
    return;
  }
  Statement st(*this, "INSERT OR REPLACE INTO keypoints2d(frame_id, camera_id, source, points) VALUES(?1, ?2, ?3, ?4)");
  for (const auto& r : rows) {
    st.Bind(1, r.frame).Bind(2, r.camera).Bind(3, static_cast<int>(r.source)).BindArray(4, r.points).Run();
  }
  tx.Commit();
}

std::vector<Keypoints2dRow> Catalog::Keypoints2dOfFrame(frame_id_t frame, KeypointSource source) const {
  Statement st(*this,
               "SELECT frame_id, camera_id, source, points FROM keypoints2d WHERE frame_id = ?1 AND source = ?2 "
               "ORDER BY camera_id");
  st.Bind(1, frame).Bind(2, static_cast<int>(source));
  std::vector<Keypoints2dRow> out;
  while (st.Step()) out.push_back(ReadKeypoints2dRow(st));
  return out;
}

std::vector<Keypoints2dRow> Catalog::Keypoints2dOfSequence(sequence_id_t sequence, KeypointSource source) const {
  Statement st(*this,
               "SELECT k.frame_id, k.camera_id, k.source, k.points FROM frames f JOIN keypoints2d k "
               "ON k.frame_id = f.frame_id WHERE f.sequence_id = ?1 AND k.source = ?2 ORDER BY f.frame_index, "
               "k.camera_id");
  st.Bind(1, sequence).Bind(2, static_cast<int>(source));
  std::vector<Keypoints2dRow> out;
  while (st.Step()) out.push_back(ReadKeypoints2dRow(st));
  return out;
}

int64_t Catalog::DeleteKeypoints2d(sequence_id_t sequence, KeypointSource source) {
  Statement st(*this,
               "DELETE FROM keypoints2d WHERE source = ?2 AND frame_id IN "
               "(SELECT frame_id FROM frames WHERE sequence_id = ?1)");
  st.Bind(1, sequence).Bind(2, static_cast<int>(source)).Run();
  return Changes();
}

void Catalog::PutKeypoints3d(std::span<const Keypoints3dRow> rows) {
  Transaction tx(this);
  if (pg_) {
    PgCopyRows copy;
    for (const auto& r : rows)
      copy.Row(5).Int(r.frame.value).Array(r.joints).Array(r.flags).Array(r.inliers).Text(r.method);
    UpsertByCopy(*pg_, "keypoints3d", copy);
    tx.Commit();
    return;
  }
  Statement st(*this,
               "INSERT OR REPLACE INTO keypoints3d(frame_id, joints, flags, inliers, method) VALUES(?1, ?2, ?3, ?4, ?5)");
  for (const auto& r : rows)
    st.Bind(1, r.frame).BindArray(2, r.joints).BindArray(3, r.flags).BindArray(4, r.inliers).Bind(5, r.method).Run();
  tx.Commit();
}

namespace {
Keypoints3dRow ReadKeypoints3d(const Statement& st) {
  Keypoints3dRow r;
  r.frame = frame_id_t(st.Int(0));
  st.BlobInto(1, r.joints, "keypoints3d.joints");
  st.BlobInto(2, r.flags, "keypoints3d.flags");
  st.BlobInto(3, r.inliers, "keypoints3d.inliers");
  r.method = st.Text(4);
  return r;
}
}  // namespace

std::optional<Keypoints3dRow> Catalog::Keypoints3dOfFrame(frame_id_t frame) const {
  Statement st(*this, "SELECT frame_id, joints, flags, inliers, method FROM keypoints3d WHERE frame_id = ?1");
  st.Bind(1, frame);
  if (!st.Step()) return std::nullopt;
  return ReadKeypoints3d(st);
}

std::vector<Keypoints3dRow> Catalog::Keypoints3dOfSequence(sequence_id_t sequence) const {
  Statement st(*this,
               "SELECT k.frame_id, k.joints, k.flags, k.inliers, k.method FROM frames f JOIN keypoints3d k "
               "ON k.frame_id = f.frame_id WHERE f.sequence_id = ?1 ORDER BY f.frame_index");
  st.Bind(1, sequence);
  std::vector<Keypoints3dRow> out;
  while (st.Step()) out.push_back(ReadKeypoints3d(st));
  return out;
}

void Catalog::PutViewScores(std::span<const ViewScore> scores) {
  Transaction tx(this);
  Statement st(*this,
               "INSERT OR REPLACE INTO view_scores(frame_id, camera_id, occlusion, agreement_px, overlap, score, rank) "
               "VALUES(?1, ?2, ?3, ?4, ?5, ?6, ?7)");
  for (const auto& s : scores) {
    st.Bind(1, s.frame).Bind(2, s.camera).Bind(3, s.occlusion).Bind(4, s.agreement_px).Bind(5, s.overlap);
    st.Bind(6, s.score).Bind(7, s.rank).Run();
  }
  tx.Commit();
}

std::vector<ViewScore> Catalog::ViewScoresOfFrame(frame_id_t frame) const {
  Statement st(*this,
               "SELECT frame_id, camera_id, occlusion, agreement_px, overlap, score, rank FROM view_scores "
               "WHERE frame_id = ?1 ORDER BY rank IS NULL, rank, camera_id");
  st.Bind(1, frame);
  std::vector<ViewScore> out;
  while (st.Step()) {
    ViewScore s;
    s.frame = frame_id_t(st.Int(0));
    s.camera = camera_id_t(st.Int(1));
    s.occlusion = st.Real(2);
    s.agreement_px = st.OptReal(3);
    s.overlap = st.OptReal(4);
    s.score = st.Real(5);
    if (auto r = st.OptInt(6)) s.rank = static_cast<int>(*r);
    out.push_back(s);
  }
  return out;
}

// ---------------------------------------------------------------------------------------------------
// Hand fits

void Catalog::PutHandFits(std::span<const HandFitRow> fits) {
  Transaction tx(this);
  Statement st(*this,
               "INSERT OR REPLACE INTO hand_fits(frame_id, hand, model_id, betas, global_orient, hand_pose, "
               "translation, joints, joint_residuals, residual_mm, iterations, converged, summary) "
               "VALUES(?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13)");
  for (const auto& f : fits) {
    st.Bind(1, f.frame).Bind(2, static_cast<int>(f.hand));
    if (f.model) st.Bind(3, *f.model); else st.Bind(3, std::optional<int64_t>());
    st.BindArray(4, f.params.betas).BindArray(5, f.params.global_orient).BindArray(6, f.params.hand_pose);
    st.BindArray(7, f.params.translation).BindArray(8, f.joints).BindArray(9, f.joint_residuals);
    st.Bind(10, f.residual_mm).Bind(11, f.iterations).Bind(12, f.converged ? 1 : 0).Bind(13, f.summary).Run();
  }
  tx.Commit();
}

std::vector<HandFitRow> Catalog::HandFitsOfSequence(sequence_id_t sequence) const {
  Statement st(*this,
               "SELECT h.frame_id, h.hand, h.model_id, h.betas, h.global_orient, h.hand_pose, h.translation, h.joints, "
               "h.joint_residuals, h.residual_mm, h.iterations, h.converged, h.summary FROM frames f JOIN hand_fits h "
               "ON h.frame_id = f.frame_id WHERE f.sequence_id = ?1 ORDER BY f.frame_index, h.hand");
  st.Bind(1, sequence);
  std::vector<HandFitRow> out;
  while (st.Step()) {
    HandFitRow f;
    f.frame = frame_id_t(st.Int(0));
    f.hand = static_cast<Hand>(st.Int(1));
    if (auto m = st.OptInt(2)) f.model = model_id_t(*m);
    f.params.betas = st.Blob<float>(3);
    st.BlobInto(4, f.params.global_orient, "hand_fits.global_orient");
    st.BlobInto(5, f.params.hand_pose, "hand_fits.hand_pose");
    st.BlobInto(6, f.params.translation, "hand_fits.translation");
    st.BlobInto(7, f.joints, "hand_fits.joints");
    st.BlobInto(8, f.joint_residuals, "hand_fits.joint_residuals");
    f.residual_mm = st.Real(9);
    f.iterations = static_cast<int>(st.Int(10));
    f.converged = st.Int(11) != 0;
    f.summary = st.Text(12);
    out.push_back(std::move(f));
  }
  return out;
}

// ---------------------------------------------------------------------------------------------------
// Annotations

int64_t Catalog::AddAnnotation(const AnnotationRow& a) {
  Statement st(*this,
               "INSERT INTO annotations(frame_id, camera_id, joint, annotator, created_at, action, before, after, note) "
               "VALUES(?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)");
  st.Bind(1, a.frame);
  if (a.camera) st.Bind(2, *a.camera); else st.Bind(2, std::optional<int64_t>());
  st.Bind(3, a.joint).Bind(4, a.annotator).Bind(5, a.created_at.empty() ? NowUtc() : a.created_at).Bind(6, a.action);
  if (a.before) st.BindArray(7, *a.before); else st.Bind(7, std::optional<int64_t>());
  if (a.after) st.BindArray(8, *a.after); else st.Bind(8, std::optional<int64_t>());
  st.Bind(9, a.note).Run();
  return LastInsertId();
}

std::vector<AnnotationRow> Catalog::AnnotationsOfFrame(frame_id_t frame) const {
  Statement st(*this,
               "SELECT annotation_id, frame_id, camera_id, joint, annotator, created_at, action, before, after, note "
               "FROM annotations WHERE frame_id = ?1 ORDER BY annotation_id");
  st.Bind(1, frame);
  std::vector<AnnotationRow> out;
  while (st.Step()) {
    AnnotationRow a;
    a.id = st.Int(0);
    a.frame = frame_id_t(st.Int(1));
    if (auto c = st.OptInt(2)) a.camera = camera_id_t(*c);
    if (auto j = st.OptInt(3)) a.joint = static_cast<int>(*j);
    a.annotator = st.Text(4);
    a.created_at = st.Text(5);
    a.action = st.Text(6);
    if (!st.IsNull(7)) { std::array<float, 3> v{}; st.BlobInto(7, v, "annotations.before"); a.before = v; }
    if (!st.IsNull(8)) { std::array<float, 3> v{}; st.BlobInto(8, v, "annotations.after"); a.after = v; }
    a.note = st.Text(9);
    out.push_back(a);
  }
  return out;
}

// ---------------------------------------------------------------------------------------------------
// Ground truth

void Catalog::PutGroundTruthFrames(std::span<const GroundTruthFrame> frames) {
  Transaction tx(this);
  if (pg_) {
    PgCopyRows joints, hands;
    for (const auto& f : frames) {
      joints.Row(2).Int(f.frame.value).Array(f.joints);
      for (int h = 0; h < 2; ++h) {
        const auto& p = f.hands[h];
        hands.Row(6).Int(f.frame.value).Int(h).Array(p.betas).Array(p.global_orient).Array(p.hand_pose);
        hands.Array(p.translation);
      }
    }
    UpsertByCopy(*pg_, "ground_truth_joints", joints);
    UpsertByCopy(*pg_, "ground_truth_hands", hands);
    tx.Commit();
    return;
  }
  Statement joints(*this, "INSERT OR REPLACE INTO ground_truth_joints(frame_id, joints) VALUES(?1, ?2)");
  Statement hands(*this,
                  "INSERT OR REPLACE INTO ground_truth_hands(frame_id, hand, betas, global_orient, hand_pose, "
                  "translation) VALUES(?1, ?2, ?3, ?4, ?5, ?6)");
  for (const auto& f : frames) {
    joints.Bind(1, f.frame).BindArray(2, f.joints).Run();
    for (int h = 0; h < 2; ++h) {
      const auto& p = f.hands[h];
      hands.Bind(1, f.frame).Bind(2, h).BindArray(3, p.betas).BindArray(4, p.global_orient);
      hands.BindArray(5, p.hand_pose).BindArray(6, p.translation).Run();
    }
  }
  tx.Commit();
}

std::vector<GroundTruthFrame> Catalog::GroundTruthOfSequence(sequence_id_t sequence) const {
  Statement st(*this,
               "SELECT g.frame_id, g.joints FROM frames f JOIN ground_truth_joints g ON g.frame_id = f.frame_id "
               "WHERE f.sequence_id = ?1 ORDER BY f.frame_index");
  Statement hands(*this,
                  "SELECT hand, betas, global_orient, hand_pose, translation FROM ground_truth_hands WHERE frame_id = ?1");
  st.Bind(1, sequence);
  std::vector<GroundTruthFrame> out;
  while (st.Step()) {
    GroundTruthFrame g;
    g.frame = frame_id_t(st.Int(0));
    st.BlobInto(1, g.joints, "ground_truth_joints.joints");
    hands.Bind(1, g.frame);
    while (hands.Step()) {
      const int h = static_cast<int>(hands.Int(0));
      if (h < 0 || h > 1) continue;
      auto& p = g.hands[h];
      p.betas = hands.Blob<float>(1);
      hands.BlobInto(2, p.global_orient, "ground_truth_hands.global_orient");
      hands.BlobInto(3, p.hand_pose, "ground_truth_hands.hand_pose");
      hands.BlobInto(4, p.translation, "ground_truth_hands.translation");
    }
    hands.Reset();
    out.push_back(std::move(g));
  }
  return out;
}

void Catalog::PutGroundTruthCameras(session_id_t session, const std::vector<CameraParameters>& cameras) {
  for (const auto& c : cameras) CheckParameters(c, path_);
  Transaction tx(this);
  Statement st(*this,
               "INSERT OR REPLACE INTO ground_truth_cameras(session_id, camera_id, model, intrinsics, distortion, "
               "cam_from_world) VALUES(?1, ?2, ?3, ?4, ?5, ?6)");
  for (const auto& c : cameras) {
    const auto pose = PoseBlob(c.cam_from_world);
    st.Bind(1, session).Bind(2, c.camera).Bind(3, c.model).BindArray(4, c.intrinsics).BindArray(5, c.distortion);
    st.BindArray(6, pose).Run();
  }
  tx.Commit();
}

std::vector<CameraParameters> Catalog::GroundTruthCameras(session_id_t session) const {
  Statement st(*this, kGtCamerasSql);
  st.Bind(1, session);
  std::vector<CameraParameters> out;
  while (st.Step()) out.push_back(ReadParameters(st));
  return out;
}

void Catalog::PutGroundTruthViews(std::span<const GroundTruthView> views) {
  Transaction tx(this);
  if (pg_) {
    PgCopyRows copy;
    for (const auto& v : views) copy.Row(3).Int(v.frame.value).Int(v.camera.value).Array(v.occlusion);
    UpsertByCopy(*pg_, "ground_truth_views", copy);
    tx.Commit();
    return;
  }
  Statement st(*this, "INSERT OR REPLACE INTO ground_truth_views(frame_id, camera_id, occlusion) VALUES(?1, ?2, ?3)");
  for (const auto& v : views) st.Bind(1, v.frame).Bind(2, v.camera).BindArray(3, v.occlusion).Run();
  tx.Commit();
}

std::vector<GroundTruthView> Catalog::GroundTruthViewsOfFrame(frame_id_t frame) const {
  Statement st(*this,
               "SELECT frame_id, camera_id, occlusion FROM ground_truth_views WHERE frame_id = ?1 ORDER BY camera_id");
  st.Bind(1, frame);
  std::vector<GroundTruthView> out;
  while (st.Step()) {
    GroundTruthView v;
    v.frame = frame_id_t(st.Int(0));
    v.camera = camera_id_t(st.Int(1));
    st.BlobInto(2, v.occlusion, "ground_truth_views.occlusion");
    out.push_back(v);
  }
  return out;
}

// ---------------------------------------------------------------------------------------------------
// Models, generated motions, runs

model_id_t Catalog::AddModel(const ModelInfo& m) {
  CheckName(m.name, "model name");
  Statement st(*this,
               "INSERT INTO models(name, kind, path, data, options_json, metrics_json, created_at) "
               "VALUES(?1, ?2, ?3, ?4, ?5, ?6, ?7) ON CONFLICT(name) DO UPDATE SET kind=excluded.kind, "
               "path=excluded.path, data=excluded.data, options_json=excluded.options_json, "
               "metrics_json=excluded.metrics_json, created_at=excluded.created_at");
  st.Bind(1, m.name).Bind(2, m.kind).Bind(3, m.path);
  if (m.data.empty()) st.Bind(4, std::optional<int64_t>()); else st.BindArray(4, m.data);
  st.Bind(5, m.options_json.empty() ? "{}" : m.options_json).Bind(6, m.metrics_json.empty() ? "{}" : m.metrics_json);
  st.Bind(7, m.created_at.empty() ? NowUtc() : m.created_at).Run();
  return FindModel(m.name)->id;
}

namespace {
const char* kModelSelect = "SELECT model_id, name, kind, path, data, options_json, metrics_json, created_at FROM models ";
ModelInfo ReadModel(const Statement& st) {
  ModelInfo m;
  m.id = model_id_t(st.Int(0));
  m.name = st.Text(1);
  m.kind = st.Text(2);
  m.path = st.Text(3);
  m.data = st.Blob<uint8_t>(4);
  m.options_json = st.Text(5);
  m.metrics_json = st.Text(6);
  m.created_at = st.Text(7);
  return m;
}
}  // namespace

std::optional<ModelInfo> Catalog::FindModel(const std::string& name) const {
  static const std::string sql = std::string(kModelSelect) + "WHERE name = ?1";
  Statement st(*this, sql.c_str());
  st.Bind(1, name);
  if (!st.Step()) return std::nullopt;
  return ReadModel(st);
}

std::vector<ModelInfo> Catalog::Models() const {
  static const std::string sql = std::string(kModelSelect) + "ORDER BY model_id";
  Statement st(*this, sql.c_str());
  std::vector<ModelInfo> out;
  while (st.Step()) out.push_back(ReadModel(st));
  return out;
}

int64_t Catalog::AddGeneratedMotion(const GeneratedMotion& g) {
  if (g.joints.size() != static_cast<size_t>(g.num_frames) * kFrameJoints * 3)
    ThrowInput("{}: generated motion has {} values, {} frames x 42 x 3 expected", path_.string(), g.joints.size(),
               g.num_frames);
  Statement st(*this,
               "INSERT INTO generated_motions(model_id, task, seed, num_frames, joints, condition_json, created_at) "
               "VALUES(?1, ?2, ?3, ?4, ?5, ?6, ?7)");
  st.Bind(1, g.model).Bind(2, g.task).Bind(3, g.seed).Bind(4, g.num_frames).BindArray(5, g.joints);
  st.Bind(6, g.condition_json.empty() ? "{}" : g.condition_json).Bind(7, g.created_at.empty() ? NowUtc() : g.created_at);
  st.Run();
  return LastInsertId();
}

std::vector<GeneratedMotion> Catalog::GeneratedMotions(std::optional<model_id_t> model) const {
  Statement st(*this,
               "SELECT motion_id, model_id, task, seed, num_frames, joints, condition_json, created_at "
               "FROM generated_motions WHERE ?1 IS NULL OR model_id = ?1 ORDER BY motion_id");
  if (model) st.Bind(1, *model);
  std::vector<GeneratedMotion> out;
  while (st.Step()) {
    GeneratedMotion g;
    g.id = st.Int(0);
    g.model = model_id_t(st.Int(1));
    g.task = st.Text(2);
    g.seed = st.Int(3);
    g.num_frames = static_cast<int>(st.Int(4));
    g.joints = st.Blob<float>(5);
    g.condition_json = st.Text(6);
    g.created_at = st.Text(7);
    out.push_back(std::move(g));
  }
  return out;
}

run_id_t Catalog::AddRun(const RunInfo& r) {
  Statement st(*this,
               "INSERT INTO runs(stage, session_id, started_at, options_json, summary_json) VALUES(?1, ?2, ?3, ?4, ?5)");
  st.Bind(1, r.stage);
  if (r.session) st.Bind(2, *r.session); else st.Bind(2, std::optional<int64_t>());
  st.Bind(3, r.started_at.empty() ? NowUtc() : r.started_at).Bind(4, r.options_json.empty() ? "{}" : r.options_json);
  st.Bind(5, r.summary_json.empty() ? "{}" : r.summary_json).Run();
  return run_id_t(LastInsertId());
}

std::vector<RunInfo> Catalog::Runs() const {
  Statement st(*this, "SELECT run_id, stage, session_id, started_at, options_json, summary_json FROM runs ORDER BY run_id");
  std::vector<RunInfo> out;
  while (st.Step()) {
    RunInfo r;
    r.id = run_id_t(st.Int(0));
    r.stage = st.Text(1);
    if (auto s = st.OptInt(2)) r.session = session_id_t(*s);
    r.started_at = st.Text(3);
    r.options_json = st.Text(4);
    r.summary_json = st.Text(5);
    out.push_back(r);
  }
  return out;
}

// ---------------------------------------------------------------------------------------------------
// Info and check

std::vector<std::pair<std::string, int64_t>> Catalog::TableCounts() const {
  std::vector<std::pair<std::string, int64_t>> out;
  const int version = schema_version();
  for (const char* table : schema::kTables) {
    // A v1 file opened read-only is not migrated: it has no v2 tables to count.
    if (version < 2 && (!std::strcmp(table, "frame_claims") || !std::strcmp(table, "frame_status") ||
                        !std::strcmp(table, "view_choices")))
      continue;
    // Table names come from the schema constant, never from the user.
    const std::string sql = std::string("SELECT count(*) FROM ") + table;
    if (pg_) {
      PgResult r = pg_->Query(sql, "counting rows");
      out.emplace_back(table, std::atoll(PQgetvalue(r.get(), 0, 0)));
      continue;
    }
    sqlite3_stmt* st = nullptr;
    int rc = sqlite3_prepare_v2(db_, sql.c_str(), -1, &st, nullptr);
    int64_t n = 0;
    if (rc == SQLITE_OK && (rc = sqlite3_step(st)) == SQLITE_ROW) n = sqlite3_column_int64(st, 0);
    sqlite3_finalize(st);
    if (rc != SQLITE_ROW) ThrowSqlite(db_, rc, path_, "counting rows");
    out.emplace_back(table, n);
  }
  return out;
}

namespace {
constexpr BlobRule kBlobRules[] = {
    {"camera_parameters", "intrinsics", 32, 8, false},
    {"camera_parameters", "distortion", -1, 8, false},
    {"camera_parameters", "cam_from_world", 56, 8, false},
    {"keypoints2d", "points", kFrameJoints * 3 * 4, 4, false},
    {"keypoints3d", "joints", kFrameJoints * 5 * 4, 4, false},
    {"keypoints3d", "flags", kFrameJoints, 1, false},
    {"keypoints3d", "inliers", kFrameJoints * 8, 8, false},
    {"hand_fits", "betas", -1, 4, false},
    {"hand_fits", "global_orient", 12, 4, false},
    {"hand_fits", "hand_pose", 180, 4, false},
    {"hand_fits", "translation", 12, 4, false},
    {"hand_fits", "joints", kJointsPerHand * 3 * 4, 4, false},
    {"hand_fits", "joint_residuals", kJointsPerHand * 4, 4, false},
    {"annotations", "before", 12, 4, true},
    {"annotations", "after", 12, 4, true},
    {"ground_truth_joints", "joints", kFrameJoints * 3 * 4, 4, false},
    {"ground_truth_hands", "betas", -1, 4, false},
    {"ground_truth_hands", "global_orient", 12, 4, false},
    {"ground_truth_hands", "hand_pose", 180, 4, false},
    {"ground_truth_hands", "translation", 12, 4, false},
    {"ground_truth_cameras", "intrinsics", 32, 8, false},
    {"ground_truth_cameras", "distortion", -1, 8, false},
    {"ground_truth_cameras", "cam_from_world", 56, 8, false},
    {"ground_truth_views", "occlusion", kFrameJoints * 4, 4, false},
    {"generated_motions", "joints", -1, kFrameJoints * 3 * 4, false},
};
}  // namespace

std::span<const BlobRule> BlobRules() { return kBlobRules; }

namespace {

// Runs `sql` (read-only) and returns each row's columns joined by spaces, at most `limit` rows (0: all).
std::vector<std::string> QueryRows(sqlite3* db, const std::string& sql, int limit, const std::string& prefix) {
  std::vector<std::string> out;
  sqlite3_stmt* st = nullptr;
  int rc = sqlite3_prepare_v2(db, sql.c_str(), -1, &st, nullptr);
  if (rc != SQLITE_OK) {
    out.push_back(prefix + SafeText(sqlite3_errmsg(db)));
    return out;
  }
  while ((rc = sqlite3_step(st)) == SQLITE_ROW) {
    std::string row;
    for (int c = 0; c < sqlite3_column_count(st); ++c) {
      const auto* t = sqlite3_column_text(st, c);
      row += (c ? " " : "") + std::string(t ? reinterpret_cast<const char*>(t) : "NULL");
    }
    out.push_back(prefix + SafeText(row));
    if (limit > 0 && static_cast<int>(out.size()) >= limit) break;
  }
  if (rc != SQLITE_DONE && rc != SQLITE_ROW) out.push_back(prefix + SafeText(sqlite3_errmsg(db)));
  sqlite3_finalize(st);
  return out;
}

// The first kV1Tables of schema::kTables belong to v1, the rest to v2.
constexpr size_t kV1Tables = 20;

std::vector<std::string> SchemaProblems(sqlite3* db, int64_t version) {
  std::vector<std::string> out;
  std::set<std::string> present;
  for (const auto& row : QueryRows(db, "SELECT name FROM sqlite_master WHERE type = 'table'", 0, ""))
    present.insert(row);
  const size_t n = sizeof(schema::kTables) / sizeof(schema::kTables[0]);
  bool any = false;
  for (size_t i = 0; i < n; ++i) any = any || present.count(schema::kTables[i]);
  if (version <= 0) {
    if (any)
      out.push_back(fmt::format("schema version {} (user_version) but the catalogue's tables exist: the version "
                                "was lost, not a new file", version));
    return out;
  }
  for (size_t i = 0; i < n; ++i) {
    const bool expected = i < kV1Tables || version >= 2;
    if (expected && !present.count(schema::kTables[i]))
      out.push_back(fmt::format("table {} is missing (schema v{})", schema::kTables[i], version));
    if (!expected && present.count(schema::kTables[i]))
      out.push_back(fmt::format("table {} of schema v2 exists in a v{} catalogue (a half-made migration)",
                                schema::kTables[i], version));
  }
  // Columns later versions add (v3: the runs' state), where their table is there.
  for (const auto& added : schema::kAddedColumns) {
    if (!present.count(added.table)) continue;
    const bool has = !QueryRows(db, fmt::format("SELECT name FROM pragma_table_info('{}') WHERE name = '{}'",
                                                added.table, added.column), 1, "").empty();
    if (version >= added.version && !has)
      out.push_back(fmt::format("column {}.{} is missing (schema v{})", added.table, added.column, version));
    if (version < added.version && has)
      out.push_back(fmt::format("column {}.{} of schema v{} exists in a v{} catalogue (a half-made migration)",
                                added.table, added.column, added.version, version));
  }
  return out;
}

std::vector<std::string> ContentProblems(sqlite3* db, int limit, int64_t* blobs_checked) {
  std::vector<std::string> out;
  auto add = [&](std::vector<std::string> rows) {
    for (auto& r : rows) out.push_back(std::move(r));
  };
  add(QueryRows(db, "PRAGMA foreign_key_check", limit, "foreign key (table rowid parent fkid): "));
  for (const auto& rule : kBlobRules) {
    // Identifiers come from the constant table above. A blob of another type (text, a number) breaks the
    // contract as much as one of the wrong size.
    std::string cond = rule.bytes >= 0 ? fmt::format("length({0}) != {1}", rule.column, rule.bytes)
                                       : fmt::format("length({0}) % {1} != 0", rule.column, rule.unit);
    cond = fmt::format("typeof({0}) != 'blob' OR {1}", rule.column, cond);
    if (!rule.nullable) cond = fmt::format("{0} IS NULL OR {1}", rule.column, cond);
    else cond = fmt::format("{0} IS NOT NULL AND ({1})", rule.column, cond);
    const std::string table = rule.table;
    const bool without_rowid = table == "view_scores" || table == "frame_images" || table == "ground_truth_views" ||
                               table == "keypoints2d";
    const std::string keys = without_rowid ? "frame_id, camera_id" : "rowid";
    const std::string sql = fmt::format("SELECT {3}, typeof({1}), length({1}) FROM {0} WHERE {2} LIMIT {4}",
                                        rule.table, rule.column, cond, keys, limit > 0 ? limit : 20);
    add(QueryRows(db, sql, limit, fmt::format("blob shape {}.{}: bad row ", rule.table, rule.column)));
    if (limit == 0) {
      const auto count = QueryRows(db, fmt::format("SELECT count(*) FROM {}", rule.table), 1, "");
      if (!count.empty()) *blobs_checked += std::atoll(count[0].c_str());
    }
    if (limit > 0 && static_cast<int>(out.size()) >= limit) return out;
  }
  // The project's own rules, which the schema's CHECKs may not have enforced (ignore_check_constraints, other
  // programs): sizes > 0 and names CheckName accepts. Only in the full check (`limit` 0), not on every open.
  if (limit > 0) return out;
  add(QueryRows(db, "SELECT camera_id, name, width, height FROM cameras WHERE width <= 0 OR height <= 0 "
                "OR typeof(width) != 'integer' OR typeof(height) != 'integer'",
                limit, "rule cameras (camera_id name width height): image size must be positive: "));
  for (const auto& [table, key] : kNamedTables) {
    sqlite3_stmt* st = nullptr;
    const std::string sql = fmt::format("SELECT {}, name FROM {}", key, table);
    if (sqlite3_prepare_v2(db, sql.c_str(), -1, &st, nullptr) != SQLITE_OK) continue;
    while (sqlite3_step(st) == SQLITE_ROW) {
      const auto* t = sqlite3_column_text(st, 1);
      const std::string name = t ? std::string(reinterpret_cast<const char*>(t), sqlite3_column_bytes(st, 1)) : "";
      try {
        CheckName(name, fmt::format("{}.name", table));
      } catch (const InputError& e) {
        out.push_back(fmt::format("rule {} ({} {}): {}", table, key, sqlite3_column_int64(st, 0), e.what()));
        if (limit > 0 && static_cast<int>(out.size()) >= limit) break;
      }
    }
    sqlite3_finalize(st);
    if (limit > 0 && static_cast<int>(out.size()) >= limit) return out;
  }
  // Names people type (annotators; a take's category) follow the text rule (core/safe_text.h TextNameProblem):
  // another program, or a handrig before issue 19, may have stored bytes that are no text. Readers escape them;
  // check lists them, quoted printable. A table missing here (a v1 catalogue) is the schema check's to report.
  for (const TextColumn& c : kTextNameColumns) {
    sqlite3_stmt* st = nullptr;
    // Distinct values: one problem per bad name, with the first row that holds it and how many do.
    const std::string sql = fmt::format("SELECT CAST({2} AS BLOB), min({1}), count(*) FROM {0} GROUP BY 1 ORDER BY 2",
                                        c.table, c.key, c.column);
    if (sqlite3_prepare_v2(db, sql.c_str(), -1, &st, nullptr) != SQLITE_OK) {
      sqlite3_finalize(st);
      continue;
    }
    while (sqlite3_step(st) == SQLITE_ROW) {
      const auto* b = static_cast<const char*>(sqlite3_column_blob(st, 0));
      const std::string text = b ? std::string(b, sqlite3_column_bytes(st, 0)) : "";
      if (c.may_be_empty && text.empty()) continue;
      const std::string problem = TextNameProblem(text);
      if (problem.empty()) continue;
      const int64_t rows = sqlite3_column_int64(st, 2);
      out.push_back(fmt::format("rule {0}.{1} ({2} {3}{4}): '{5}' {6}", c.table, c.column, c.key,
                                sqlite3_column_int64(st, 1), rows > 1 ? fmt::format(" and {} more rows", rows - 1) : "",
                                PrintableText(text), problem));
    }
    sqlite3_finalize(st);
  }
  return out;
}

}  // namespace

namespace {
CheckReport CheckDatabase(sqlite3* db, int64_t version) {
  CheckReport report;
  std::vector<std::string> integrity;
  for (auto& p : QueryRows(db, "PRAGMA integrity_check", 0, "integrity: "))
    if (p != "integrity: ok") integrity.push_back(std::move(p));
  std::vector<std::string> content = ContentProblems(db, 0, &report.blobs_checked);
  // integrity_check reports a failed CHECK constraint per row on a read-write connection (not on a read-only
  // one), without the row; where the project's rules list that table's rows, their lines say it better.
  const std::string check_failed = "integrity: CHECK constraint failed in ";
  for (auto& p : integrity) {
    if (p.rfind(check_failed, 0) == 0) {
      const std::string table = p.substr(check_failed.size());
      const bool covered = std::any_of(content.begin(), content.end(), [&](const std::string& c) {
        return c.rfind("rule " + table + " ", 0) == 0 || c.rfind("rule " + table + ".", 0) == 0;
      });
      if (covered) continue;
    }
    report.problems.push_back(std::move(p));
  }
  for (auto& p : SchemaProblems(db, version)) report.problems.push_back("schema: " + p);
  for (auto& p : content) report.problems.push_back(std::move(p));
  // A stage stopped part-way (killed, failed, interrupted) or still running: which frames are of which run.
  for (auto& p : UnfinishedRunProblems(db, version)) report.problems.push_back(std::move(p));
  return report;
}
}  // namespace

CheckReport Catalog::Check() const {
  if (pg_) return CheckPostgresCatalog(*this);
  return CheckDatabase(db_, schema_version());
}

CheckReport CheckCatalogFile(const fs::path& path) {
  if (IsPostgresUri(path.string())) return Catalog(path, OpenMode::kReadOnly).Check();
  std::error_code ec;
  if (fs::symlink_status(path, ec).type() == fs::file_type::not_found)
    ThrowInput("{}: no catalogue here (create one with 'handrig-catalog init --catalog {}')", path.string(),
               path.string());
  ExpectFile(path, "--catalog");
  // What is not a handrig catalogue at all (not SQLite, another application, a newer schema, truncated) is
  // refused as on open; a damaged one is opened and every problem listed.
  ProbeExisting(path, /*check_contents=*/false);
  sqlite3* db = OpenCatalogForReading(path);
  const auto version = QueryRows(db, "PRAGMA user_version", 1, "");
  const CheckReport report = CheckDatabase(db, version.empty() ? 0 : std::atoll(version[0].c_str()));
  sqlite3_close(db);
  return report;
}

}  // namespace handrig
