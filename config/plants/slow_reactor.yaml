# A reactor pressure loop far slower than any test of it: first order plus deadtime with
# a 16 h time constant, held in AUTO by a PI controller (direct acting: more OP, lower
# pressure). A few hours of SP steps show only the start of the process's response: its
# initial slope (K/τ) is plain in the data, its steady-state gain (-18.7 kPa/%) is not.
# An identifier that reports a tight gain from such a test is confidently wrong.
name: slow_reactor
description: Reactor pressure, 16 h open-loop time constant, PI in AUTO
dt_s: 2.0
scan_s: 10.0
seed: 701
start: 2026-01-05T06:00:00Z

signals:
  - name: reactor_pressure     # kPa
    base: 1500.0
    paths:
      - from: PIC-701.valve     # vent valve, % (no positioner)
        elements: [{gain: -18.7}, {deadtime_s: 120.0}, {lag_s: 57600.0}]

loops:
  - tag: PIC-701
    description: Reactor pressure
    pv: {signal: reactor_pressure, range: [0.0, 3000.0], units: kPa, noise_sd: 0.5}
    op: {initial: 50.0, valve: {}}
    tuning: {kc: 1.5, ti_s: 3600.0}
    action: direct
    mode: AUTO
    sp: 1500.0

true_models:
  - pv: PIC-701.PV
    mv: PIC-701.OP
    type: fopdt
    gain: -18.7
    deadtime_s: 120.0
    lag_s: 57600.0
    conditions: {PIC-701: MAN}
    tolerance: 1.0e-9
    note: exact, to rounding (no other element in the path)
