recipe: 1
name: A step, then a flow sweep over CAN (the server killed during the second)
description: >
  tests/devices/test_hil_can_server.py kills the served twin while the second step
  acquires: the first (0.7 s at 1 kHz) is a complete acquisition by then.
valve: example-servo-40
rig: {supply_pressure_bar: 70}
steps:
  - procedure: step
    amplitudes_pct: [100]
    sample_rate_hz: 1000
  - procedure: flow
    ramp_time_s: 2
