#!/usr/bin/env bash
# The robust-control study (issue #13) on a CPU, one training variant at a time:
# run this same script again after any interruption until every variant is done.
#
#   nohup nice bash experiments/tools/robust_grid.sh > runs/robust_grid.log 2>&1 &
#   VARIANTS="nominal-measured" bash experiments/tools/robust_grid.sh     # only these
#
# Each variant trains into runs/robust-<variant> (checkpoints: ignored by git;
# a rerun resumes them) and is then evaluated over the laser grid into
# results/robust, which keeps every evaluation in results/robust/policies/
# (committed): a variant evaluated there is skipped, also where its
# checkpoints are gone, and the report covers every policy kept. Vector
# observations take ~45 min a variant here, the FROG ones ~2.5 h (200k steps).
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=${PY:-.venv/bin/python}
OUT=${OUT:-results/robust}
mkdir -p runs
kept() { [ -f "$OUT/policies/$1.json" ]; }
for v in ${VARIANTS:-nominal-knobs randomised-measured randomised-knobs nominal-measured randomised-measured-gamma0.9 randomised-measured-asym nominal-frog randomised-frog}; do
  if kept "sac_mdp2_c1-1_$v"; then echo "[robust] $v: evaluated earlier, skipped"; continue; fi
  # nominal-knobs is the gamma 0.7 SAC group of results/paper-mdp2 (the same settings) where its checkpoint is here
  sac07=results/paper-mdp2/groups/sac_mdp2_c1-1_gamma0.7
  if [ "$v" = nominal-knobs ] && kept sac_mdp2_c1-1_gamma0.7; then echo "[robust] $v: evaluated earlier ($sac07), skipped"; continue; fi
  if [ "$v" = nominal-knobs ] && [ -d "$sac07/ckpt" ]; then
    "$PY" -m experiments.robust --policies "$sac07" --out "$OUT"
    continue
  fi
  "$PY" -m experiments.sweep --preset robust --variants "$v" --out "runs/robust-$v" --no-report
  "$PY" -m experiments.robust --policies "runs/robust-$v" --out "$OUT"
done
