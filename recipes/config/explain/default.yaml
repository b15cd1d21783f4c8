# LOB* one-step accuracy c = clamp(1 - e / max_prediction_error, 0, 1), with
# e = ‖(ŝ' − s') / state_scale‖ + |r̂ − r| / reward_scale. The scales are one raw unit per entry
# (distances, radians, reward); max_prediction_error was set on validation-start episodes, not
# on the test set (see README).
max_prediction_error: 1.0
state_scale: [1.0, 1.0, 1.0, 1.0]
reward_scale: 1.0
