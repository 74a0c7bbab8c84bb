// Catalogue writes of the stages that create a session or a take from detections alone (handrig-import
// --create-session): undoing what a failed import created, so that nothing half-made stays behind.
#pragma once

#include "core/catalog.h"

namespace handrig {

// Deletes the session and everything under it (cameras, calibrations, sequences, frames, keypoints: the
// schema's cascades), in one transaction (joining the caller's when one is open).
void DeleteSession(Catalog& catalog, session_id_t session);

// Deletes the sequence and everything under it (frames and their rows), in one transaction.
void DeleteSequence(Catalog& catalog, sequence_id_t sequence);

}  // namespace handrig
