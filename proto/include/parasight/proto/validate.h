#pragma once
// What a server accepts from a client, checked before anything acts on it: only Hello, Subscribe and
// ControlRequest may come from a client, with known enum values and sane sizes. Unknown enum values
// parse fine in proto3 (they are kept as numbers), so they must be refused here.

#include "parasight.pb.h"
#include "parasight/common/status.h"

namespace parasight::proto {

// kInvalidArgument with the reason, naming the field.
Status ValidateFromClient(const v1::Envelope& message);

}  // namespace parasight::proto
