#!/usr/bin/env bash
# The demo's pipeline on the bundled sample session into one catalogue, SQLite or PostgreSQL, timing each stage:
#   tests/e2e/pipeline.sh BIN_DIR OUT_DIR CATALOG
# CATALOG is a file path or a postgresql:// URI (an empty database). Prints "stage seconds" lines and writes
# OUT_DIR/times.txt; exits non-zero when a stage fails or the triangulated/fitted joints miss the demo's accuracy
# (MPJPE < 3 mm / 5 mm against the ground truth). Used by ctest (pipeline_postgresql, under pg_virtualenv) and by
# tests/bench/pipeline-backends.sh (SQLite against PostgreSQL).
set -euo pipefail
BIN=$1
OUT=$2
CAT=$3
SRC=$(cd "$(dirname "$0")/../.." && pwd)
SAMPLE=${HANDRIG_PIPELINE_SESSION:-$SRC/data-samples/session}  # a session folder whose session is "demo"
mkdir -p "$OUT"
: >"$OUT/times.txt"
stage() {
  local name=$1
  shift
  local t0 t1
  t0=$(date +%s.%N)
  "$@" >"$OUT/$name.log" 2>&1 || { echo "stage $name failed:"; tail -20 "$OUT/$name.log"; exit 1; }
  t1=$(date +%s.%N)
  awk -v n="$name" -v a="$t0" -v b="$t1" 'BEGIN { printf "%-12s %8.2f\n", n, b - a }' | tee -a "$OUT/times.txt"
}
stage init "$BIN/handrig-catalog" init --catalog "$CAT"
stage record "$BIN/handrig-record" replay --input "$SAMPLE" --catalog "$CAT" --summary-json "$OUT/record.json"
stage calibrate "$BIN/handrig-calibrate" run --session demo --catalog "$CAT" --min-detections 4
stage import "$BIN/handrig-import" --input "$SAMPLE" --catalog "$CAT" --summary-json "$OUT/import.json"
stage triangulate "$BIN/handrig-triangulate" --session demo --catalog "$CAT" --summary-json "$OUT/triangulate.json"
stage fit "$BIN/handrig-fit" --session demo --catalog "$CAT" --summary-json "$OUT/fit.json"
stage evaluate "$BIN/handrig-catalog" evaluate --session demo --catalog "$CAT" --summary-json "$OUT/evaluate.json"
stage annotate env QT_QPA_PLATFORM=offscreen "$BIN/handrig-annotate" --session demo --catalog "$CAT" \
  --annotator e2e --screenshot "$OUT/annotate.png"
stage check "$BIN/handrig-catalog" check --catalog "$CAT"
stage info "$BIN/handrig-catalog" info --catalog "$CAT" --summary-json "$OUT/info.json"
SEQ=$("$BIN/handrig-catalog" list sequences --catalog "$CAT" | awk 'NR == 1 {print $1}')
stage export "$BIN/handrig-catalog" export --sequence "$SEQ" --format npz --out "$OUT/export" --catalog "$CAT"
stage generate "$BIN/handrig-generate" sample --catalog "$CAT" --task inbetween --sequence "$SEQ" --count 2 \
  --seed 1 --out "$OUT/generate"
grep -q "0 problem(s)" "$OUT/check.log" || { echo "check found problems:"; cat "$OUT/check.log"; exit 1; }
python3 - "$OUT/evaluate.json" <<'PY'
import json, sys
e = json.load(open(sys.argv[1]))
tri, fit = e["keypoints3d"]["mpjpe_mm"], e["hand_fits"]["mpjpe_mm"]
print(f"triangulated MPJPE {tri:.2f} mm, fits {fit:.2f} mm")
sys.exit(0 if tri < 3.0 and fit < 5.0 else 1)
PY
