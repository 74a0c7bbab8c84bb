#!/usr/bin/env bash
# The pipeline's stages on SQLite and on PostgreSQL, side by side: a synthetic session of FRAMES frames and 50
# cameras (handrig-synth, with ChArUco footage), then tests/e2e/pipeline.sh into an SQLite file and into a database
# on a throwaway local server (pg_virtualenv). Prints seconds per stage for both and the ratio.
#   tests/bench/pipeline-backends.sh [FRAMES=300] [WORK=/tmp/handrig-pipeline-backends]
set -euo pipefail
SRC=$(cd "$(dirname "$0")/../.." && pwd)
BIN=${HANDRIG_BUILD_DIR:-$SRC/build}/bin
FRAMES=${1:-300}
WORK=${2:-/tmp/handrig-pipeline-backends}
rm -rf "$WORK"
mkdir -p "$WORK"
"$BIN/handrig-synth" --out "$WORK/session" --session demo --frames "$FRAMES" --cameras 50 --seed 7 >"$WORK/synth.log" 2>&1
export HANDRIG_PIPELINE_SESSION=$WORK/session
"$SRC/tests/e2e/pipeline.sh" "$BIN" "$WORK/sqlite" "$WORK/sqlite/catalog.db" >/dev/null
pg_virtualenv -t sh -c "createdb demo && '$SRC/tests/e2e/pipeline.sh' '$BIN' '$WORK/postgresql' postgresql:///demo" >/dev/null 2>&1 ||
  { echo "the PostgreSQL run failed: $WORK/postgresql/*.log"; exit 1; }
echo "pipeline on $FRAMES frames x 50 cameras ($(nproc) cores): seconds per stage"
printf '%-12s %10s %10s %8s\n' stage sqlite postgresql ratio
join <(sort "$WORK/sqlite/times.txt") <(sort "$WORK/postgresql/times.txt") |
  awk '{ printf "%-12s %10.2f %10.2f %8.2f\n", $1, $2, $3, ($2 > 0 ? $3 / $2 : 0) }'
