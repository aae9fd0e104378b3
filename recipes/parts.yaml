# The parts table: a valve's ordering code -> valve file, recipe and limits of its own
# (bench run [RECIPE] --part CODE; bench spc --part CODE). Codes are matched upper case,
# white space removed, against exactly one of `glob` or `regex` (full match). `valve`: a
# catalogue id or a path relative to this file; `recipe` relative to it (used when the
# command names none); `limits` replace the recipe's limit of that characteristic;
# `examples` must match their entry (checked when the table is read). Ordering-code
# layouts are the manufacturers' as far as the valve files' data sheets go; where a
# field's position is the shop's own convention the comment says so.
parts: 1
entries:
  - name: Bosch Rexroth 4WRPEH 6, 24 l/min, linear spool
    glob: "4WRPEH6C?B24L-*"
    valve: valves/rexroth-4wrpeh6-24.yaml
    recipe: flow.yaml
    examples: ["4WRPEH 6 C3 B24L-2X/G24K0/A1M", "4WRPEH 6 C4 B24L-2X/G24K0/A1M"]
  - name: Bosch Rexroth 4WRPEH 6, 40 l/min, inflected spool
    glob: "4WRPEH6C?B40P-*"
    valve: valves/rexroth-4wrpeh6-40p.yaml
    recipe: flow.yaml
    examples: ["4WRPEH 6 C3 B40P-2X/G24K0/A1M"]
  # 4WS2EM 10: the spool overlap letter (C, E) after the flow code is the shop's own
  # notation, not the data sheet's full ordering code
  - name: Bosch Rexroth 4WS2EM 10, 45 l/min, overlapped spool C
    regex: '4WS2EM10-\dX/45-?C(/.*)?'
    valve: valves/rexroth-4ws2em10-45c.yaml
    recipe: flow.yaml
    examples: ["4WS2EM 10-5X/45-C"]
  - name: Bosch Rexroth 4WS2EM 10, 45 l/min, underlapped spool E
    regex: '4WS2EM10-\dX/45-?E(/.*)?'
    valve: valves/rexroth-4ws2em10-45e.yaml
    recipe: flow.yaml
    examples: ["4WS2EM 10-5X/45-E"]
  # every D661 the shop services is the 20 l/min flow code: add an entry per flow code
  - name: Moog D661 Highresponse, 20 l/min
    regex: 'D661-\d{4}[A-Z]?'
    valve: moog-d661-20
    recipe: flow.yaml
    examples: ["D661-5628C"]
  - name: Moog G771 flow-control servovalve
    glob: "G771*"
    valve: moog-g771-38
    recipe: flow.yaml
    examples: ["G771K200A"]
  - name: Moog G773 flow-control servovalve
    glob: "G773*"
    valve: moog-g773-38
    recipe: flow.yaml
    examples: ["G773K200A"]
  - name: Example two-stage servovalve, 40 l/min
    glob: "EX-SERVO-40"
    valve: valves/example-servo-40.yaml
    recipe: flow.yaml
    examples: ["EX-SERVO-40", "ex-servo-40"]
  - name: Example servovalve, 40 l/min, tight null (a customer's own limits)
    glob: "EX-SERVO-40-T*"
    valve: valves/example-servo-40.yaml
    recipe: flow.yaml
    limits:
      null_bias_pct: {min: -0.5, max: 0.5}
    examples: ["EX-SERVO-40-T", "EX-SERVO-40-T2"]
  - name: Example direct-operated proportional valve, 24 l/min
    glob: "EX-PROP-24*"
    valve: valves/example-prop-24.yaml
    recipe: flow.yaml
    examples: ["EX-PROP-24"]
