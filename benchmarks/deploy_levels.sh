#!/usr/bin/env bash
# The paper's Table III in the twin: pick-all runs per clutter level and policy, one MCAP
# log per scene, then `deploy report` per policy. The levels are the paper's real-robot
# presets: level1 = 20 primitive objects on the table, level2 = 40 objects in a bin,
# mix = 60 objects of levels 1 and 2 in a bin, reported as level 1+2 (`deploy pick-all
# --preset`; until 2026-12-24 the mix drew level 3 as well).
# Usage: bash benchmarks/deploy_levels.sh [SCENES_L1] [SCENES_L2] [SCENES_MIX] [POLICIES] [SENSING] [SEGMENTER]
#   SENSING: realistic (default: Carmine depth + calibration error, as a real Fetch) | ideal
#   (exact depth, exact calibration) | calibrated (realistic, the camera calibrated in the
#   twin: $CALIBRATION_FILE) | exact-camera (Carmine depth, exact calibration). SEGMENTER: geometric (default: masks from RGB-D alone)
#   | sim (the renderer's masks). Defaults 10 10 10 "analytic dexnet" realistic geometric.
# VIEWS (environment): the head views per attempt, `--views` (default fallback).
# PICK_ARGS (environment): more pick-all options, e.g. "--slip-strain 0".
# FIRST (environment): the first scene index (default 0), so that two processes can share
# a level: FIRST=5 runs scenes 5 .. N-1 of it.
# Scene seeds are 1000, 1001, ...; logs go to ${DEPLOY_RUNS:-runs/deploy}/SENSING/SEGMENTER/POLICY/.
# A finished run leaves NAME.mcap.done: rerunning skips it, so the script resumes, and a
# larger count only adds scenes. An interrupted scene is run again from the start.
set -uo pipefail
cd "$(dirname "$0")/.."
N1=${1:-10}; N2=${2:-10}; N3=${3:-10}; POLICIES=${4:-"analytic dexnet"}; SENSING=${5:-realistic}
SEG=${6:-geometric}
VIEWS=${VIEWS:-fallback}
case "$SEG" in geometric|sim) ;; *) echo "SEGMENTER must be geometric or sim, got '$SEG'" >&2; exit 2 ;; esac
case "$SENSING" in
  realistic) FLAGS=(--depth-model carmine --calibration-error) ;;
  ideal) FLAGS=(--depth-model ideal --no-calibration-error) ;;
  # issue 14's comparison: Carmine depth with the twin's believed camera after
  # `calibration intrinsics/head-camera --robot sim` (error seed 0, the twin's default), and
  # with the exact camera
  calibrated)
    CAL=${CALIBRATION_FILE:-${SIMSUCTION_CACHE:-$HOME/.cache/sim-suction}/calibration/twin/error_seed_0.yaml}
    [ -f "$CAL" ] || { echo "no $CAL: run calibration intrinsics --robot sim && calibration head-camera --robot sim (or set CALIBRATION_FILE)" >&2; exit 2; }
    FLAGS=(--depth-model carmine --calibration-error --calibration "$CAL") ;;
  exact-camera) FLAGS=(--depth-model carmine --no-calibration-error) ;;
  *) echo "SENSING must be realistic, ideal, calibrated or exact-camera, got '$SENSING'" >&2; exit 2 ;;
esac
OUT=${DEPLOY_RUNS:-runs/deploy}/$SENSING/$SEG
run() {  # policy preset scenes
  local p=$1 preset=$2 k=$3
  mkdir -p "$OUT/$p/$preset"
  for s in $(seq "${FIRST:-0}" $((k - 1))); do
    f="$OUT/$p/$preset/scene$(printf %03d "$s").mcap"
    [ -s "$f.done" ] && continue
    t0=$(date +%s)
    if .venv/bin/deploy pick-all --robot sim --policy "$p" --scene $((1000 + s)) --preset "$preset" \
        --segmenter "$SEG" --views "$VIEWS" "${FLAGS[@]}" ${PICK_ARGS:-} --log "$f" --overwrite --json > "$f.json"; then
      echo "$(( $(date +%s) - t0 ))" > "$f.done"
      echo "$SENSING $p $preset scene $s: $(python3 -c "import json; r=json.load(open('$f.json')); print(r['successes'], '/', r['attempts'], 'picked', r['objects_picked'], '/', r['scene']['objects'], round(r['seconds']), 's')")"
    else
      echo "$SENSING $p $preset scene $s: FAILED (see $f.json)" >&2
    fi
  done
}
for p in $POLICIES; do run "$p" level1 "$N1"; done
for p in $POLICIES; do run "$p" level2 "$N2"; done
for p in $POLICIES; do run "$p" mix "$N3"; done
for p in $POLICIES; do
  echo "== $SENSING $SEG $p"
  .venv/bin/deploy report "$OUT/$p"/*/scene*.mcap --out "$OUT/$p/report"
done
