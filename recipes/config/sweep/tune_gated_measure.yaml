# @package _global_
# The gated learner's fourth tuning step: its measure of a state's error
# (planner.trust_measure: "error", the neighbours' mean E2 error; "bias", the E2 error of their
# mean signed residual), with the first three steps' kept settings (planner/gated.yaml's
# defaults), scored alike: the mean over theories 13, 202 and 8192, validation starts, tuning
# seeds 100-102, 60 episodes. Added after the noisy ends showed the error measure counting the
# actuation noise as the theory's error; the tuning, like the others', is on the deterministic task.
#   python recipes/train.py -m +sweep=tune_gated_measure
defaults:
  - tune_gated_protocol
hydra:
  sweep:
    dir: multirun/tune_gated_measure
    subdir: measure_${planner.trust_measure}/theory_${theory_size}/seed_${seed}
  sweeper:
    params:
      planner.trust_measure: error,bias
