#!/usr/bin/env bash
# The whole Fig. 4 study on one machine, in order (DESIGN §8, Eimer et al. 2023):
#   1. shared inductive settings, tuned on the inductive learners (validation starts, seeds 100-102);
#   2. EBNN's own settings (LOB*'s e_max, then the neural slope_coef), on a weak, a middle and the
#      best theory, with the winners of step 1;
#   3. the reporting sweep (test starts, seeds 0-9) with every winner;
#   4. the report: python recipes/studies/fig4/report.py (pass results_dir=... overwrite=true to replace results).
# Each step reads the setting the previous one kept (recipes/studies/tuned.py). Extra arguments go to fig4.py.
#   bash recipes/studies/fig4/study.sh results_dir=recipes/results overwrite=true
#   STUDY_STEPS="sweep report" bash recipes/studies/fig4/study.sh ...   # some steps only (the tuning already run)
set -euo pipefail
cd "$(dirname "$0")/../../.."
study_name=study default_steps="tune sweep report"
# shellcheck source=recipes/studies/common.sh
source recipes/studies/common.sh

if step tune; then
  clock "tuning, step 1: shared inductive settings"
  train +sweep=tune_inductive hydra.sweep.dir="$out/tune_inductive"
  train +sweep=tune_mlp_inductive hydra.sweep.dir="$out/tune_mlp_inductive"
fi
lq=$(kept "$out/tune_inductive"); mlp=$(kept "$out/tune_mlp_inductive")
clock "kept: local quadratic $lq; neural $mlp"

# shellcheck disable=SC2086  # the kept settings are several overrides
step tune && clock "tuning, step 2: EBNN's own settings" && train +sweep=tune_ebnn $lq hydra.sweep.dir="$out/tune_ebnn"
emax=$(kept "$out/tune_ebnn")
# shellcheck disable=SC2086
step tune && train +sweep=tune_mlp_ebnn $mlp $emax hydra.sweep.dir="$out/tune_mlp_ebnn"
slope=$(kept "$out/tune_mlp_ebnn")
clock "kept: $emax; neural $slope"

if step sweep; then
  clock "reporting sweep"
  for sweep in fig4 fig4_middle fig4_inductive; do
    # shellcheck disable=SC2086
    train +sweep=$sweep $lq $emax hydra.sweep.dir="$out/fig4"
  done
  for sweep in fig4_mlp fig4_mlp_middle fig4_mlp_inductive; do
    # shellcheck disable=SC2086
    train +sweep=$sweep $mlp $emax $slope hydra.sweep.dir="$out/fig4"
  done
fi
if step report; then
  clock "report"
  python recipes/studies/fig4/report.py sweep_dirs="[$out/fig4]" \
    tuning_dirs="[$out/tune_inductive,$out/tune_ebnn,$out/tune_mlp_inductive,$out/tune_mlp_ebnn]" "$@"
fi
clock "done"
