recipe: 1
name: Null shift with supply pressure
description: >
  Hydraulic null (blocked ports) at four supply pressures from 30 % to 100 % of 210 bar;
  the shift a repair must keep small.
valve: example-servo-40
rig: {supply_pressure_bar: 210}
steps:
  - procedure: null_shift
    limits:
      null_shift_pct: {max: 0.5}
