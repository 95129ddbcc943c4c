#!/bin/bash
# The update A/B of the research tier, same machine and window: the baseline tree's bench train, then
# this tree's with --baseline (ratios printed), for minatar_cpu; then this tree's dmc_cpu split, and
# update_ab.py (busy and wall seconds per update) in both trees for both presets.
# Usage: bash docs/bench/tier/ab_update.sh BASELINE_TREE OUT_DIR
set -e
BASE=$1; OUT=$2; HERE=$(pwd); mkdir -p "$OUT"
export OMP_NUM_THREADS=1
grep -m1 "model name" /proc/cpuinfo > "$OUT/cpu.txt"
(cd "$BASE" && PYTHONPATH="$BASE" python -m unizero_mt.bench train --updates 5 --json "$OUT/base_minatar.json" \
   -- +experiment=minatar_cpu train.precision=fp32) > "$OUT/base_minatar.txt" 2>&1
PYTHONPATH="$HERE" python -m unizero_mt.bench train --updates 5 --json "$OUT/new_minatar.json" \
   --baseline "$OUT/base_minatar.json" -- +experiment=minatar_cpu train.precision=fp32 > "$OUT/new_minatar.txt" 2>&1
PYTHONPATH="$HERE" python -m unizero_mt.bench train --updates 5 --json "$OUT/new_dmc.json" \
   -- +experiment=dmc_cpu train.precision=fp32 > "$OUT/new_dmc.txt" 2>&1
for exp in minatar_cpu dmc_cpu; do
  for tree in "$BASE" "$HERE"; do
    (cd "$tree" && PYTHONPATH="$tree" python "$HERE/docs/bench/tier/update_ab.py" 10 +experiment=$exp \
       train.precision=fp32 | tail -1 | sed "s|^|$(basename $tree) |") >> "$OUT/update_ab.txt" 2>&1
  done
done
