# shellcheck shell=bash
# Sourced by the study scripts (study.sh, model_based.sh, lifelong.sh) after they set
# study_name and default_steps: one thread per process (joblib runs one per core), the output
# folder, the train / keep / clock helpers and the STUDY_STEPS filter.
export MUJOCO_GL=${MUJOCO_GL:-disable} OMP_NUM_THREADS=1
out=${STUDY_DIR:-multirun}
# resume=true: the same command again skips finished runs and resumes killed ones from their checkpoints.
# STUDY_LAUNCHER=ray_cluster (or submitit_slurm, submitit_local) runs every sweep through that launcher.
train() { python recipes/train.py -m resume=true ${STUDY_LAUNCHER:+hydra/launcher=$STUDY_LAUNCHER} "$@"; }
# a tuning step's kept setting, written into the config files it tunes: later steps compose it by default
keep() { clock "kept by $(basename "$1"): $(python recipes/studies/tuned.py --write "$1" | tr '\n' ' ')"; }
clock() { echo "[${study_name:?}] $(date +%T) $*"; }
steps=" ${STUDY_STEPS:-${default_steps:?}} "
step() { [[ "$steps" == *" $1 "* ]]; }
overwrite=false  # the study's own overwrite=..., for the steps that write results of their own
for arg in "$@"; do  # an if, not `[[ ]] &&`: a last argument that is not overwrite=... would fail the source under set -e
  if [[ "$arg" == overwrite=* ]]; then overwrite=${arg#overwrite=}; fi
done
