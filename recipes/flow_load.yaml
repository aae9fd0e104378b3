recipe: 1
name: Flow-load characteristic
description: >
  Flow against load pressure drop at fixed signals (ISO 10770-1 flow-pressure
  characteristic): the load restriction closes slowly at 25, 50 and 100 % signal.
valve: example-servo-40
rig: {supply_pressure_bar: 140}
steps:
  - procedure: flow_load
    amplitudes_pct: [25, 50, 100]
    limits:
      flow_exponent_a100: {min: 0.45, max: 0.55}
      flow_at_rated_dp_lpm_a100: {nominal: catalogue, tolerance_pct: 5}
      flow_at_rated_dp_lpm_a50: {nominal: catalogue, tolerance_pct: 5}
