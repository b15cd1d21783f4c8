#!/usr/bin/env bash
# The model-based study: EBNN against Dyna and model-based lookahead on the same nine theories,
# deterministic and noisy (docs/model_based.md). In order:
#   1. tune Dyna's rollouts x horizon and the lookahead's depth x terminal reward (6 settings
#      each, as EBNN's e_max got), on the inductive learner they drive, validation starts, seeds 100-102;
#   2. the sweep: Dyna and lookahead on all nine theories, EBNN with uniform weights on the seven
#      middle ones (the Fig. 4 sweep has LOB*, the ends' uniform runs and the inductive learner,
#      five seeds of which are rerun to time them and check they are unchanged), 5 seeds, test
#      starts; the neural Q with each planner on the weakest and the best theory;
#   3. noise: theories retrained on the task with actuation noise 0.2, then EBNN (LOB*, uniform),
#      the inductive learner, Dyna and lookahead on the weakest and the best of them;
#   4. the gated learner: its trust tuned (sweep/tune_gated.yaml, as the planners were),
#      then its terminal factor (sweep/tune_gated_terminal.yaml, with the trust kept), then its prior
#      trust (sweep/tune_gated_prior.yaml), then its measure (sweep/tune_gated_measure.yaml), each with
#      the earlier steps' kept settings, then all nine theories (10 seeds at the ends, 5 between), the noisy ends (10 seeds) and the neural Q
#      at both ends (10 seeds); beside it EBNN (LOB*) driven by Dyna and by the lookahead alone
#      (both learners);
#   5. the report: python recipes/studies/model_based/report.py (recipes/results/model_based.{md,png}).
# Each tuning step writes what it keeps into the planner's config file (recipes/studies/tuned.py
# --write: config/planner/{dyna,lookahead,gated}.yaml); every later step composes it by default.
# The Fig. 4 study (recipes/studies/fig4/study.sh) must have run first: its sweep is read, not rerun.
#   bash recipes/studies/model_based/study.sh results_dir=recipes/results overwrite=true
#   STUDY_STEPS="sweep report" bash recipes/studies/model_based/study.sh ...   # some steps only
set -euo pipefail
cd "$(dirname "$0")/../../.."
study_name=model-based default_steps="tune sweep noisy gated report"
# shellcheck source=recipes/studies/common.sh
source recipes/studies/common.sh

if step tune; then
  clock "tuning Dyna and lookahead"
  train +sweep=tune_dyna hydra.sweep.dir="$out/tune_dyna"
  keep "$out/tune_dyna"
  train +sweep=tune_lookahead hydra.sweep.dir="$out/tune_lookahead"
  keep "$out/tune_lookahead"
fi
if step sweep; then
  clock "sweep"
  train +sweep=mb_dyna hydra.sweep.dir="$out/model_based"
  train +sweep=mb_lookahead hydra.sweep.dir="$out/model_based"
  train +sweep=mb_uniform_middle hydra.sweep.dir="$out/model_based"
  train +sweep=mb_inductive hydra.sweep.dir="$out/model_based"
  train +sweep=mb_mlp planner=dyna hydra.sweep.dir="$out/model_based"
  train +sweep=mb_mlp planner=lookahead hydra.sweep.dir="$out/model_based"
fi
if step noisy; then
  clock "noise: theories, then the runs"
  python recipes/pretrain_theories.py +task.actuation_noise=0.2 'theory.sizes=[5,8192]' \
    results_dir=recipes/results/noisy overwrite="$overwrite" progress=false
  train +sweep=mb_noisy hydra.sweep.dir="$out/model_based_noisy"
  train +sweep=mb_noisy_planner planner=dyna hydra.sweep.dir="$out/model_based_noisy"
  train +sweep=mb_noisy_planner planner=lookahead hydra.sweep.dir="$out/model_based_noisy"
fi
if step gated; then
  # the trust, then the terminal factor, the prior trust and the measure, each on the ones kept before
  for tuning in tune_gated tune_gated_terminal tune_gated_prior tune_gated_measure; do
    clock "the gated learner: $tuning"
    train +sweep=$tuning hydra.sweep.dir="$out/$tuning"
    keep "$out/$tuning"
  done
  clock "the gated learner and EBNN driven by each planner"
  train +sweep=mb_gated hydra.sweep.dir="$out/model_based"
  train +sweep=mb_gated_ends hydra.sweep.dir="$out/model_based"
  train +sweep=mb_dyna weighting=lob hydra.sweep.dir="$out/model_based"
  train +sweep=mb_lookahead weighting=lob hydra.sweep.dir="$out/model_based"
  train +sweep=mb_noisy planner=gated weighting=lob seed='range(10)' hydra.sweep.dir="$out/model_based_noisy"
  train +sweep=mb_mlp planner=gated weighting=lob seed='range(10)' hydra.sweep.dir="$out/model_based"
  train +sweep=mb_mlp planner=dyna weighting=lob hydra.sweep.dir="$out/model_based"
  train +sweep=mb_mlp planner=lookahead weighting=lob hydra.sweep.dir="$out/model_based"
fi
if step report; then
  clock "report"
  python recipes/studies/tuned.py --table recipes/results/model_based_tuning.md "$out"/tune_dyna "$out"/tune_lookahead \
    "$out"/tune_gated "$out"/tune_gated_terminal "$out"/tune_gated_prior "$out"/tune_gated_measure
  python recipes/studies/model_based/report.py fig4_dirs="[$out/fig4]" sweep_dirs="[$out/model_based]" \
    noisy_dirs="[$out/model_based_noisy]" "$@"
fi
clock "done"
