#include "core/catalog_import.h"

#include "core/catalog_internal.h"

namespace handrig {

namespace {

// PRAGMA foreign_keys=OFF for the life of the object (outside a transaction), ON again afterwards.
class ForeignKeysOff {
 public:
  // PostgreSQL checks its foreign keys per row as it must (turning them off takes a superuser): nothing to do there.
  explicit ForeignKeysOff(Catalog& catalog) : db_(catalog.handle()) { Set("PRAGMA foreign_keys=OFF"); }
  ~ForeignKeysOff() { Set("PRAGMA foreign_keys=ON"); }
  ForeignKeysOff(const ForeignKeysOff&) = delete;
  ForeignKeysOff& operator=(const ForeignKeysOff&) = delete;

 private:
  void Set(const char* sql) {
    if (db_) sqlite3_exec(db_, sql, nullptr, nullptr, nullptr);
  }
  sqlite3* db_;
};

}  // namespace

int64_t BulkPutKeypoints2d(Catalog& catalog, std::span<const Keypoints2dRow> rows,
                           std::optional<sequence_id_t> replace_sequence, KeypointSource replace_source,
                           const std::function<void(int64_t deleted)>& in_transaction) {
  ForeignKeysOff off(catalog);
  int64_t deleted = 0;
  auto tx = catalog.Begin();
  if (replace_sequence) deleted = catalog.DeleteKeypoints2d(*replace_sequence, replace_source);
  if (catalog.postgres()) {
    CopyKeypoints2d(*catalog.pg(), rows);
    if (in_transaction) in_transaction(deleted);
    tx.Commit();
    return deleted;
  }
  Statement st(catalog,
               "INSERT OR REPLACE INTO keypoints2d(frame_id, camera_id, source, points) VALUES(?1, ?2, ?3, ?4)");
  for (const auto& r : rows)
    st.Bind(1, r.frame).Bind(2, r.camera).Bind(3, static_cast<int>(r.source)).BindArray(4, r.points).Run();
  if (in_transaction) in_transaction(deleted);
  tx.Commit();
  return deleted;
}

}  // namespace handrig
