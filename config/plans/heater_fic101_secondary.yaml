# The cascade's secondary alone: FIC-101 taken from CAS to AUTO (TIC-101 then
# initialises from its SP) and its SP moved: a fast closed-loop test of the fuel flow.
name: FIC-101 secondary
description: Fuel flow, FIC-101 taken out of cascade into AUTO, SP moved by a PRBS
mvs:
  - tag: FIC-101
    write: SP
    mode: AUTO
    low: 4.0
    high: 6.0
    max_move: 1.0
    min_hold_s: 6.0
    signal: {kind: prbs, amplitude: 0.4}
    prior: {gain: 1.0, deadtime_s: 1.0, lag_s: 8.0, noise_sd: 0.01}
cvs:
  - {tag: FIC-101.PV, low: 3.0, high: 7.0}
  - {tag: TIC-101.PV, low: 320.0, high: 380.0}
required_modes: {FIC-101: AUTO, AIC-103: AUTO}
scan_s: 1.0
max_duration_s: 3600.0
run:
  heartbeat: {node: WATCHDOG.COUNT, interval_s: 10.0, state_node: WATCHDOG.STATE}
