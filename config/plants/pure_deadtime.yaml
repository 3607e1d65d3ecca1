# A lab rig's water heater at the end of a long pipe: first order plus deadtime and
# nothing else. No cascade, no valve positioner, no analyser: the OP drives the heating
# element directly, so the PV's response to the OP is exactly the true model below.
#
# The deadtime (22.7 s) is not a whole number of scans (3 s) nor of steps (0.5 s): an
# identifier (or a recorder) that is one scan off shows it as a 3 s error, and one that
# rounds the deadtime to the scan shows it as up to 1.5 s.
name: pure_deadtime
description: Heater at the end of a pipe, first order plus a 22.7 s deadtime
dt_s: 0.5
scan_s: 3.0
seed: 601
start: 2026-01-05T06:00:00Z

signals:
  - name: pipe_temp          # degC at the end of the pipe
    base: 60.0
    paths:
      - from: TIC-601.valve   # the element's power, % (no positioner: the OP itself)
        elements: [{gain: 0.8}, {deadtime_s: 22.7}, {lag_s: 45.0}]

loops:
  - tag: TIC-601
    description: Pipe outlet temperature
    pv: {signal: pipe_temp, range: [0.0, 150.0], units: degC, noise_sd: 0.05}
    op: {initial: 50.0, valve: {}}
    tuning: {kc: 1.0, ti_s: 60.0}
    action: reverse
    mode: MAN

true_models:
  - pv: TIC-601.PV
    mv: TIC-601.OP
    type: fopdt
    gain: 0.8
    deadtime_s: 22.7
    lag_s: 45.0
    conditions: {TIC-601: MAN}
    tolerance: 1.0e-9
    note: exact, to rounding (no other element in the path)
