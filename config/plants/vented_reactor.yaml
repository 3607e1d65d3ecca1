# A reactor pressure loop whose process has a slow mode a test cannot see settle: the
# vent moves the pressure by a fast part (-6 kPa/%, lag 20 min) and a slow part
# (-12.7 kPa/%, lag 16 h, the reactor's inventory), held in AUTO by a gently tuned PI
# (direct acting: more OP, lower pressure). In an 8 h closed-loop test the PV shows the
# fast part; the slow one goes into the OP's slow drift, and a first order fitted to the
# record gives the fast part's gain (about -6) with a tight interval. The steady-state
# gain is -18.7 kPa/%: a test's model must leave it open, not report the fast part.
name: vented_reactor
description: Reactor pressure, fast and 16 h modes, PI in AUTO
dt_s: 2.0
scan_s: 10.0
seed: 702
start: 2026-01-05T06:00:00Z

signals:
  - name: reactor_pressure     # kPa
    base: 1500.0
    paths:
      - from: PIC-701.valve     # vent valve, % (no positioner): the gas space
        elements: [{gain: -6.0}, {deadtime_s: 120.0}, {lag_s: 1200.0}]
      - from: PIC-701.valve     # the inventory, far slower
        elements: [{gain: -12.7}, {deadtime_s: 120.0}, {lag_s: 57600.0}]

loops:
  - tag: PIC-701
    description: Reactor pressure
    pv: {signal: reactor_pressure, range: [0.0, 3000.0], units: kPa, noise_sd: 0.5}
    op: {initial: 50.0, valve: {}}
    tuning: {kc: 0.5, ti_s: 3600.0}
    action: direct
    mode: AUTO
    sp: 1500.0

true_models:
  - pv: PIC-701.PV
    mv: PIC-701.OP
    type: sopdt
    gain: -18.7
    deadtime_s: 120.0
    lag_s: 57600.0
    lag2_s: 1200.0
    lead_s: 19296.25668449198
    conditions: {PIC-701: MAN}
    tolerance: 1.0e-9
    note: the two first orders' sum, exact to rounding
