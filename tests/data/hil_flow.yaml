recipe: 1
name: Flow characteristic over CAN, short (the twin console's test)
valve: example-servo-40
rig: {supply_pressure_bar: 70}
steps:
  - procedure: flow
    ramp_time_s: 2
    limits:
      null_bias_pct: {min: -1.0, max: 1.0}
