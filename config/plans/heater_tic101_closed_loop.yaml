# Closed-loop test of TIC-101: the loop stays in AUTO and its SP is stepped. The model
# fitted afterwards is still PV against OP, never PV against SP.
name: TIC-101 closed loop
description: Heater outlet temperature, TIC-101 in AUTO, SP steps
mvs:
  - tag: TIC-101
    write: SP
    mode: AUTO
    low: 340.0
    high: 360.0
    max_move: 8.0
    min_hold_s: 300.0
    signal: {kind: steps, amplitude: 6.0, seed: 1}
    prior: {gain: 2.0, deadtime_s: 270.0, lag_s: 180.0, noise_sd: 0.25}
    # TIC-101's own PI (from the DCS): the SP steps are held for the closed loop's settling
    tuning: {kc: 0.35, ti_s: 200.0}
cvs:
  - {tag: TIC-101.PV, low: 320.0, high: 380.0}
dvs: [FI-102.PV]
# TIC-101 is the cascade primary: its OP sets FIC-101.SP (an MPC moves that SP).
loops:
  TIC-101: {cascade_to: FIC-101}
required_modes: {TIC-101: AUTO, FIC-101: CAS, AIC-103: AUTO}
scan_s: 6.0
max_duration_s: 21600.0
run:
  heartbeat: {node: WATCHDOG.COUNT, interval_s: 10.0, state_node: WATCHDOG.STATE}
