# Closed-loop test of the slow reactor (config/plants/slow_reactor.yaml): PIC-701 stays
# in AUTO and its SP is stepped for 6 h, as an engineer would who took the loop's
# prior from a short bump (lag 20 min) and gave no tuning. The process's own lag is 16 h:
# the record holds the start of its response, and the fit must say that the steady-state
# gain is not determined rather than report a tight wrong one.
name: PIC-701 closed loop
description: Reactor pressure, PIC-701 in AUTO, SP steps for 6 h
mvs:
  - tag: PIC-701
    write: SP
    mode: AUTO
    low: 1490.0
    high: 1510.0
    max_move: 10.0
    min_hold_s: 600.0
    signal: {kind: gbn, amplitude: 5.0, seed: 3}
    prior: {gain: -4.0, deadtime_s: 120.0, lag_s: 1200.0, noise_sd: 0.5}
cvs:
  - {tag: PIC-701.PV, low: 1450.0, high: 1550.0}
required_modes: {PIC-701: AUTO}
scan_s: 10.0
max_duration_s: 21600.0
run:
  baseline_s: 1800.0
