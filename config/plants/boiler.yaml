# Two level loops a step test must treat with care.
#
# LIC-201: a surge tank. Its level integrates the difference between inflow (FI-202, a
# disturbance) and the outflow through LIC-201's valve: a non-self-regulating process,
# gain in % of level per second per % of valve (King 2.52-2.58). The balance point is
# the valve position at start.
#
# LIC-301: a steam drum. More feedwater first lowers the level (cold water collapses
# steam bubbles: shrink) and then raises it: an integrating process with inverse response.
# More steam drawn (FI-302) first swells the level, then lowers it.
name: boiler
description: Surge tank level (integrating) and steam drum level (integrating, inverse response)
dt_s: 1.0
scan_s: 1.0
seed: 202
start: 2026-01-05T06:00:00Z

disturbances:
  - name: tank_inflow
    base: 40.0
    units: m3/h
  - name: steam_flow
    base: 50.0
    units: t/h

signals:
  - name: tank_outflow       # m3/h, 0.8 m3/h per % of valve travel
    base: 40.0
    paths:
      - from: LIC-201.valve
        elements: [{gain: 0.8}, {lag_s: 2.0}]
  - name: tank_level         # % of the level transmitter's range
    base: 50.0
    paths:
      - from: tank_inflow
        elements: [{integrator_per_s: 0.01}]
      - from: tank_outflow
        elements: [{integrator_per_s: -0.01}, {deadtime_s: 8.5}]
  - name: feedwater          # t/h, 1 t/h per % of valve travel
    base: 50.0
    paths:
      - from: LIC-301.valve
        elements: [{gain: 1.0}, {lag_s: 3.0}]
  - name: drum_level         # %; K(1 - 60 s)/(s (20 s + 1)): shrink, then rise
    base: 50.0
    paths:
      - from: feedwater
        elements: [{integrator_per_s: 0.004}, {leadlag: {lead_s: -60.0, lag_s: 20.0}}]
      - from: steam_flow
        elements: [{integrator_per_s: -0.004}, {leadlag: {lead_s: -60.0, lag_s: 20.0}}]

loops:
  - tag: LIC-201
    description: Surge tank level
    pv: {signal: tank_level, range: [0.0, 100.0], units: "%", noise_sd: 0.1}
    op: {initial: 50.0, valve: {positioner_lag_s: 1.0}}
    tuning: {kc: 0.8, ti_s: 600.0}
    action: direct
    mode: AUTO
  - tag: LIC-301
    description: Steam drum level
    pv: {signal: drum_level, range: [0.0, 100.0], units: "%", noise_sd: 0.1}
    op: {initial: 50.0, valve: {}}
    tuning: {kc: 0.6, ti_s: 900.0}
    action: reverse
    mode: AUTO

indicators:
  - tag: FI-202
    description: Surge tank inflow
    pv: {signal: tank_inflow, range: [0.0, 80.0], units: m3/h, noise_sd: 0.2}
  - tag: FI-302
    description: Steam flow
    pv: {signal: steam_flow, range: [0.0, 100.0], units: t/h, noise_sd: 0.2}

true_models:
  - pv: LIC-201.PV
    mv: LIC-201.OP
    type: integrating
    gain: -0.008
    deadtime_s: 8.5
    lag_s: 2.0
    lag2_s: 1.0
    conditions: {LIC-201: MAN}
    note: "%/s per %: 0.8 m3/h per % of valve, 0.01 %/s per m3/h; valve positioner 1 s"
  - pv: LIC-301.PV
    mv: LIC-301.OP
    type: integrating
    gain: 0.004
    deadtime_s: 0.0
    lag_s: 20.0
    lag2_s: 3.0
    lead_s: -60.0
    conditions: {LIC-301: MAN}
    note: inverse response (shrink); the 3 s lag is the feedwater line
