#!/usr/bin/env bash
# The whole Fig. 4 study on one machine, in order (DESIGN §8, Eimer et al. 2023):
#   1. shared inductive settings, tuned on the inductive learners (validation starts, seeds 100-102);
#   2. EBNN's own settings (LOB*'s e_max, then the neural slope_coef), on a weak, a middle and the
#      best theory, with the settings step 1 kept;
#   3. the reporting sweep (test starts, seeds 0-9) with every kept setting;
#   4. the report: python recipes/studies/fig4/report.py (pass results_dir=... overwrite=true to replace results).
# Each tuning step writes what it keeps into the config file it tunes (recipes/studies/tuned.py
# --write: config/learner/*.yaml, config/explain/default.yaml), so every later step, and a user's
# `python recipes/train.py learner=...`, composes it by default. Extra arguments go to the report.
#   bash recipes/studies/fig4/study.sh results_dir=recipes/results overwrite=true
#   STUDY_STEPS="sweep report" bash recipes/studies/fig4/study.sh ...   # some steps only (the kept settings are in the files)
set -euo pipefail
cd "$(dirname "$0")/../../.."
study_name=fig4 default_steps="tune sweep report"
# shellcheck source=recipes/studies/common.sh
source recipes/studies/common.sh

if step tune; then
  clock "tuning, step 1: shared inductive settings"
  train +sweep=tune_inductive hydra.sweep.dir="$out/tune_inductive"
  train +sweep=tune_mlp_inductive hydra.sweep.dir="$out/tune_mlp_inductive"
  keep "$out/tune_inductive"
  keep "$out/tune_mlp_inductive"
  clock "tuning, step 2: EBNN's own settings"
  train +sweep=tune_ebnn hydra.sweep.dir="$out/tune_ebnn"
  keep "$out/tune_ebnn"
  train +sweep=tune_mlp_ebnn hydra.sweep.dir="$out/tune_mlp_ebnn"
  keep "$out/tune_mlp_ebnn"
fi
if step sweep; then
  clock "reporting sweep"
  for sweep in fig4 fig4_middle fig4_inductive fig4_mlp fig4_mlp_middle fig4_mlp_inductive; do
    train +sweep=$sweep hydra.sweep.dir="$out/fig4"
  done
fi
if step report; then
  clock "report"
  python recipes/studies/fig4/report.py sweep_dirs="[$out/fig4]" \
    tuning_dirs="[$out/tune_inductive,$out/tune_ebnn,$out/tune_mlp_inductive,$out/tune_mlp_ebnn]" "$@"
fi
clock "done"
