#!/usr/bin/env bash
# The paper's Table IV (online evaluation, physics oracle) on held-out scenes, one Carmine
# view per decision: "similar" objects (the generator's procedural families, new seeds),
# "novel" ones (pybullet's random objects 800-999: lumpy unions of convex pieces the
# generator never makes; the shipped network trains on 0-799, never on these) and
# "household" ones (a folder of the named meshes pybullet_data
# ships: bunny, duck, mug, soccer ball, stone, lego brick, jenga block, domino).
# Usage: bash benchmarks/table_iv.sh [CHECKPOINT] [POLICIES]
#   CHECKPOINT: pointnet's network (default: the shipped one); POLICIES: comma-separated
#   (default analytic,baseline,dexnet,pointnet).
# The evaluation sets are made on first use under ${TABLE_IV_DATA:-runs/t4} (seeds 9000-9019:
# 12 objects, 8 fused views, 4 saved; seeds 9500-9511: the same with pybullet objects
# 800-999 (folder novel_800_999);
# seeds 9600-9611: the household folder, each mesh scaled to 5-15 cm);
# a scene that fails to generate (a CoACD time-out) is left out and named by `sim dataset`.
# The table goes to stdout and ${TABLE_IV_OUT:-runs/t4/eval}/NAME.txt, the CSV beside it
# with NAME the checkpoint's file stem (or "shipped").
set -euo pipefail
cd "$(dirname "$0")/.."
CKPT=${1:-}
POLICIES=${2:-analytic,baseline,dexnet,pointnet}
DATA=${TABLE_IV_DATA:-runs/t4}
OUT=${TABLE_IV_OUT:-$DATA/eval}
SIM=${SIM:-.venv/bin/sim}
POLICY=${POLICY:-.venv/bin/policy}
COMMON=(--num-objects 12 --views 8 --save-views 4 --depth-model carmine --workers "${WORKERS:-2}")
[ -f "$DATA/similar/dataset.json" ] || "$SIM" dataset --scenes 20 --seed0 9000 "${COMMON[@]}" --out "$DATA/similar"
[ -f "$DATA/novel_800_999/dataset.json" ] || "$SIM" dataset --scenes 12 --seed0 9500 --objects pybullet:800-999 "${COMMON[@]}" --out "$DATA/novel_800_999"
if [ ! -f "$DATA/household/dataset.json" ]; then
  mkdir -p "$DATA/household_meshes"
  PB=$(.venv/bin/python -c "import pybullet_data; print(pybullet_data.getDataPath())")
  for f in bunny.obj duck.obj objects/mug.obj soccerball.obj stone.obj lego/lego.obj jenga/jenga.obj domino/domino.obj; do
    cp "$PB/$f" "$DATA/household_meshes/"
  done
  "$SIM" dataset --scenes 12 --seed0 9600 --objects "$DATA/household_meshes" "${COMMON[@]}" --out "$DATA/household"
fi
mkdir -p "$OUT"
NAME=shipped
ARGS=()
if [ -n "$CKPT" ]; then
  NAME=$(basename "$CKPT" .pt)
  ARGS=(--checkpoint "$CKPT")
fi
"$POLICY" eval --data "similar=$DATA/similar" --data "novel=$DATA/novel_800_999" \
  --data "household=$DATA/household" --policies "$POLICIES" \
  "${ARGS[@]}" --max-views 4 --csv "$OUT/$NAME.csv" | tee "$OUT/$NAME.txt"
