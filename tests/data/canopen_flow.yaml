recipe: 1
name: Flow characteristic of a CiA 408 valve, short (tests/devices/test_canopen_rig.py)
valve: example-servo-40
rig: {supply_pressure_bar: 70, tank_pressure_bar: 0}
steps:
  - procedure: flow
    amplitude_pct: 100
    ramp_time_s: 4
    limits:
      rated_flow_pos_lpm: {nominal: catalogue, tolerance_pct: 10}
      rated_flow_neg_lpm: {nominal: catalogue, tolerance_pct: 10}
      hysteresis_pct: {max: 1.0}
      null_bias_pct: {min: -1.0, max: 1.0}
