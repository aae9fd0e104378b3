recipe: 1
name: A step test longer than the CAN DAQ's buffer holds at 20 kHz
valve: example-servo-40
steps:
  - procedure: step
    amplitudes_pct: [100]
    hold_s: 5
    sample_rate_hz: 20000
