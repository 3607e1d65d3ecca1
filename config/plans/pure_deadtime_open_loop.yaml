# Open-loop test of the pure-deadtime rig (config/plants/pure_deadtime.yaml): TIC-601 in
# MAN, its OP moved by a PRBS. The plant is exactly FOPDT with a deadtime of 22.7 s on a
# 3 s scan, so the fitted deadtime shows any timing error of the recorder to a fraction
# of a scan.
name: TIC-601 open loop
description: Pipe outlet temperature against TIC-601.OP (pure FOPDT, deadtime 22.7 s)
server:
  endpoint: opc.tcp://127.0.0.1:4840/stepagent/sim
  namespace_uri: urn:stepagent:sim
mvs:
  - tag: TIC-601
    write: OP
    mode: MAN
    low: 40.0
    high: 60.0
    max_move: 10.0
    min_hold_s: 9.0
    signal: {kind: prbs, amplitude: 3.0}
    prior: {gain: 0.8, deadtime_s: 22.0, lag_s: 45.0, noise_sd: 0.05}
cvs:
  - {tag: TIC-601.PV, low: 40.0, high: 80.0}
required_modes: {TIC-601: MAN}
scan_s: 3.0
max_duration_s: 7200.0
