#include "core/catalog_postgres.h"

#include <libpq-fe.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <cstdlib>
#include <cstring>
#include <regex>
#include <set>
#include <thread>

#include "core/catalog.h"
#include "core/catalog_internal.h"
#include "core/catalog_runs.h"
#include "core/catalog_schema.h"
#include "core/error.h"
#include "core/safe_text.h"

namespace handrig {

namespace {

// Type OIDs of the server's built-in types (pg_type.h is in the server's headers, not libpq's).
constexpr Oid kBool = 16, kBytea = 17, kName = 19, kInt8 = 20, kInt2 = 21, kInt4 = 23, kText = 25, kOid = 26,
              kFloat4 = 700, kFloat8 = 701, kUnknown = 705, kVarchar = 1043, kNumeric = 1700;

// Key of the advisory lock writers take: the catalogue's application id ("HRIG"); advisory locks are per database.
constexpr int64_t kWriteLockKey = kCatalogApplicationId;

uint64_t ReadBig(const char* p, int bytes) {
  uint64_t v = 0;
  for (int i = 0; i < bytes; ++i) v = (v << 8) | static_cast<unsigned char>(p[i]);
  return v;
}
std::string WriteBig(uint64_t v, int bytes) {
  std::string s(bytes, '\0');
  for (int i = bytes - 1; i >= 0; --i, v >>= 8) s[i] = static_cast<char>(v & 0xff);
  return s;
}

// A binary NUMERIC (sums and averages of integers): int16 ndigits, weight, sign, dscale, then base-10000 digits.
double NumericValue(const char* p, int len) {
  if (len < 8) return 0;
  const int ndigits = static_cast<int16_t>(ReadBig(p, 2));
  const int weight = static_cast<int16_t>(ReadBig(p + 2, 2));
  const int sign = static_cast<uint16_t>(ReadBig(p + 4, 2));
  if (sign == 0xC000) return std::numeric_limits<double>::quiet_NaN();
  double v = 0;
  for (int i = 0; i < ndigits && 8 + 2 * i + 2 <= len; ++i)
    v += static_cast<double>(ReadBig(p + 8 + 2 * i, 2)) * std::pow(10000.0, weight - i);
  return sign == 0x4000 ? -v : v;
}

// Identity columns of the tables that have one (an INSERT into them returns the new id, as last_insert_rowid).
const std::map<std::string, std::string>& IdColumns() {
  static const std::map<std::string, std::string> m = {
      {"sessions", "session_id"},   {"cameras", "camera_id"},         {"calibrations", "calibration_id"},
      {"recordings", "recording_id"}, {"sequences", "sequence_id"},   {"frames", "frame_id"},
      {"models", "model_id"},       {"annotations", "annotation_id"}, {"generated_motions", "motion_id"},
      {"runs", "run_id"}};
  return m;
}

// Primary keys, for INSERT OR REPLACE (every use in the catalogue replaces on the primary key).
const std::map<std::string, std::vector<std::string>>& PrimaryKeys() {
  static const std::map<std::string, std::vector<std::string>> m = {
      {"sessions", {"session_id"}},
      {"cameras", {"camera_id"}},
      {"calibrations", {"calibration_id"}},
      {"camera_parameters", {"calibration_id", "camera_id"}},
      {"recordings", {"recording_id"}},
      {"sequences", {"sequence_id"}},
      {"frames", {"frame_id"}},
      {"frame_images", {"frame_id", "camera_id"}},
      {"keypoints2d", {"frame_id", "camera_id", "source"}},
      {"keypoints3d", {"frame_id"}},
      {"view_scores", {"frame_id", "camera_id"}},
      {"models", {"model_id"}},
      {"hand_fits", {"frame_id", "hand"}},
      {"annotations", {"annotation_id"}},
      {"ground_truth_joints", {"frame_id"}},
      {"ground_truth_hands", {"frame_id", "hand"}},
      {"ground_truth_cameras", {"session_id", "camera_id"}},
      {"ground_truth_views", {"frame_id", "camera_id"}},
      {"generated_motions", {"motion_id"}},
      {"runs", {"run_id"}},
      {"frame_claims", {"frame_id"}},
      {"frame_status", {"frame_id"}},
      {"view_choices", {"frame_id", "slot"}}};
  return m;
}

std::string Trim(std::string s) {
  while (!s.empty() && (s.back() == '\n' || s.back() == ' ' || s.back() == '\r')) s.pop_back();
  size_t a = 0;
  while (a < s.size() && (s[a] == ' ' || s[a] == '\n')) ++a;
  return s.substr(a);
}

std::string FirstLine(const std::string& s) {
  const std::string t = Trim(s);
  const size_t nl = t.find('\n');
  return nl == std::string::npos ? t : t.substr(0, nl);
}

// Where a URI points, for messages: host:port/database (libpq's defaults and environment filled in).
std::string ServerOf(const std::string& uri) {
  char* err = nullptr;
  PQconninfoOption* opts = PQconninfoParse(uri.c_str(), &err);
  if (!opts) {
    if (err) PQfreemem(err);
    return MaskPostgresUri(uri);
  }
  std::string host, port, db, user;
  for (PQconninfoOption* o = opts; o->keyword; ++o) {
    const std::string k = o->keyword;
    const char* v = o->val;
    if (k == "host" && v) host = v;
    if (k == "hostaddr" && v && host.empty()) host = v;
    if (k == "port" && v) port = v;
    if (k == "dbname" && v) db = v;
    if (k == "user" && v) user = v;
  }
  PQconninfoFree(opts);
  auto env = [](const char* name, const char* fallback) {
    const char* v = std::getenv(name);
    return std::string(v && *v ? v : fallback);
  };
  if (host.empty()) host = env("PGHOST", "localhost");
  if (port.empty()) port = env("PGPORT", "5432");
  if (db.empty()) db = env("PGDATABASE", user.empty() ? env("PGUSER", "").c_str() : user.c_str());
  return fmt::format("{}:{}/{}", host, port, db);
}

void IgnoreNotice(void*, const char*) {}

}  // namespace

const std::vector<std::string>& PrimaryKeyColumns(const std::string& table) {
  const auto it = PrimaryKeys().find(table);
  HR_CHECK(it != PrimaryKeys().end(), "table {} has no known primary key", table);
  return it->second;
}

bool IsPostgresUri(std::string_view t) {
  return t.rfind("postgresql://", 0) == 0 || t.rfind("postgres://", 0) == 0;
}

std::string MaskPostgresUri(std::string_view uri_view) {
  std::string uri(uri_view);
  // user:password@ in the authority.
  const size_t scheme = uri.find("://");
  if (scheme != std::string::npos) {
    const size_t start = scheme + 3;
    const size_t end = uri.find_first_of("/?", start);
    const size_t at = uri.rfind('@', end == std::string::npos ? std::string::npos : end);
    if (at != std::string::npos && at >= start) {
      const size_t colon = uri.find(':', start);
      if (colon != std::string::npos && colon < at) uri.replace(colon + 1, at - colon - 1, "****");
    }
  }
  // password=... among the query parameters.
  for (size_t p = uri.find("password="); p != std::string::npos; p = uri.find("password=", p + 1)) {
    if (p > 0 && uri[p - 1] != '?' && uri[p - 1] != '&') continue;
    const size_t v = p + 9;
    const size_t e = uri.find('&', v);
    uri.replace(v, (e == std::string::npos ? uri.size() : e) - v, "****");
  }
  return uri;
}

void PgResultDeleter::operator()(pg_result* r) const { PQclear(r); }

PgConnection::PgConnection(const std::string& uri, bool read_only) : display_(MaskPostgresUri(uri)) {
  const char* timeout_env = std::getenv("HANDRIG_PG_CONNECT_TIMEOUT_S");
  const std::string timeout = timeout_env && *timeout_env ? timeout_env : "10";
  // connect_timeout first: a value in the URI (expanded from dbname) overrides it.
  const char* keys[] = {"connect_timeout", "fallback_application_name", "dbname", nullptr};
  const char* values[] = {timeout.c_str(), "handrig", uri.c_str(), nullptr};
  conn_ = PQconnectdbParams(keys, values, /*expand_dbname=*/1);
  if (!conn_) ThrowInput("{}: cannot connect (out of memory)", display_);
  if (PQstatus(conn_) != CONNECTION_OK) {
    std::string why = FirstLine(PQerrorMessage(conn_));
    PQfinish(conn_);
    conn_ = nullptr;
    // libpq's text names the address; what it means for the user comes first.
    const std::string server = ServerOf(uri);
    if (why.find("timeout expired") != std::string::npos)
      ThrowInput("{}: cannot reach the PostgreSQL server {} within {} s (connect_timeout): {}", display_, server,
                 timeout, why);
    if (why.find("password authentication failed") != std::string::npos ||
        why.find("no password supplied") != std::string::npos)
      ThrowInput("{}: the PostgreSQL server {} refused the login: {} (the password comes from ~/.pgpass, "
                 "PGPASSFILE, PGPASSWORD or a service file; docs/team.md)", display_, server, why);
    if (why.find("does not exist") != std::string::npos)
      ThrowInput("{}: {}: {} (create it as docs/team.md shows)", display_, server, why);
    ThrowInput("{}: cannot connect to the PostgreSQL server {}: {}", display_, server, why);
  }
  PQsetNoticeProcessor(conn_, IgnoreNotice, nullptr);
  Exec("SET client_min_messages = warning", "configuring the session");
  if (read_only) Exec("SET default_transaction_read_only = on", "configuring the session");
  read_only_ = read_only;
}

PgConnection::~PgConnection() {
  if (conn_) PQfinish(conn_);
}

std::string PgConnection::server() const {
  if (!conn_) return display_;
  const char* h = PQhost(conn_);
  const char* p = PQport(conn_);
  const char* d = PQdb(conn_);
  return fmt::format("{}:{}/{}", h ? h : "", p ? p : "", d ? d : "");
}

void PgConnection::Fail(const pg_result* r, const std::string& context) const {
  const char* state_p = r ? PQresultErrorField(r, PG_DIAG_SQLSTATE) : nullptr;
  const std::string state = state_p ? state_p : "";
  std::string msg = FirstLine(r ? PQresultErrorMessage(r) : PQerrorMessage(conn_));
  if (msg.empty()) msg = FirstLine(PQerrorMessage(conn_));
  if (PQstatus(conn_) == CONNECTION_BAD || state.rfind("08", 0) == 0 || state == "57P01" || state == "57P02" ||
      state == "57P03")
    throw CatalogOffline(SafeText(fmt::format(
        "{}: offline: the PostgreSQL server {} went away while {} ({}); nothing of this transaction was stored",
        display_, server(), context, msg)));
  if (state.rfind("23", 0) == 0)
    ThrowInput("{}: {} violates the catalogue's constraints: {}", display_, context, msg);
  if (state == "53100")
    ThrowInput("{}: the server's disk is full while {} ({}); nothing of this transaction was stored", display_,
               context, msg);
  if (state.rfind("53", 0) == 0 || state.rfind("54", 0) == 0)
    ThrowInput("{}: the server is out of resources while {} ({})", display_, context, msg);
  if (state == "25006")
    ThrowInput("{}: the catalogue is read-only here while {} ({})", display_, context, msg);
  if (state == "42501")
    ThrowInput("{}: the server refused {} (permission denied: {}); docs/team.md shows the grants", display_,
               context, msg);
  if (state == "40001" || state == "40P01" || state == "55P03" || state == "57014")
    ThrowInput("{}: the catalogue is busy while {} ({})", display_, context, msg);
  if (state == "22P02" || state == "22003" || state == "22021")
    ThrowInput("{}: a value the catalogue cannot hold while {} ({})", display_, context, msg);
  ThrowBug(fmt::format("{}: PostgreSQL error {} ({}) while {}", display_, state, msg, context));
}

bool PgConnection::EnsureConnected() {
  if (PQstatus(conn_) == CONNECTION_OK) return false;
  PQreset(conn_);
  if (PQstatus(conn_) != CONNECTION_OK)
    throw CatalogOffline(SafeText(fmt::format("{}: offline: cannot reach the PostgreSQL server {} ({})", display_,
                                              server(), FirstLine(PQerrorMessage(conn_)))));
  // A new session: its server-side statements and settings are gone.
  prepared_.clear();
  PQsetNoticeProcessor(conn_, IgnoreNotice, nullptr);
  Exec("SET client_min_messages = warning", "configuring the session");
  if (read_only_) Exec("SET default_transaction_read_only = on", "configuring the session");
  return true;
}

void PgConnection::Exec(const std::string& sql, const char* context) const {
  PgResult r(PQexec(conn_, sql.c_str()));
  const auto status = r ? PQresultStatus(r.get()) : PGRES_FATAL_ERROR;
  if (status != PGRES_COMMAND_OK && status != PGRES_TUPLES_OK) Fail(r.get(), context);
}

PgResult PgConnection::Query(const std::string& sql, const char* context) const {
  PgResult r(PQexecParams(conn_, sql.c_str(), 0, nullptr, nullptr, nullptr, nullptr, 0));
  const auto status = r ? PQresultStatus(r.get()) : PGRES_FATAL_ERROR;
  if (status != PGRES_COMMAND_OK && status != PGRES_TUPLES_OK) Fail(r.get(), context);
  return r;
}

const std::string& PgConnection::Prepared(const std::string& sql, const std::vector<unsigned>& types) const {
  std::string key = sql;
  key.push_back('\0');
  for (unsigned t : types) key += std::to_string(t) + ",";
  auto it = prepared_.find(key);
  if (it != prepared_.end()) return it->second;
  const std::string name = "hr" + std::to_string(prepared_.size() + 1);
  std::vector<Oid> oids(types.begin(), types.end());
  PgResult r(PQprepare(conn_, name.c_str(), sql.c_str(), static_cast<int>(oids.size()), oids.data()));
  if (!r || PQresultStatus(r.get()) != PGRES_COMMAND_OK)
    Fail(r.get(), "preparing '" + sql.substr(0, std::min<size_t>(sql.find_first_of("(\n"), 60)) + "'");
  return prepared_.emplace(std::move(key), name).first->second;
}

const std::vector<std::string>& PgConnection::Columns(const std::string& table) const {
  auto it = columns_.find(table);
  if (it != columns_.end()) return it->second;
  PgResult r = Query(fmt::format("SELECT column_name FROM information_schema.columns WHERE table_schema = "
                                 "current_schema() AND table_name = '{}' ORDER BY ordinal_position",
                                 table),
                     "reading the schema");
  std::vector<std::string> names;
  for (int i = 0; i < PQntuples(r.get()); ++i) names.push_back(PQgetvalue(r.get(), i, 0));
  return columns_.emplace(table, std::move(names)).first->second;
}

// ---------------------------------------------------------------------------------------------------
// Statements

PgStatement::PgStatement(PgConnection& connection, const char* sql) : connection_(connection) {
  sql_ = TranslateToPostgres(sql, &returns_id_);
  std::string s(sql);
  context_ = "running '" + s.substr(0, std::min<size_t>(s.find_first_of("(\n"), 60)) + "'";
}

void PgStatement::Bind(int i, unsigned type, std::string value, bool null) {
  HR_CHECK(i >= 1 && i <= 65535, "parameter {}", i);
  result_.reset();
  if (static_cast<size_t>(i) > types_.size()) {
    types_.resize(i, 0);
    values_.resize(i);
    nulls_.resize(i, 1);
  }
  types_[i - 1] = type;
  values_[i - 1] = std::move(value);
  nulls_[i - 1] = null;
}

void PgStatement::BindNull(int i) { Bind(i, 0, {}, true); }
void PgStatement::BindInt(int i, int64_t v) { Bind(i, kInt8, WriteBig(static_cast<uint64_t>(v), 8), false); }
void PgStatement::BindReal(int i, double v) {
  uint64_t bits;
  std::memcpy(&bits, &v, 8);
  Bind(i, kFloat8, WriteBig(bits, 8), false);
}
void PgStatement::BindText(int i, std::string_view v) { Bind(i, kText, std::string(v), false); }
void PgStatement::BindBlob(int i, const void* data, size_t bytes) {
  Bind(i, kBytea, std::string(static_cast<const char*>(data), bytes), false);
}

void PgStatement::Execute() {
  const std::string& name = connection_.Prepared(sql_, types_);
  const int n = static_cast<int>(types_.size());
  std::vector<const char*> values(n);
  std::vector<int> lengths(n), formats(n, 1);
  for (int i = 0; i < n; ++i) {
    values[i] = nulls_[i] ? nullptr : values_[i].data();
    lengths[i] = static_cast<int>(values_[i].size());
  }
  result_.reset(PQexecPrepared(connection_.conn(), name.c_str(), n, values.data(), lengths.data(), formats.data(),
                               /*resultFormat=*/1));
  const auto status = result_ ? PQresultStatus(result_.get()) : PGRES_FATAL_ERROR;
  if (status != PGRES_COMMAND_OK && status != PGRES_TUPLES_OK) {
    PgResult failed = std::move(result_);
    connection_.Fail(failed.get(), context_);
  }
  const char* changed = PQcmdTuples(result_.get());
  connection_.last_changes = changed && *changed ? std::atoll(changed) : 0;
  rows_ = PQntuples(result_.get());
  if (returns_id_) {
    if (rows_ > 0) connection_.last_insert_id = Int64At(rows_ - 1);
    rows_ = 0;  // the RETURNING is the statement's own, not rows its caller reads
  }
  row_ = -1;
}

bool PgStatement::Step() {
  if (!result_) Execute();
  if (++row_ < rows_) return true;
  result_.reset();  // as SQLite's auto-reset: the next Step runs the statement again
  return false;
}

void PgStatement::Reset() {
  result_.reset();
  types_.clear();
  values_.clear();
  nulls_.clear();
}

void PgStatement::ResetRows() { result_.reset(); }

int64_t PgStatement::Int64At(int row) const {
  const char* p = PQgetvalue(result_.get(), row, 0);
  return static_cast<int64_t>(ReadBig(p, PQgetlength(result_.get(), row, 0)));
}

bool PgStatement::IsNull(int col) const { return !result_ || PQgetisnull(result_.get(), row_, col); }

int64_t PgStatement::Int(int col) const {
  if (IsNull(col)) return 0;
  const char* p = PQgetvalue(result_.get(), row_, col);
  const int len = PQgetlength(result_.get(), row_, col);
  switch (PQftype(result_.get(), col)) {
    case kInt8:
      return static_cast<int64_t>(ReadBig(p, 8));
    case kInt4:
    case kOid:
      return static_cast<int32_t>(ReadBig(p, 4));
    case kInt2:
      return static_cast<int16_t>(ReadBig(p, 2));
    case kBool:
      return len > 0 && p[0] != 0;
    case kFloat8:
    case kFloat4:
    case kNumeric:
      return static_cast<int64_t>(Real(col));
    default:
      return std::atoll(std::string(p, len).c_str());
  }
}

double PgStatement::Real(int col) const {
  if (IsNull(col)) return 0;
  const char* p = PQgetvalue(result_.get(), row_, col);
  const int len = PQgetlength(result_.get(), row_, col);
  switch (PQftype(result_.get(), col)) {
    case kFloat8: {
      const uint64_t bits = ReadBig(p, 8);
      double v;
      std::memcpy(&v, &bits, 8);
      return v;
    }
    case kFloat4: {
      const uint32_t bits = static_cast<uint32_t>(ReadBig(p, 4));
      float v;
      std::memcpy(&v, &bits, 4);
      return v;
    }
    case kNumeric:
      return NumericValue(p, len);
    case kInt8:
    case kInt4:
    case kInt2:
    case kBool:
    case kOid:
      return static_cast<double>(Int(col));
    default:
      return std::atof(std::string(p, len).c_str());
  }
}

std::string_view PgStatement::Bytes(int col) const {
  if (IsNull(col)) return {};
  const Oid type = PQftype(result_.get(), col);
  const char* p = PQgetvalue(result_.get(), row_, col);
  const int len = PQgetlength(result_.get(), row_, col);
  if (type == kBytea || type == kText || type == kVarchar || type == kName || type == kUnknown) return {p, size_t(len)};
  // A number read as text (SQLite converts on the fly): its decimal form.
  thread_local std::string text;
  if (type == kFloat8 || type == kFloat4 || type == kNumeric) text = fmt::format("{}", Real(col));
  else text = std::to_string(Int(col));
  return text;
}

int PgStatement::ColumnCount() const { return result_ ? PQnfields(result_.get()) : 0; }
std::string PgStatement::ColumnName(int col) const {
  const char* n = result_ ? PQfname(result_.get(), col) : nullptr;
  return n ? n : "";
}
int PgStatement::KindOf(int col) const {
  if (IsNull(col)) return 0;
  switch (PQftype(result_.get(), col)) {
    case kInt8:
    case kInt4:
    case kInt2:
    case kBool:
    case kOid:
      return 1;
    case kFloat8:
    case kFloat4:
    case kNumeric:
      return 2;
    case kBytea:
      return 4;
    default:
      return 3;
  }
}

// ---------------------------------------------------------------------------------------------------
// SQL translation

std::string TranslateToPostgres(std::string_view sql, bool* returns_id) {
  std::string out;
  out.reserve(sql.size() + 64);
  int max_param = 0;
  bool in_string = false;
  for (size_t i = 0; i < sql.size(); ++i) {
    const char c = sql[i];
    if (in_string) {
      out += c;
      if (c == '\'') in_string = false;
      continue;
    }
    if (c == '\'') {
      in_string = true;
      out += c;
      continue;
    }
    if (c == '?') {
      size_t j = i + 1;
      while (j < sql.size() && std::isdigit(static_cast<unsigned char>(sql[j]))) ++j;
      const int n = j > i + 1 ? std::atoi(std::string(sql.substr(i + 1, j - i - 1)).c_str()) : max_param + 1;
      max_param = std::max(max_param, n);
      out += "$" + std::to_string(n);
      i = j - 1;
      continue;
    }
    out += c;
  }
  // INSERT OR REPLACE / OR IGNORE INTO table(columns) ...
  static const std::regex insert_re(R"(^\s*INSERT\s+(OR\s+(REPLACE|IGNORE)\s+)?INTO\s+(\w+)\s*\(([^)]*)\))",
                                    std::regex::icase);
  std::smatch m;
  if (returns_id) *returns_id = false;
  if (std::regex_search(out, m, insert_re)) {
    const std::string mode = m[2].str();
    const std::string table = m[3].str();
    std::string upper_mode = mode;
    std::transform(upper_mode.begin(), upper_mode.end(), upper_mode.begin(), ::toupper);
    if (!mode.empty()) {
      const std::string head = "INSERT INTO " + table + "(" + m[4].str() + ")";
      out = head + out.substr(m.position(0) + m.length(0));
      if (upper_mode == "IGNORE") {
        out += " ON CONFLICT DO NOTHING";
      } else {
        const auto pk = PrimaryKeys().find(table);
        HR_CHECK(pk != PrimaryKeys().end(), "INSERT OR REPLACE into {}: no primary key known", table);
        std::vector<std::string> cols;
        std::string list = m[4].str();
        for (size_t a = 0; a <= list.size();) {
          size_t b = list.find(',', a);
          if (b == std::string::npos) b = list.size();
          cols.push_back(Trim(list.substr(a, b - a)));
          a = b + 1;
        }
        std::string set;
        for (const auto& col : cols)
          if (std::find(pk->second.begin(), pk->second.end(), col) == pk->second.end())
            set += (set.empty() ? "" : ", ") + col + " = EXCLUDED." + col;
        std::string keys;
        for (const auto& k : pk->second) keys += (keys.empty() ? "" : ", ") + k;
        out += " ON CONFLICT (" + keys + ")" + (set.empty() ? " DO NOTHING" : " DO UPDATE SET " + set);
      }
    }
    const auto id = IdColumns().find(table);
    if (id != IdColumns().end() && out.find("RETURNING") == std::string::npos) {
      out += " RETURNING " + id->second;
      if (returns_id) *returns_id = true;
    }
  }
  return out;
}

std::string PostgresSchema(std::string_view sqlite_schema) {
  std::string s(sqlite_schema);
  s = std::regex_replace(s, std::regex(R"(\bINTEGER PRIMARY KEY,)"), "BIGINT GENERATED BY DEFAULT AS IDENTITY PRIMARY KEY,");
  s = std::regex_replace(s, std::regex(R"(\bINTEGER\b)"), "BIGINT");
  s = std::regex_replace(s, std::regex(R"(\bREAL\b)"), "DOUBLE PRECISION");
  s = std::regex_replace(s, std::regex(R"(\bBLOB\b)"), "BYTEA");
  s = std::regex_replace(s, std::regex(R"(\s*WITHOUT ROWID)"), "");
  return s;
}

// ---------------------------------------------------------------------------------------------------
// Schema, migration, the write lock

std::optional<int> PostgresSchemaVersion(const PgConnection& c, bool* other_tables) {
  PgResult tables = c.Query(
      "SELECT table_name FROM information_schema.tables WHERE table_schema = current_schema()", "reading the schema");
  bool meta = false;
  *other_tables = false;
  for (int i = 0; i < PQntuples(tables.get()); ++i) {
    const std::string name = PQgetvalue(tables.get(), i, 0);
    if (name == "handrig_meta") meta = true;
    else *other_tables = true;
  }
  if (!meta) return std::nullopt;
  PgResult r = c.Query("SELECT key, value FROM handrig_meta", "reading the schema version");
  int64_t app = 0, version = 0;
  for (int i = 0; i < PQntuples(r.get()); ++i) {
    const std::string key = PQgetvalue(r.get(), i, 0);
    const int64_t value = std::atoll(PQgetvalue(r.get(), i, 1));
    if (key == "application_id") app = value;
    if (key == "user_version") version = value;
  }
  if (app != kCatalogApplicationId)
    ThrowInput("{}: the database's handrig_meta is not a handrig catalogue's (application_id {:#x}); left as it is",
               c.display(), app);
  return static_cast<int>(version);
}

void MigratePostgres(PgConnection& c, int from_version) {
  if (from_version < 1) {
    c.Exec("CREATE TABLE handrig_meta(key TEXT PRIMARY KEY, value BIGINT NOT NULL)", "creating the catalogue");
    c.Exec(PostgresSchema(schema::kV1), "creating the catalogue (schema v1)");
    c.Exec(fmt::format("INSERT INTO handrig_meta VALUES('application_id', {}), ('user_version', 0)",
                       kCatalogApplicationId),
           "creating the catalogue");
  }
  if (from_version < 2) c.Exec(PostgresSchema(schema::kV2), "migrating the catalogue to schema v2");
  if (from_version < 3) c.Exec(PostgresSchema(schema::kV3), "migrating the catalogue to schema v3");
  c.Exec(fmt::format("UPDATE handrig_meta SET value = {} WHERE key = 'user_version'", kCatalogSchemaVersion),
         "setting the schema version");
}

void LockPostgresForWriting(const PgConnection& c) {
  c.Exec(fmt::format("SELECT pg_advisory_xact_lock({})", kWriteLockKey), "taking the catalogue's write lock");
}

bool TryLockPostgresForWriting(const PgConnection& c, int wait_ms) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::milliseconds(wait_ms);
  const std::string sql = fmt::format("SELECT pg_try_advisory_xact_lock({})", kWriteLockKey);
  for (;;) {
    PgResult r = c.Query(sql, "taking the catalogue's write lock");
    if (PQntuples(r.get()) == 1 && PQgetvalue(r.get(), 0, 0)[0] == 't') return true;
    if (std::chrono::steady_clock::now() >= deadline) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
}

// ---------------------------------------------------------------------------------------------------
// Bulk rows

PgCopyRows::PgCopyRows() : buf_("PGCOPY\n\377\r\n\0", 11) { buf_ += WriteBig(0, 4) + WriteBig(0, 4); }

PgCopyRows& PgCopyRows::Row(int fields) {
  buf_ += WriteBig(static_cast<uint64_t>(fields), 2);
  ++rows_;
  return *this;
}
PgCopyRows& PgCopyRows::Int(int64_t v) {
  buf_ += WriteBig(8, 4);
  buf_ += WriteBig(static_cast<uint64_t>(v), 8);
  return *this;
}
PgCopyRows& PgCopyRows::OptInt(const std::optional<int64_t>& v) {
  if (!v) return Null();
  return Int(*v);
}
PgCopyRows& PgCopyRows::Null() {
  buf_ += WriteBig(0xffffffffu, 4);
  return *this;
}
PgCopyRows& PgCopyRows::Real(double v) {
  if (!std::isfinite(v)) return Null();
  uint64_t bits;
  std::memcpy(&bits, &v, 8);
  buf_ += WriteBig(8, 4);
  buf_ += WriteBig(bits, 8);
  return *this;
}
PgCopyRows& PgCopyRows::Bytes(const void* data, size_t bytes) {
  buf_ += WriteBig(static_cast<uint64_t>(bytes), 4);
  buf_.append(static_cast<const char*>(data), bytes);
  return *this;
}

namespace {
// COPY of `rows` into `table`(`columns`). False with SQLSTATE 23505 (a row of the same key exists) when
// `unique_may_fail`; any other failure throws.
bool CopyInto(const PgConnection& c, const std::string& table, const std::string& columns, const std::string& data,
              bool unique_may_fail) {
  const std::string what = "COPY into " + table;
  {
    PgResult r(PQexec(c.conn(), fmt::format("COPY {}({}) FROM STDIN (FORMAT binary)", table, columns).c_str()));
    if (!r || PQresultStatus(r.get()) != PGRES_COPY_IN) c.Fail(r.get(), what);
  }
  const std::string trailer = WriteBig(0xffff, 2);
  for (size_t at = 0; at < data.size(); at += 1u << 20) {
    const size_t n = std::min<size_t>(1u << 20, data.size() - at);
    if (PQputCopyData(c.conn(), data.data() + at, static_cast<int>(n)) != 1) c.Fail(nullptr, what);
  }
  if (PQputCopyData(c.conn(), trailer.data(), 2) != 1 || PQputCopyEnd(c.conn(), nullptr) != 1) c.Fail(nullptr, what);
  PgResult r(PQgetResult(c.conn()));
  while (PgResult more{PQgetResult(c.conn())}) {
  }
  if (r && PQresultStatus(r.get()) == PGRES_COMMAND_OK) return true;
  const char* state = r ? PQresultErrorField(r.get(), PG_DIAG_SQLSTATE) : nullptr;
  if (unique_may_fail && state && std::string(state) == "23505") return false;
  c.Fail(r.get(), what);
}
}  // namespace

void UpsertByCopy(const PgConnection& c, const std::string& table, const PgCopyRows& rows) {
  if (rows.rows() == 0) return;
  const auto pk = PrimaryKeys().at(table);
  // The columns in the table's order, as the rows were written.
  const std::vector<std::string>& columns = c.Columns(table);
  std::string list, set, keys;
  for (const auto& col : columns) {
    list += (list.empty() ? "" : ", ") + col;
    if (std::find(pk.begin(), pk.end(), col) == pk.end()) set += (set.empty() ? "" : ", ") + col + " = EXCLUDED." + col;
  }
  for (const auto& k : pk) keys += (keys.empty() ? "" : ", ") + k;
  // New rows (an import after its sequence's rows were deleted, a first triangulation) go straight in; when a row of
  // the same key is there, that attempt is rolled back to the savepoint and the rows merge through a staging table.
  c.Exec("SAVEPOINT bulk_copy", "storing rows");
  if (CopyInto(c, table, list, rows.data(), /*unique_may_fail=*/true)) {
    c.Exec("RELEASE SAVEPOINT bulk_copy", "storing rows");
    return;
  }
  c.Exec("ROLLBACK TO SAVEPOINT bulk_copy; RELEASE SAVEPOINT bulk_copy", "storing rows");
  const std::string staging = table + "_load";
  c.Exec(fmt::format("CREATE TEMP TABLE IF NOT EXISTS {} (LIKE {}) ON COMMIT DELETE ROWS", staging, table),
         "preparing a bulk load");
  CopyInto(c, staging, list, rows.data(), false);
  c.Exec(fmt::format("INSERT INTO {0}({1}) SELECT {1} FROM {2} ON CONFLICT ({3}) DO {4}; TRUNCATE {2}", table, list,
                     staging, keys, set.empty() ? "NOTHING" : "UPDATE SET " + set),
         "storing rows");
}

std::vector<int64_t> NextIdentityValues(const PgConnection& c, const std::string& table, const std::string& column,
                                        size_t n) {
  PgResult r = c.Query(fmt::format("SELECT nextval(pg_get_serial_sequence('{}', '{}')) FROM generate_series(1, {}) "
                                   "ORDER BY 1",
                                   table, column, n),
                       "drawing ids");
  std::vector<int64_t> out;
  for (int i = 0; i < PQntuples(r.get()); ++i) out.push_back(std::atoll(PQgetvalue(r.get(), i, 0)));
  HR_CHECK(out.size() == n, "drew {} ids of {}", out.size(), n);
  return out;
}

void CopyKeypoints2d(const PgConnection& c, std::span<const Keypoints2dRow> rows) {
  PgCopyRows copy;
  for (const Keypoints2dRow& r : rows)
    copy.Row(4).Int(r.frame.value).Int(r.camera.value).Int(static_cast<int64_t>(r.source)).Array(r.points);
  UpsertByCopy(c, "keypoints2d", copy);
}

// ---------------------------------------------------------------------------------------------------
// handrig-catalog check

CheckReport CheckPostgresCatalog(const Catalog& catalog) {
  const PgConnection& c = *catalog.pg();
  CheckReport report;
  auto& out = report.problems;
  const int version = catalog.schema_version();
  std::set<std::string> present;
  {
    PgResult r = c.Query("SELECT table_name FROM information_schema.tables WHERE table_schema = current_schema()",
                         "reading the schema");
    for (int i = 0; i < PQntuples(r.get()); ++i) present.insert(PQgetvalue(r.get(), i, 0));
  }
  for (const char* table : schema::kTables)
    if (!present.count(table)) out.push_back(fmt::format("schema: table {} is missing (schema v{})", table, version));
  for (const auto& added : schema::kAddedColumns) {
    if (!present.count(added.table) || version < added.version) continue;
    PgResult r = c.Query(fmt::format("SELECT 1 FROM information_schema.columns WHERE table_schema = "
                                     "current_schema() AND table_name = '{}' AND column_name = '{}'",
                                     added.table, added.column),
                         "reading the schema");
    if (PQntuples(r.get()) == 0)
      out.push_back(fmt::format("schema: column {}.{} is missing (schema v{})", added.table, added.column, version));
  }
  // The server enforces the foreign keys and CHECKs itself; the blob contract and the project's rules are ours.
  for (const BlobRule& rule : BlobRules()) {
    if (!present.count(rule.table)) continue;
    std::string cond = rule.bytes >= 0 ? fmt::format("octet_length({0}) != {1}", rule.column, rule.bytes)
                                       : fmt::format("octet_length({0}) % {1} != 0", rule.column, rule.unit);
    cond = rule.nullable ? fmt::format("{0} IS NOT NULL AND ({1})", rule.column, cond)
                         : fmt::format("{0} IS NULL OR {1}", rule.column, cond);
    const auto pk = PrimaryKeys().at(rule.table);
    std::string keys;
    for (const auto& k : pk) keys += (keys.empty() ? "" : ", ") + k;
    PgResult r = c.Query(fmt::format("SELECT {3}, octet_length({1}) FROM {0} WHERE {2} LIMIT 20", rule.table,
                                     rule.column, cond, keys),
                         "checking the blob contract");
    for (int i = 0; i < PQntuples(r.get()); ++i) {
      std::string row;
      for (int col = 0; col < PQnfields(r.get()); ++col)
        row += (col ? " " : "") + std::string(PQgetisnull(r.get(), i, col) ? "NULL" : PQgetvalue(r.get(), i, col));
      out.push_back(fmt::format("blob shape {}.{}: bad row {}", rule.table, rule.column, row));
    }
    PgResult n = c.Query(fmt::format("SELECT count(*) FROM {}", rule.table), "counting rows");
    report.blobs_checked += std::atoll(PQgetvalue(n.get(), 0, 0));
  }
  for (const auto& [table, key] : kNamedTables) {
    if (!present.count(table)) continue;
    PgResult r = c.Query(fmt::format("SELECT {}, name FROM {}", key, table), "checking names");
    for (int i = 0; i < PQntuples(r.get()); ++i) {
      try {
        CheckName(PQgetvalue(r.get(), i, 1), fmt::format("{}.name", table));
      } catch (const InputError& e) {
        out.push_back(fmt::format("rule {} ({} {}): {}", table, key, PQgetvalue(r.get(), i, 0), e.what()));
      }
    }
  }
  for (const TextColumn& t : kTextNameColumns) {
    if (!present.count(t.table)) continue;  // the schema check lists it
    PgResult r = c.Query(fmt::format("SELECT {2}, min({1}), count(*) FROM {0} GROUP BY 1 ORDER BY 2", t.table,
                                     t.key, t.column),
                         "checking names");
    for (int i = 0; i < PQntuples(r.get()); ++i) {
      const std::string text(PQgetvalue(r.get(), i, 0), PQgetlength(r.get(), i, 0));
      if (t.may_be_empty && text.empty()) continue;
      const std::string problem = TextNameProblem(text);
      if (problem.empty()) continue;
      const int64_t rows = std::atoll(PQgetvalue(r.get(), i, 2));
      out.push_back(fmt::format("rule {0}.{1} ({2} {3}{4}): '{5}' {6}", t.table, t.column, t.key,
                                PQgetvalue(r.get(), i, 1), rows > 1 ? fmt::format(" and {} more rows", rows - 1) : "",
                                PrintableText(text), problem));
    }
  }
  for (auto& p : UnfinishedRunProblems(catalog)) out.push_back(std::move(p));
  return report;
}

}  // namespace handrig
