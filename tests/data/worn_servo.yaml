# Twin parameters of a worn example-servo-40: away from its catalogue twin in every
# parameter `bench twin fit` estimates (tests/test_fit.py, benchmarks/fit_speed.py)
natural_frequency_hz: 95.0
damping: 0.6
stroke_time_ms: 9.0
hysteresis_pct: 0.6
null_bias_pct: 0.3
overlap_pct: 1.0
leakage_lpm: 0.9
pilot_flow_lpm: 0.3
rated_flow_lpm: 38.0
