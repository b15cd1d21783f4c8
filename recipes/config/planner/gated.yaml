# LOB*-gated planning (ebnn_rl.gating): the theory's measured error on the run's own real steps,
# per state (the mean E2 error of the `trust_neighbours` nearest stored steps), gives the trust
# c(s) = clamp((trust_error − ē(s)) / (trust_error − full_trust_error), 0, 1); the run acts on
# c·Q_lookahead + (1 − c)·Q and keeps each Dyna rollout with probability c of its start state.
# With weighting=lob the slopes keep LOB*. The lookahead's and Dyna's settings are theirs, inherited
# from planner/lookahead.yaml and planner/dyna.yaml (lookahead's terminal_reward wins the name; Dyna's
# is dyna_terminal_reward below); the trust's are what sweep/tune_gated*.yaml kept.
defaults:
  - dyna
  - lookahead
  - _self_
name: gated
dyna_terminal_reward: 0.5     # planner/dyna.yaml's terminal_reward (a test holds them equal)
trust_error: 0.2              # e_gate: a neighbourhood's mean error at which the theory is trusted no more
full_trust_error: 0.05        # e_full: ... at or below which it is trusted fully
trust_neighbours: 10
trust_scale: [0.3, 1.0, 0.3, 1.0]   # the neighbours' metric (as the local quadratic Q's feature_scale), any learner
# The terminal factor (ebnn_rl.gating.terminal_trust): c(s) times clamp((e_T − ē_T) / (e_T − e_T,full), 0, 1),
# ē_T the reward head's mean error on the terminal steps seen; e_T = 1 is a head that predicts nothing
# where the reward is ±1; e_T,full as sweep/tune_gated_terminal.yaml kept it. null: off (as the first
# tuning step, sweep/tune_gated.yaml, ran).
terminal_trust_error: 1.0
terminal_full_trust_error: 0.5
# c₀: the trust before anything has been measured (every state before the first episode's steps are
# fitted; the terminal factor until a terminal step has been seen). 0: the theory is used only once
# measured; 1: acted on until its first real steps say otherwise. Kept 0.5 by sweep/tune_gated_prior.yaml
# (0.863 against 0.789 at 0; 0.5 and 1 gave identical runs: before any training the learned Q is flat,
# so any c₀ > 0 acts as the lookahead).
prior_trust: 0.5
# ē(s): "error", the neighbours' mean E2 error (noise in the outcomes counts as the theory's error), or
# "bias", the E2 error of their mean signed residual (the theory's mean prediction: zero-mean noise
# averages out, a bias does not). Kept "bias" by sweep/tune_gated_measure.yaml (0.872 against 0.863).
trust_measure: bias
