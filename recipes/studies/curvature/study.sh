#!/usr/bin/env bash
# The curvature study (the paper's open question d), in order:
#   1. the new setting, curvature_coef, tuned with EBNN's own tuning budget (validation starts, seeds
#      100-102), each step writing what it keeps into config/learner/*_curvature.yaml;
#   2. the reporting sweep (test starts, seeds 0-9 / 0-4) of both learners with curvature;
#   3. the report against Fig. 4's slopes-only and inductive runs: python recipes/studies/curvature/report.py.
#   bash recipes/studies/curvature/study.sh results_dir=recipes/results overwrite=true
#   STUDY_STEPS="sweep report" bash recipes/studies/curvature/study.sh ...   # some steps only
set -euo pipefail
cd "$(dirname "$0")/../../.."
study_name=curvature default_steps="tune sweep report"
# shellcheck source=recipes/studies/common.sh
source recipes/studies/common.sh

if step tune; then
  clock "tuning: curvature_coef"
  train +sweep=tune_curvature hydra.sweep.dir="$out/tune_curvature"
  keep "$out/tune_curvature"
  train +sweep=tune_mlp_curvature hydra.sweep.dir="$out/tune_mlp_curvature"
  keep "$out/tune_mlp_curvature"
fi
if step sweep; then
  clock "reporting sweep"
  for sweep in curvature curvature_middle mlp_curvature mlp_curvature_middle; do
    train +sweep=$sweep hydra.sweep.dir="$out/curvature"
  done
fi
if step report; then
  clock "report"
  python recipes/studies/curvature/report.py sweep_dirs="[$out/curvature]" \
    tuning_dirs="[$out/tune_curvature,$out/tune_mlp_curvature]" "$@"
fi
clock "done"
