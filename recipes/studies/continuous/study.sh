#!/usr/bin/env bash
# The real-valued-action study on one task (TASK=navigation, the default, or point_mass), every
# run a `python recipes/td3_ebnn.py task=$TASK method=...` (recipes/config/td3/): TD3 and EBNN-TD3
# tuned alike (3 settings x 3 seeds, seeds 100-102, the largest mean validation score kept: TD3's
# learning rate, then EBNN-TD3's slope coefficient on it; navigation evaluates them on its
# validation starts, point_mass on the tuning seeds' own evaluation episodes, disjoint from the
# reporting seeds'), then seeds 0-9: TD3, EBNN-TD3 with the strong (16,384) and the weak (64)
# theory, and the ablation (state slopes only, strong theory); then the baselines on the strong
# theory, each tuned alike on the tuned TD3 (3 settings x 3 tuning seeds), seeds 0-9: Dyna-TD3
# (the real fraction of a batch) and MAGE-TD3 (the TD term's weight); then the report.
# Each tuning step writes what it keeps into the task's file (recipes/config/td3/task/$TASK.yaml),
# so the later steps, and a user's `python recipes/td3_ebnn.py task=$TASK method=...`, compose it.
#   [TASK=point_mass] [STUDY_STEPS="tune runs dyna mage report"] [STUDY_DIR=multirun] [JOBS=2] bash recipes/studies/continuous/study.sh
# A finished run (its folder holds `done`) is skipped when the command is run again; a run
# killed part-way resumes from its last checkpoint on point_mass (every 2,500 frames: exactly the
# run it would have been) and restarts from its first frame on navigation (10,000-frame runs).
set -euo pipefail
cd "$(dirname "$0")/../../.."
study_name=continuous
default_steps="tune runs dyna mage report"
# shellcheck source=../common.sh
source recipes/studies/common.sh
jobs=${JOBS:-2}
task=${TASK:-navigation}
task_file=recipes/config/td3/task/$task.yaml
case $task in
  navigation)
    root=$out/continuous results=recipes/results/continuous
    validation=logger.eval_starts=validation
    lrs="1e-4 3e-4 1e-3" slopes="0.03 0.1 0.3" reals="0.25 0.5 0.75" tds="0.05 0.2 1.0" ;;
  point_mass)  # navigation kept each method's grid edge, so these grids are centred there
    root=$out/continuous_point_mass results=recipes/results/continuous_point_mass
    validation=""  # the tuning seeds' evaluation episodes are their own
    lrs="3e-4 1e-3 3e-3" slopes="0.1 0.3 1.0" reals="0.1 0.25 0.5" tds="0.2 1.0 5.0" ;;
  *) echo "TASK must be navigation or point_mass, got ${TASK}" >&2; exit 2 ;;
esac
resume=$([[ $task == point_mass ]] && echo checkpoint.resume=true || echo "")

# one line per run: its folder, then its overrides
one() {
  local dir=$1
  shift
  [[ -f $dir/done ]] && return 0
  if [[ ! -f $dir/checkpoint.pt ]]; then  # nothing to resume: start afresh
    rm -rf "$dir" "$dir.log"
    mkdir -p "$dir"
  fi
  # `done` only after a run that succeeded: a failed one is run again, and stops the pool (xargs exits 123)
  python recipes/td3_ebnn.py task="$task" "$@" $resume logger.backend=csv progress=false hydra.run.dir="$dir" >>"$dir.log" 2>&1 &&
    touch "$dir/done" && rm -f "$dir/checkpoint.pt"  # a finished run's checkpoint (its whole buffer) is not kept
}
export -f one
export task resume
pool() { xargs -P "$jobs" -L 1 bash -c 'one "$@"' _; }
# a tuning step's kept setting, written into the task's file
keep_for() { clock "kept for $1: $(python recipes/studies/continuous/report.py --kept "$root/tune/$1" --write "$task_file")"; }

if step tune; then
  # TD3's learning rate first; EBNN-TD3 is swapped into the tuned TD3 (its learning rate) and
  # tunes its own slope coefficient, as a user swapping the loss into a tuned recipe would
  clock tune
  for seed in 100 101 102; do
    for lr in $lrs; do echo "$root/tune/td3/lr_$lr/seed_$seed method=td3 optim.lr=$lr $validation seed=$seed"; done
  done | pool
  keep_for td3
  for seed in 100 101 102; do
    for c in $slopes; do echo "$root/tune/ebnn/slope_$c/seed_$seed method=ebnn ebnn.slope_coef=$c $validation seed=$seed"; done
  done | pool
  keep_for ebnn
fi

if step runs; then
  clock runs
  {
    for seed in 0 1 2 3 4 5 6 7 8 9; do
      echo "$root/runs/td3/seed_$seed method=td3 seed=$seed"
      echo "$root/runs/ebnn_strong/seed_$seed method=ebnn seed=$seed"
      echo "$root/runs/ebnn_weak/seed_$seed method=ebnn_weak seed=$seed"
    done
    for seed in 0 1 2 3 4 5 6 7 8 9; do  # the ablation last
      echo "$root/runs/ablation/seed_$seed method=ebnn_state_slopes seed=$seed"
    done
  } | pool
fi

# a baseline on the strong theory, swapped into the tuned TD3: NAME (its method), the label of its
# tuned knob's folders, the knob, its three values
baseline() {
  local name=$1 label=$2 knob=$3
  shift 3
  clock "$name"
  for seed in 100 101 102; do
    for v in "$@"; do echo "$root/tune/$name/${label}_$v/seed_$seed method=$name $knob=$v $validation seed=$seed"; done
  done | pool
  keep_for "$name"
  for seed in 0 1 2 3 4 5 6 7 8 9; do echo "$root/runs/$name/seed_$seed method=$name seed=$seed"; done | pool
}

# shellcheck disable=SC2086  # the grids split into their values
if step dyna; then baseline dyna real dyna.real_fraction $reals; fi  # the real fraction of a batch
# shellcheck disable=SC2086
if step mage; then baseline mage td mage.td_coef $tds; fi            # the TD regulariser's weight

if step report; then
  clock report
  python recipes/studies/continuous/report.py "$root/runs" --out "$results" \
    --tuning "$root/tune" --relative-threshold 0.8
fi
clock done
