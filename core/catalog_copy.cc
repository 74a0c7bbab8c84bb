#include "core/catalog_copy.h"

#include <libpq-fe.h>
#include <spdlog/spdlog.h>

#include <cstring>

#include "core/catalog_internal.h"
#include "core/catalog_postgres.h"
#include "core/catalog_schema.h"
#include "core/error.h"

namespace handrig {

namespace {

constexpr uint64_t kFnvOffset = 0xcbf29ce484222325ull, kFnvPrime = 0x100000001b3ull;

void Mix(uint64_t* h, const void* data, size_t n) {
  const auto* p = static_cast<const unsigned char*>(data);
  for (size_t i = 0; i < n; ++i) *h = (*h ^ p[i]) * kFnvPrime;
}

// "SELECT * FROM table ORDER BY key": table and key names come from the schema's constants.
std::string SelectAll(const std::string& table) {
  std::string keys;
  for (const auto& k : PrimaryKeyColumns(table)) keys += (keys.empty() ? "" : ", ") + k;
  return "SELECT * FROM " + table + " ORDER BY " + keys;
}

// Adds one value: its kind, then its bytes (integers and reals as 8 little-endian bytes, text and blobs with their
// length first).
void MixValue(uint64_t* h, const Statement& st, int col) {
  const auto kind = st.KindOf(col);
  const unsigned char tag = static_cast<unsigned char>(kind);
  Mix(h, &tag, 1);
  switch (kind) {
    case Statement::Kind::kNull:
      break;
    case Statement::Kind::kInt: {
      const int64_t v = st.Int(col);
      Mix(h, &v, 8);
      break;
    }
    case Statement::Kind::kReal: {
      const double v = st.Real(col);
      Mix(h, &v, 8);
      break;
    }
    case Statement::Kind::kText:
    case Statement::Kind::kBlob: {
      const std::string_view b = st.Raw(col);
      const uint64_t n = b.size();
      Mix(h, &n, 8);
      Mix(h, b.data(), b.size());
      break;
    }
  }
}

}  // namespace

std::string DigestText(uint64_t digest) { return fmt::format("{:016x}", digest); }

std::vector<TableDigest> DigestCatalog(const Catalog& catalog) {
  std::vector<TableDigest> out;
  for (const char* table : schema::kTables) {
    TableDigest d{table, 0, kFnvOffset};
    const std::string sql = SelectAll(table);
    Statement st(catalog, sql.c_str(), Statement::kUncached);
    while (st.Step()) {
      ++d.rows;
      for (int c = 0; c < st.ColumnCount(); ++c) MixValue(&d.digest, st, c);
    }
    out.push_back(d);
  }
  return out;
}

CopyResult CopyCatalog(const std::string& source, const std::string& destination) {
  if (CatalogDisplayName(source) == CatalogDisplayName(destination))
    ThrowInput("copy: the source and the destination are the same catalogue ({})", CatalogDisplayName(source));
  CopyResult result;
  {
    Catalog src(source, OpenMode::kReadOnly);
    if (src.schema_version() != kCatalogSchemaVersion)
      ThrowInput("{}: schema v{}, this handrig copies v{} catalogues (open it read-write once, e.g. handrig-catalog "
                 "init --catalog {}, to migrate it)",
                 src.path().string(), src.schema_version(), kCatalogSchemaVersion, src.path().string());
    Catalog dst(destination, OpenMode::kCreate);
    auto tx = dst.Begin();
    // Under the destination's write lock: nobody fills it meanwhile.
    for (const auto& [table, n] : dst.TableCounts())
      if (n > 0)
        ThrowInput("{}: not empty ({} has {} rows); copy writes into an empty catalogue only",
                   dst.path().string(), table, n);
    for (const char* table : schema::kTables) {
      const std::string select = SelectAll(table);
      Statement in(src, select.c_str(), Statement::kUncached);
      if (dst.postgres()) {
        // The destination's column types decide each value's binary form.
        std::vector<std::string> types;
        {
          PgResult r = dst.pg()->Query(
              fmt::format("SELECT data_type FROM information_schema.columns WHERE table_schema = current_schema() "
                          "AND table_name = '{}' ORDER BY ordinal_position",
                          table),
              "reading the schema");
          for (int i = 0; i < PQntuples(r.get()); ++i) types.push_back(PQgetvalue(r.get(), i, 0));
        }
        PgCopyRows copy;
        while (in.Step()) {
          if (static_cast<size_t>(in.ColumnCount()) != types.size())
            ThrowInput("{}: table {} has {} columns, {} has {}", src.path().string(), table, in.ColumnCount(),
                       dst.path().string(), types.size());
          copy.Row(in.ColumnCount());
          for (int c = 0; c < in.ColumnCount(); ++c) {
            if (in.IsNull(c)) copy.Null();
            else if (types[c] == "bigint") copy.Int(in.Int(c));
            else if (types[c] == "double precision") copy.Real(in.Real(c));
            else {
              const std::string_view b = in.Raw(c);
              copy.Bytes(b.data(), b.size());
            }
          }
        }
        UpsertByCopy(*dst.pg(), table, copy);
        // Identity columns continue after the copied ids.
        const auto& key = PrimaryKeyColumns(table);
        if (key.size() == 1) {
          PgResult has = dst.pg()->Query(fmt::format("SELECT pg_get_serial_sequence('{}', '{}')", table, key[0]),
                                         "reading the schema");
          if (!PQgetisnull(has.get(), 0, 0))
            dst.pg()->Exec(fmt::format("SELECT setval(pg_get_serial_sequence('{0}', '{1}'), "
                                       "COALESCE(max({1}), 0) + 1, false) FROM {0}",
                                       table, key[0]),
                           "continuing the ids");
        }
        continue;
      }
      std::string insert;
      std::unique_ptr<Statement> out;
      while (in.Step()) {
        if (!out) {
          std::string cols, params;
          for (int c = 0; c < in.ColumnCount(); ++c) {
            cols += (c ? ", " : "") + in.ColumnName(c);
            params += (c ? ", ?" : "?") + std::to_string(c + 1);
          }
          insert = fmt::format("INSERT INTO {}({}) VALUES({})", table, cols, params);
          out = std::make_unique<Statement>(dst, insert.c_str(), Statement::kUncached);
        }
        for (int c = 0; c < in.ColumnCount(); ++c) {
          switch (in.KindOf(c)) {
            case Statement::Kind::kNull:
              out->BindNull(c + 1);
              break;
            case Statement::Kind::kInt:
              out->Bind(c + 1, in.Int(c));
              break;
            case Statement::Kind::kReal:
              out->Bind(c + 1, in.Real(c));
              break;
            case Statement::Kind::kText:
              out->Bind(c + 1, in.Text(c));
              break;
            case Statement::Kind::kBlob: {
              const std::string_view b = in.Raw(c);
              out->BindBlob(c + 1, b.data(), b.size());
              break;
            }
          }
        }
        out->Run();
      }
      out.reset();
    }
    tx.Commit();
  }
  // Read back through new connections: what a reader of each now sees.
  result.source = DigestCatalog(Catalog(source, OpenMode::kReadOnly));
  result.destination = DigestCatalog(Catalog(destination, OpenMode::kReadOnly));
  result.identical = result.source.size() == result.destination.size();
  for (size_t i = 0; result.identical && i < result.source.size(); ++i)
    result.identical = result.source[i].rows == result.destination[i].rows &&
                       result.source[i].digest == result.destination[i].digest;
  return result;
}

}  // namespace handrig
