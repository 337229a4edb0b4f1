#!/usr/bin/env bash
# The main job on the simulated twin: set-up if needed, then generate a cluttered scene,
# render it and print where its pictures are. Extra arguments go to `sim scene`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
VENV="${SIMSUCTION_VENV:-$PWD/.venv}"
OUT=runs/demo
"$VENV/bin/sim" scene --seed 0 --num-objects 10 --views 16 --out "$OUT" "$@"
"$VENV/bin/sim" show "$OUT/scene_000000"
