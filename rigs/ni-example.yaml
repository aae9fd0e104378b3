rig: 1
name: Example bench (NI PCIe-6363 X-series)
description: >
  An X-series card (PCIe-6363: 16 differential AI, 4 AO ±10 V, 48 DIO, 4 counters) on
  a servovalve test rig. The valve's coil is driven by the rig's servo amplifier from
  AO0 (±10 V is ±100 % of rated signal); the pressure transmitters (4–20 mA) read
  through 249 Ω shunts; a proportional relief valve sets the supply from AO1; a
  proportional load valve (AO2) restricts A–B for the flow–load test; a back-pressure
  valve in the return line (AO3) sets the tank pressure for the null shift against
  return pressure; the manifold's
  solenoid valves hang on port 0. Sensor ranges, noise, ADC resolution and accuracies
  (data-sheet classes; p_a with its calibration certificate) are the bench's defaults,
  so the twin behind this file measures what the embedded twin does.
daq: {kind: nidaqmx, device: Dev1}
channels:
  command:
    physical: Dev1/ao0
    signal: {kind: voltage, min: -10, max: 10}
    amplifier: servo amplifier, ±10 V in = ±100 % rated coil current
    accuracy: {pct_fs: 0.05}   # the AO and the amplifier, ±0.1 % of rated signal
  spool:
    physical: Dev1/ai0
    terminal: differential
    signal: {kind: voltage, min: -10, max: 10}
    scale: {low: -1.25, high: 1.25}   # ±125 % of rated stroke: headroom past the stroke
    noise_rms: 2.0e-4
    accuracy: {pct_fs: 0.2}
  flow:
    physical: Dev1/ai1
    terminal: differential
    signal: {kind: voltage, min: -10, max: 10}
    scale: {low: -100, high: 100}
    noise_rms: 0.02
    accuracy: {pct_reading: 0.5, offset: 0.02}
  p_a:
    physical: Dev1/ai2
    terminal: differential
    signal: {kind: current, min: 4, max: 20}
    range: [0, 20]
    shunt_ohm: 249
    scale: {low: 0, high: 400}
    noise_rms: 0.05
    accuracy: {pct_fs: 0.1}
    calibration: {id: PT-0412, date: 2026-09-14}   # the transmitter's certificate
  p_b:
    physical: Dev1/ai3
    terminal: differential
    signal: {kind: current, min: 4, max: 20}
    range: [0, 20]
    shunt_ohm: 249
    scale: {low: 0, high: 400}
    noise_rms: 0.05
    accuracy: {pct_fs: 0.1}
  p_p:
    physical: Dev1/ai4
    terminal: differential
    signal: {kind: current, min: 4, max: 20}
    range: [0, 20]
    shunt_ohm: 249
    scale: {low: 0, high: 400}
    noise_rms: 0.05
    accuracy: {pct_fs: 0.1}
  p_t:
    physical: Dev1/ai5
    terminal: differential
    signal: {kind: current, min: 4, max: 20}
    range: [0, 20]
    shunt_ohm: 249
    scale: {low: 0, high: 40}
    noise_rms: 0.01
    accuracy: {pct_fs: 0.1}
  tank_flow:
    physical: Dev1/ai6
    terminal: differential
    signal: {kind: current, min: 4, max: 20}
    range: [0, 20]
    shunt_ohm: 249
    scale: {low: 0, high: 10}
    noise_rms: 0.002
    accuracy: {pct_reading: 1.0, offset: 0.002}
  oil_temp:
    physical: Dev1/ai7
    terminal: differential
    signal: {kind: current, min: 4, max: 20}
    range: [0, 20]
    shunt_ohm: 249
    scale: {low: 0, high: 100}
    noise_rms: 0.05
    accuracy: {offset: 0.3}
manifold:                    # the lines set high for each circuit; all others low
  flow: [Dev1/port0/line0]
  blocked: [Dev1/port0/line1]
  leakage: [Dev1/port0/line1, Dev1/port0/line2]
  load: [Dev1/port0/line0, Dev1/port0/line3]
supply:
  enable: Dev1/port0/line4   # high: supply valve open; low: supply dumped to tank
  setpoint:                  # proportional relief valve
    physical: Dev1/ao1
    signal: {kind: voltage, min: 0, max: 10}
    scale: {low: 0, high: 400}
tank:
  setpoint:                  # back-pressure valve in the return line
    physical: Dev1/ao3
    signal: {kind: voltage, min: 0, max: 10}
    scale: {low: 0, high: 40}
load_valve:                  # proportional load restriction between A and B
  physical: Dev1/ao2
  signal: {kind: voltage, min: 0, max: 10}
  scale: {low: 0, high: 1}
settle_timeout_s: 5
