# The heater's open-loop test on a DCS with a DeltaV / Foundation Fieldbus tag layout:
# each block's values are TAG/PV.CV, TAG/SP.CV, TAG/OUT.CV, and its mode is two nodes,
# TAG/MODE.TARGET (what the operator asked) and TAG/MODE.ACTUAL (what the block does),
# each a bitmask (OOS 128, IMAN 64, LO 32, MAN 16, AUTO 8, CAS 4, RCAS 2, ROUT 1).
# The agent judges the actual mode and expects the target to agree.
#
# Serve the simulation this way with `stepagent sim --layout fieldbus`.
name: TIC-101 open loop (Fieldbus layout)
description: Heater outlet temperature against TIC-101's OUT, blocks with target/actual modes
server:
  endpoint: opc.tcp://127.0.0.1:4840/stepagent/sim
  namespace_uri: urn:stepagent:sim
mode_coding: bitmask
loops:
  TIC-101: {mode_target: true, cascade_to: FIC-101}
  FIC-101: {mode_target: true}
  AIC-103: {mode_target: true}
tags:
  TIC-101.PV: TIC-101/PV.CV
  TIC-101.SP: TIC-101/SP.CV
  TIC-101.OP: TIC-101/OUT.CV
  TIC-101.TI: TIC-101/TI.CV
  TIC-101.MODE: TIC-101/MODE.ACTUAL
  TIC-101.MODE_TARGET: TIC-101/MODE.TARGET
  FIC-101.PV: FIC-101/PV.CV
  FIC-101.SP: FIC-101/SP.CV
  FIC-101.OP: FIC-101/OUT.CV
  FIC-101.MODE: FIC-101/MODE.ACTUAL
  FIC-101.MODE_TARGET: FIC-101/MODE.TARGET
  AIC-103.PV: AIC-103/PV.CV
  AIC-103.OP: AIC-103/OUT.CV
  AIC-103.MODE: AIC-103/MODE.ACTUAL
  AIC-103.MODE_TARGET: AIC-103/MODE.TARGET
  FI-102.PV: FI-102/PV.CV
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
required_modes: {TIC-101: MAN, FIC-101: CAS, AIC-103: AUTO}
scan_s: 6.0
max_duration_s: 21600.0
run:
  heartbeat: {node: WATCHDOG.COUNT, interval_s: 10.0, state_node: WATCHDOG.STATE}
