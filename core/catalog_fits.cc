#include "core/catalog_fits.h"

#include "core/catalog_internal.h"

namespace handrig {

int64_t DeleteHandFitsOfSequence(Catalog& catalog, sequence_id_t sequence) {
  auto tx = catalog.Begin();
  Statement st(catalog,
               "DELETE FROM hand_fits WHERE frame_id IN (SELECT frame_id FROM frames WHERE sequence_id = ?1)");
  st.Bind(1, sequence).Run();
  const int64_t deleted = catalog.Changes();
  tx.Commit();
  return deleted;
}

}  // namespace handrig
