# LOB* one-step accuracy c = clamp(1 - e / max_prediction_error, 0, 1), with
# e = ‖(ŝ' − s') / state_scale‖ + |r̂ − r| / reward_scale. The scales are one raw unit per entry
# (distances, radians, reward). max_prediction_error is the tuning protocol's pick (sweep/tune_ebnn.yaml:
# validation starts, seeds 100-102, theories 13, 202 and 8192; 0.25 ... 8, mean success over the curve
# 0.572 / 0.602 / 0.692 / 0.711 / 0.749 / 0.708).
max_prediction_error: 4.0
state_scale: [1.0, 1.0, 1.0, 1.0]
reward_scale: 1.0
