#!/usr/bin/env bash
# Lifelong EBNN (docs/lifelong.md), in order:
#   A. the three weakest theories and the best, refined online, LOB*, 10 seeds (frozen: the Fig. 4
#      runs, plus seeds 5-9 for 13 and 32); then the same with Dyna (5 seeds; its frozen runs are
#      the model-based study's, with the Dyna settings its tuning kept);
#   B. the four task variants from scratch: inductive, EBNN with the original task's best theory,
#      frozen and refined, 5 seeds;
#   then the report: python recipes/studies/lifelong/report.py (recipes/results/lifelong.{md,png}, transfer.png).
# The Fig. 4 study (recipes/studies/fig4/study.sh) and the model-based tuning (recipes/studies/model_based/study.sh) come first.
#   bash recipes/studies/lifelong/study.sh results_dir=recipes/results overwrite=true
#   STUDY_STEPS="transfer report" bash recipes/studies/lifelong/study.sh ...   # some steps only
set -euo pipefail
cd "$(dirname "$0")/../../.."
study_name=lifelong default_steps="refine dyna transfer report"
# shellcheck source=recipes/studies/common.sh
source recipes/studies/common.sh

if step refine; then
  clock "study A: refined theories"
  train +sweep=lifelong hydra.sweep.dir="$out/lifelong"
  train +sweep=lifelong_frozen hydra.sweep.dir="$out/lifelong"
fi
if step dyna; then
  clock "study A with Dyna (planner/dyna.yaml: the model-based tuning's kept settings)"
  train +sweep=lifelong_dyna hydra.sweep.dir="$out/lifelong"
fi
if step transfer; then
  clock "study B: transfer"
  train +sweep=transfer hydra.sweep.dir="$out/transfer"
  train +sweep=transfer_refined hydra.sweep.dir="$out/transfer"
fi
if step report; then
  clock "report"
  python recipes/studies/lifelong/report.py fig4_dirs="[$out/fig4]" lifelong_dirs="[$out/lifelong]" \
    model_based_dirs="[$out/model_based]" transfer_dirs="[$out/transfer]" "$@"
fi
clock "done"
