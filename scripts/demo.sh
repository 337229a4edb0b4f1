#!/usr/bin/env bash
# The main job on the simulated twin: set-up if needed, then the Fetch twin clears a
# cluttered table with the analytic policy, logging every attempt to MCAP and recording a
# third-person video, and prints the success table. Extra arguments go to `deploy pick-all`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
VENV="${SIMSUCTION_VENV:-$PWD/.venv}"
OUT=runs/demo
mkdir -p "$OUT"
"$VENV/bin/deploy" pick-all --robot sim --scene 0 --num-objects 10 --log "$OUT/pick_all.mcap" --video "$OUT/pick_all.mp4" "$@"
"$VENV/bin/deploy" report "$OUT/pick_all.mcap" --out "$OUT/report"
echo "video: $OUT/pick_all.mp4  log: $OUT/pick_all.mcap (open in Foxglove)  report: $OUT/report"
