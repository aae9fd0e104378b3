recipe: 1
name: Coverage of the stated uncertainty (flow, leakage, step, frequency), shortened
valve: example-servo-40
rig: {supply_pressure_bar: 70}
steps:
  - procedure: flow
    limits:
      hysteresis_pct: {max: 1.5}
      null_bias_pct: {min: -1, max: 1}
      rated_flow_pos_lpm: {nominal: catalogue, tolerance_pct: 10}
  - procedure: leakage
    supply_pressure_bar: 100
    limits:
      leakage_null_lpm: {nominal: catalogue, tolerance_pct: 30}
  - procedure: step
    amplitudes_pct: [100]
    limits:
      t90_ms_a100: {max: 10}
  - procedure: frequency
    amplitudes_pct: [5]
    f_start_hz: 20
    points: 10
    limits:
      f_minus90deg_hz_a5: {nominal: catalogue, tolerance_pct: 10}
