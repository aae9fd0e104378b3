campaign: 1
name: Hysteresis limit on worn valves
description: >
  Worn example servovalves (hysteresis 0.2-1.6 %, null bias spread 0.3 %) against the
  flow recipe's limits: how often does the 1 % hysteresis limit accept a bad valve or
  reject a good one, and by how much should it be guard-banded?
recipe: ../recipes/flow.yaml
count: 200
seed: 7
vary:
  hysteresis_pct: {uniform: [0.2, 1.6]}
  null_bias_pct: {normal: [0.0, 0.3]}
  natural_frequency_hz: {normal_rel: [1.0, 0.05]}
faults:
  - {share: 0.05, kind: sensor_dropout, channel: flow, at_s: 1.0}
