# Two loops that spoil a step test if nobody looks first.
#
# FIC-401: a flow loop whose valve sticks (Choudhury S = 5 %, J = 2 %, King Fig. 2.14).
# In AUTO the integral action winds the OP until the valve jumps: the loop hunts in a
# limit cycle although its tuning is sound.
#
# TIC-501: a temperature loop tuned too tight: the controller gain is about 1.3 times
# the ultimate gain (7.1 with this Ti), so it cycles, the amplitude held by the OP limits (25-75 %).
name: problem_loops
description: A sticky flow valve that hunts in AUTO and a loop tuned too tight
dt_s: 1.0
scan_s: 1.0
seed: 303
start: 2026-01-05T06:00:00Z

signals:
  - name: flow_401           # m3/h, 0.2 m3/h per % of valve travel
    base: 10.0
    paths:
      - from: FIC-401.valve
        elements: [{gain: 0.2}, {lag_s: 3.0}]
  - name: temp_501           # degC
    base: 150.0
    paths:
      - from: TIC-501.valve
        elements: [{gain: 1.5}, {deadtime_s: 40.0}, {lag_s: 90.0}]

loops:
  - tag: FIC-401
    description: Cooling water flow (sticky valve)
    pv: {signal: flow_401, range: [0.0, 20.0], units: m3/h, noise_sd: 0.005}
    op: {initial: 50.0, valve: {positioner_lag_s: 0.5, deadband_pct: 5.0, slip_jump_pct: 2.0}}
    tuning: {kc: 0.5, ti_s: 8.0}
    action: reverse
    mode: AUTO
    sp: 10.5
  - tag: TIC-501
    description: Reactor jacket temperature (tuned too tight)
    pv: {signal: temp_501, range: [0.0, 300.0], units: degC, noise_sd: 0.1}
    op: {initial: 50.0, limits: [25.0, 75.0], valve: {positioner_lag_s: 1.0}}
    tuning: {kc: 9.0, ti_s: 90.0}
    action: reverse
    mode: AUTO
    sp: 151.0

true_models:
  - pv: FIC-401.PV
    mv: FIC-401.OP
    type: fopdt
    gain: 0.2
    deadtime_s: 0.0
    lag_s: 3.0
    conditions: {FIC-401: MAN}
    tolerance: 0.30
    note: >
      the valve's 5 % deadband and 2 % jumps make any small step misleading (King: a sticky
      valve spoils the gain); only large moves in one direction show this gain
  - pv: TIC-501.PV
    mv: TIC-501.OP
    type: fopdt
    gain: 1.5
    deadtime_s: 40.0
    lag_s: 90.0
    conditions: {TIC-501: MAN}
    tolerance: 0.05
    note: positioner 1 s in series

# Measured on this file as shipped (4 h, seed 303): the first peak of the PV's
# autocorrelation after its first zero crossing.
expected:
  oscillations:
    - tag: FIC-401
      period_s: 135.0
      note: stick-slip limit cycle; the OP is a saw-tooth, the PV nearly square
    - tag: TIC-501
      period_s: 143.0
      note: limit cycle held by the OP limits; near the ultimate period with PI (160 s)
