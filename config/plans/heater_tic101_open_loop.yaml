# Open-loop test of the fired heater's outlet temperature: TIC-101 in MAN, its OP
# (the fuel flow set-point of FIC-101, in CAS) moved by a PRBS.
name: TIC-101 open loop
description: Heater outlet temperature against TIC-101.OP, FIC-101 in cascade
server:
  endpoint: opc.tcp://127.0.0.1:4840/stepagent/sim
  namespace_uri: urn:stepagent:sim
mvs:
  - tag: TIC-101
    write: OP
    mode: MAN
    low: 40.0
    high: 60.0
    max_move: 10.0
    min_hold_s: 60.0
    signal: {kind: prbs, amplitude: 4.0}
    prior: {gain: 2.0, deadtime_s: 270.0, lag_s: 180.0, noise_sd: 0.25}
cvs:
  - {tag: TIC-101.PV, low: 320.0, high: 380.0}
  - {tag: AIC-103.PV, low: 1.5, high: 6.0}
dvs: [FI-102.PV]
# TIC-101 is the cascade primary: its OP sets FIC-101.SP (an MPC moves that SP).
loops:
  TIC-101: {cascade_to: FIC-101}
required_modes: {TIC-101: MAN, FIC-101: CAS, AIC-103: AUTO}
scan_s: 6.0
max_duration_s: 21600.0
run:
  heartbeat: {node: WATCHDOG.COUNT, interval_s: 10.0, state_node: WATCHDOG.STATE}
