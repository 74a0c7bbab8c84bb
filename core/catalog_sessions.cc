#include "core/catalog_sessions.h"

#include "core/catalog_internal.h"

namespace handrig {

void DeleteSession(Catalog& catalog, session_id_t session) {
  auto tx = catalog.Begin();
  Statement(catalog, "DELETE FROM sessions WHERE session_id = ?1").Bind(1, session).Run();
  tx.Commit();
}

void DeleteSequence(Catalog& catalog, sequence_id_t sequence) {
  auto tx = catalog.Begin();
  Statement(catalog, "DELETE FROM sequences WHERE sequence_id = ?1").Bind(1, sequence).Run();
  tx.Commit();
}

}  // namespace handrig
