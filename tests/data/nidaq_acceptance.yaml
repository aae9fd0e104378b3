recipe: 1
name: Every procedure, shortened, for the NI-DAQmx rig in the loop
description: >
  The eight procedures (flow, pressure, leakage, step, frequency, threshold, flow_load,
  null_shift) with short ramps, sweeps and few points: one served session through the
  NI driver (rigs/ni-example.yaml, the real nidaqmx client) against the embedded twin.
valve: example-servo-40
rig:
  supply_pressure_bar: 70
steps:
  - procedure: flow
    ramp_time_s: 3
    limits:
      rated_flow_pos_lpm: {nominal: catalogue, tolerance_pct: 10}
      hysteresis_pct: {max: 0.5}
      null_bias_pct: {min: -1.0, max: 1.0}
  - procedure: pressure
    supply_pressure_bar: 100
    ramp_time_s: 2
    limits:
      pressure_gain_pct_per_pct: {min: 20}
  - procedure: leakage
    supply_pressure_bar: 100
    ramp_time_s: 2
    limits:
      leakage_null_lpm: {nominal: catalogue, tolerance_pct: 20}
  - procedure: step
    amplitudes_pct: [100]
    limits:
      t90_ms_a100: {nominal: catalogue, tolerance_pct: 15}
  - procedure: frequency
    amplitudes_pct: [5]
    f_start_hz: 5
    points: 8
    limits:
      f_minus3db_hz_a5: {nominal: catalogue, tolerance_pct: 10}
      f_minus90deg_hz_a5: {nominal: catalogue, tolerance_pct: 10}
  - procedure: threshold
    step_s: 0.02
    max_step_pct: 0.3
    resolution_pct: 0.01
    sensitivity_max_pct: 0.05
    limits:
      threshold_pct: {max: 0.3}
  - procedure: flow_load
    supply_pressure_bar: 140
    amplitudes_pct: [100]
    settle_s: 0.3
    sweep_time_s: 3
    limits:
      flow_exponent_a100: {min: 0.45, max: 0.55}
  - procedure: null_shift
    supply_pressures_bar: [50, 100]
    ramp_time_s: 1      # a ±5 % cycle at 10 %/s: its lag is the same both ways, the null bias their mean
    limits:
      null_shift_pct: {max: 1.0}
