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
#   4. the gated learner (issue 27): its trust tuned (sweep/tune_gated.yaml, as the planners were),
#      then its terminal factor (sweep/tune_gated_terminal.yaml, with the trust kept), then its prior
#      trust (sweep/tune_gated_prior.yaml), then its measure (sweep/tune_gated_measure.yaml), each with
#      the earlier steps' kept settings, then all nine theories (10 seeds at the ends, 5 between), the noisy ends (10 seeds) and the neural Q
#      at both ends (10 seeds); beside it EBNN (LOB*) driven by Dyna and by the lookahead alone
#      (both learners);
#   5. the report: python recipes/studies/model_based/report.py (recipes/results/model_based.{md,png}).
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
  train +sweep=tune_lookahead hydra.sweep.dir="$out/tune_lookahead"
fi
dyna=$(kept "$out/tune_dyna"); look=$(kept "$out/tune_lookahead")
clock "kept: Dyna $dyna; lookahead $look"

# shellcheck disable=SC2086  # the kept settings are several overrides
if step sweep; then
  clock "sweep"
  train +sweep=mb_dyna $dyna hydra.sweep.dir="$out/model_based"
  train +sweep=mb_lookahead $look hydra.sweep.dir="$out/model_based"
  train +sweep=mb_uniform_middle hydra.sweep.dir="$out/model_based"
  train +sweep=mb_inductive hydra.sweep.dir="$out/model_based"
  train +sweep=mb_mlp planner=dyna $dyna hydra.sweep.dir="$out/model_based"
  train +sweep=mb_mlp planner=lookahead $look hydra.sweep.dir="$out/model_based"
fi
# shellcheck disable=SC2086
if step noisy; then
  clock "noise: theories, then the runs"
  python recipes/pretrain_theories.py +task.actuation_noise=0.2 'theory.sizes=[5,8192]' \
    results_dir=recipes/results/noisy overwrite="$overwrite" progress=false
  train +sweep=mb_noisy hydra.sweep.dir="$out/model_based_noisy"
  train +sweep=mb_noisy_planner planner=dyna $dyna hydra.sweep.dir="$out/model_based_noisy"
  train +sweep=mb_noisy_planner planner=lookahead $look hydra.sweep.dir="$out/model_based_noisy"
fi
if step gated; then
  clock "the gated learner: tuning its trust"
  train +sweep=tune_gated hydra.sweep.dir="$out/tune_gated"
fi
gate=$(kept "$out/tune_gated")
# shellcheck disable=SC2086
if step gated; then
  clock "kept: $gate; the gated learner: tuning its terminal factor"
  train +sweep=tune_gated_terminal $gate hydra.sweep.dir="$out/tune_gated_terminal"
fi
gate="$gate planner.terminal_trust_error=1.0 $(kept "$out/tune_gated_terminal")"  # e_T: the grid's constant
# shellcheck disable=SC2086
if step gated; then
  clock "kept: $gate; the gated learner: tuning its prior trust"
  train +sweep=tune_gated_prior $gate hydra.sweep.dir="$out/tune_gated_prior"
fi
gate="$gate $(kept "$out/tune_gated_prior")"
# shellcheck disable=SC2086
if step gated; then
  clock "kept: $gate; the gated learner: tuning its measure"
  train +sweep=tune_gated_measure $gate hydra.sweep.dir="$out/tune_gated_measure"
fi
gate="$gate $(kept "$out/tune_gated_measure")"
# shellcheck disable=SC2086
if step gated; then
  clock "kept: $gate; the gated learner and EBNN driven by each planner"
  train +sweep=mb_gated $gate hydra.sweep.dir="$out/model_based"
  train +sweep=mb_gated_ends $gate hydra.sweep.dir="$out/model_based"
  train +sweep=mb_dyna weighting=lob $dyna hydra.sweep.dir="$out/model_based"
  train +sweep=mb_lookahead weighting=lob $look hydra.sweep.dir="$out/model_based"
  train +sweep=mb_noisy planner=gated weighting=lob seed='range(10)' $gate hydra.sweep.dir="$out/model_based_noisy"
  train +sweep=mb_mlp planner=gated weighting=lob seed='range(10)' $gate hydra.sweep.dir="$out/model_based"
  train +sweep=mb_mlp planner=dyna weighting=lob $dyna hydra.sweep.dir="$out/model_based"
  train +sweep=mb_mlp planner=lookahead weighting=lob $look hydra.sweep.dir="$out/model_based"
fi
if step report; then
  clock "report"
  python recipes/studies/model_based/report.py fig4_dirs="[$out/fig4]" sweep_dirs="[$out/model_based]" \
    noisy_dirs="[$out/model_based_noisy]" tuning_dirs="[$out/tune_dyna,$out/tune_lookahead,$out/tune_gated,$out/tune_gated_terminal,$out/tune_gated_prior,$out/tune_gated_measure]" "$@"
fi
clock "done"
