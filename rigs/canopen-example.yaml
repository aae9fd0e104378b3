rig: 1
name: Example bench for digital valves (CiA 408 over CANopen, NI PCIe-6363 X-series)
description: >
  A CiA 408 valve (on-board electronics: Moog D67x/ACV with CANopen and the like) on its
  own CANopen bus, the hydraulic sensors on the NI card of rigs/ni-example.yaml: the
  valve takes its setpoint by RPDO and reports its spool by TPDO (valve_bus), the card
  switches the manifold, sets the supply and records flow, pressures and temperature.
  AO0 (command) is wired to nothing on this rig; the bench records the setpoint it sent
  instead. Here: the twin's CiA 408 node and NI device on this machine (bench twin serve
  VALVE --protocol canopen --rig rigs/canopen-example.yaml --port 29540 --daq-port 31763).
valve_bus:
  protocol: canopen
  interface: socketcand
  channel: can0
  options: {host: 127.0.0.1, port: 29540, tcp_tune: true}
  node_id: 1
  sync_period_ms: 2         # 500 setpoints and actual values a second: 0.1 % stairs on a
                            # 50 %/s sweep, the actual value sampled well above a 110 Hz f-90
  heartbeat_ms: 100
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
