#!/usr/bin/env bash
# The rest of the paper's study (issue #11), as background sweeps that resume:
# run this same script again after any interruption until every group is done.
#
#   nohup nice bash experiments/tools/paper_grid.sh > runs/paper_grid.log 2>&1 &
#
# Each sweep skips finished groups and resumes unfinished ones from their last
# checkpoint (bit-identical to an uninterrupted run), so the order below is
# also the order in which results land. --group-by-gamma: one group per
# (algorithm, c, gamma), 5 seeds each, so that a group finishes within a few
# hours on a 2-core CPU (35-60 min each here) and its summary can be committed
# even where the checkpoints of an unfinished one are lost. On a GPU leave it
# out: one jit per (algorithm, c) with every gamma and seed in its batch.
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=${PY:-.venv/bin/python}
mkdir -p runs
# MDP-1 at c = (1, 1), gamma 0.7 first, with SAC at the written coefficients.
"$PY" -m experiments.sweep --preset paper-mdp1 --group-by-gamma
# MDP-2 at gamma 0.8 and 0.9 (the gamma 0.7 groups are in the folder already).
"$PY" -m experiments.sweep --preset paper-mdp2 --group-by-gamma
