# LOB* one-step accuracy c = clamp(1 - e / max_prediction_error, 0, 1), with
# e = ‖(ŝ' − s') / state_scale‖ + |r̂ − r| / reward_scale. The scales are one raw unit per entry
# (distances, radians, reward). max_prediction_error was picked on the validation starts (never
# the test starts): best theory, seed 0, 40 episodes, mean success over the curve 0.55 / 0.76 /
# 0.79 / 0.75 for 0.5 / 1 / 2 / 4. One seed: a coarse choice, to be revisited by the sweep.
max_prediction_error: 2.0
state_scale: [1.0, 1.0, 1.0, 1.0]
reward_scale: 1.0
