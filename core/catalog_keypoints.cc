#include "core/catalog_keypoints.h"

#include "core/catalog_internal.h"

namespace handrig {

std::vector<Keypoints2dRow> Keypoints2dOfFrameRange(const Catalog& catalog, sequence_id_t sequence, int64_t first_index,
                                                    int64_t last_index, std::optional<KeypointSource> source) {
  Statement st(catalog,
               "SELECT k.frame_id, k.camera_id, k.source, k.points FROM frames f JOIN keypoints2d k "
               "ON k.frame_id = f.frame_id WHERE f.sequence_id = ?1 AND f.frame_index BETWEEN ?2 AND ?3 "
               "AND (?4 < 0 OR k.source = ?4) ORDER BY f.frame_index, k.camera_id, k.source");
  st.Bind(1, sequence).Bind(2, first_index).Bind(3, last_index).Bind(4, source ? static_cast<int>(*source) : -1);
  std::vector<Keypoints2dRow> out;
  while (st.Step()) out.push_back(ReadKeypoints2dRow(st));
  return out;
}

int64_t CountKeypoints2d(const Catalog& catalog, sequence_id_t sequence, KeypointSource source) {
  Statement st(catalog,
               "SELECT COUNT(*) FROM frames f JOIN keypoints2d k ON k.frame_id = f.frame_id "
               "WHERE f.sequence_id = ?1 AND k.source = ?2");
  st.Bind(1, sequence).Bind(2, static_cast<int>(source));
  return st.Step() ? st.Int(0) : 0;
}

bool HasKeypoints2d(const Catalog& catalog, sequence_id_t sequence) {
  Statement st(catalog,
               "SELECT EXISTS (SELECT 1 FROM frames f JOIN keypoints2d k ON k.frame_id = f.frame_id "
               "WHERE f.sequence_id = ?1)");
  st.Bind(1, sequence);
  return st.Step() && st.Int(0) != 0;
}

}  // namespace handrig
