# The heater's open-loop test of TIC-101.OP, ending early once its models are good
# enough (stop_when), with soft limits on the outlet temperature. The signal is a GBN:
# the stop rule waits for one whole period of a PRBS, and a GBN has none, so the test
# may end after min_duration and one settling time. `stepagent design` recommends it
# (at the prior's noise every kind is within the target after one settling time; the
# GBN ends first with the tightest intervals), and bench/efficiency_bench measures it.
name: TIC-101 open loop, adaptive
description: Heater outlet temperature against TIC-101.OP, stopping when the models are good enough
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
    signal: {kind: gbn, amplitude: 4.0}
    prior: {gain: 2.0, deadtime_s: 270.0, lag_s: 180.0, noise_sd: 0.25}
cvs:
  - {tag: TIC-101.PV, low: 320.0, high: 380.0, soft_low: 335.0, soft_high: 365.0}
  - {tag: AIC-103.PV, low: 1.5, high: 6.0}
dvs: [FI-102.PV]
loops:
  TIC-101: {cascade_to: FIC-101}
required_modes: {TIC-101: MAN, FIC-101: CAS, AIC-103: AUTO}
scan_s: 6.0
max_duration_s: 21600.0
stop_when:
  gain_ci95_rel: 0.10
  dynamics_ci95_rel: 0.25
  min_duration_s: 1800.0
  max_duration_s: 28800.0
  refit_every_s: 300.0
run:
  heartbeat: {node: WATCHDOG.COUNT, interval_s: 10.0, state_node: WATCHDOG.STATE}
