#!/usr/bin/env bash
# The paper's Table III in the twin: pick-all runs per clutter level and policy, one MCAP
# log per scene, then `deploy report` per policy.
#   level 1: 20 objects on the table; level 2: 40 objects in a bin; level 3: 60 mixed in a bin.
# Usage: bash benchmarks/deploy_levels.sh [SCENES_L1] [SCENES_L2] [SCENES_L3] [POLICIES]
# (defaults 10 10 10 "analytic dexnet"; runs already logged are skipped, so it resumes).
set -euo pipefail
cd "$(dirname "$0")/.."
N1=${1:-10}; N2=${2:-10}; N3=${3:-10}; POLICIES=${4:-"analytic dexnet"}
OUT=${DEPLOY_RUNS:-runs/deploy}
run() {  # policy level objects scenes
  local p=$1 lv=$2 n=$3 k=$4
  mkdir -p "$OUT/$p/level$lv"
  for s in $(seq 0 $((k - 1))); do
    f="$OUT/$p/level$lv/scene$(printf %03d "$s").mcap"
    [ -s "$f.done" ] && continue
    .venv/bin/deploy pick-all --policy "$p" --scene $((1000 + s)) --num-objects "$n" --level "$lv" --log "$f" --json > "$f.json"
    echo ok > "$f.done"
    echo "$p level $lv scene $s: $(python3 -c "import json,sys; r=json.load(open('$f.json')); print(r['successes'], '/', r['attempts'], 'picked', r['objects_picked'], '/', r['scene']['objects'], round(r['seconds']), 's')")"
  done
}
for p in $POLICIES; do run "$p" 1 20 "$N1"; done
for p in $POLICIES; do run "$p" 2 40 "$N2"; done
for p in $POLICIES; do run "$p" mix 60 "$N3"; done
for p in $POLICIES; do
  echo "== $p"
  .venv/bin/deploy report "$OUT/$p"/level*/scene*.mcap --out "$OUT/$p/report"
done
