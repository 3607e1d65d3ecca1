# Open-loop test of two MVs at once: TIC-101.OP (fuel, through FIC-101 in cascade) and
# AIC-103.OP (the air damper), both loops in MAN, each moved by its own PRBS (shifted
# copies of one m-sequence, so the two are uncorrelated). One test gives the models of
# both CVs against both MVs, as an MPC needs them.
name: TIC-101 and AIC-103 open loop
description: Outlet temperature and flue O2 against fuel and air, both loops in MAN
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
  - tag: AIC-103
    write: OP
    mode: MAN
    low: 40.0
    high: 60.0
    max_move: 10.0
    min_hold_s: 60.0
    signal: {kind: prbs, amplitude: 5.0}
    # The slowest response the damper drives (TIC-101.PV, through the firebox), not its
    # own loop's fast O2: it times the PRBS, and the gate adds its excursion to
    # TIC-101.PV's (not to the O2's).
    prior: {gain: -0.4, deadtime_s: 270.0, lag_s: 190.0, noise_sd: 0.25, pv: TIC-101.PV}
cvs:
  - {tag: TIC-101.PV, low: 320.0, high: 380.0}
  - {tag: AIC-103.PV, low: 1.5, high: 6.0}
dvs: [FI-102.PV]
# TIC-101 is the cascade primary: its OP sets FIC-101.SP (an MPC moves that SP).
loops:
  TIC-101: {cascade_to: FIC-101}
required_modes: {TIC-101: MAN, FIC-101: CAS, AIC-103: MAN}
scan_s: 6.0
max_duration_s: 21600.0
run:
  heartbeat: {node: WATCHDOG.COUNT, interval_s: 10.0, state_node: WATCHDOG.STATE}
