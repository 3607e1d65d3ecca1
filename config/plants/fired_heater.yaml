# King's fired heater (Process Control: A Practical Approach, ch. 2).
#
# TIC-101 (heater outlet temperature) is the primary of a cascade onto FIC-101 (fuel gas
# flow). FI-102 (feed flow) is a measured disturbance with negative gain. AIC-103 (flue
# gas oxygen) moves the air damper; with AIC-103 in AUTO, more fuel brings more air, which
# cools the heater: the temperature's response to fuel depends on AIC-103's mode (King
# Figure 2.11). Time in seconds, values in engineering units.
name: fired_heater
description: Fired heater, outlet temperature cascaded onto fuel flow, with O2 trim
dt_s: 1.0
scan_s: 1.0
seed: 101
start: 2026-01-05T06:00:00Z

disturbances:
  - name: feed_flow
    base: 120.0
    units: m3/h

signals:
  - name: fuel_flow          # t/h; the valve is linear, 0.1 t/h per % of travel
    base: 5.0
    paths:
      - from: FIC-101.valve
        elements: [{gain: 0.1}, {lag_s: 4.0}]
  - name: air_flow           # % of the fan's capacity through the damper
    base: 50.0
    paths:
      - from: AIC-103.valve
        elements: [{gain: 1.0}, {lag_s: 5.0}]
  - name: outlet_temp        # degC
    base: 350.0
    paths:
      - from: fuel_flow       # 20 degC per t/h; deadtime 4.45 min, lag 3.1 min
        elements: [{gain: 20.0}, {deadtime_s: 267.0}, {lag_s: 186.0}]
      - from: feed_flow       # more feed, cooler outlet
        elements: [{gain: -0.5}, {deadtime_s: 120.0}, {lag_s: 240.0}]
      - from: air_flow        # excess air cools the heater, through the same firebox
        elements: [{gain: -0.4}, {deadtime_s: 267.0}, {lag_s: 186.0}]
  - name: flue_o2            # % O2 in the flue gas
    base: 3.0
    paths:
      - from: fuel_flow
        elements: [{gain: -0.8}, {deadtime_s: 20.0}, {lag_s: 30.0}]
      - from: air_flow
        elements: [{gain: 0.08}, {deadtime_s: 20.0}, {lag_s: 30.0}]

loops:
  - tag: FIC-101
    description: Fuel gas flow
    pv: {signal: fuel_flow, range: [0.0, 10.0], units: t/h, noise_sd: 0.01}
    op: {initial: 50.0, valve: {positioner_lag_s: 1.0}}
    tuning: {kc: 0.8, ti_s: 5.0}
    action: reverse
    mode: CAS
  - tag: TIC-101
    description: Heater outlet temperature
    pv: {signal: outlet_temp, range: [250.0, 450.0], units: degC, noise_sd: 0.25, resolution: 0.01}
    op: {initial: 50.0, cascade_to: FIC-101}
    tuning: {kc: 0.35, ti_s: 200.0}
    action: reverse
    mode: AUTO
  - tag: AIC-103
    description: Flue gas oxygen
    pv: {signal: flue_o2, range: [0.0, 10.0], units: "%", noise_sd: 0.02}
    op: {initial: 50.0, valve: {positioner_lag_s: 2.0}}
    tuning: {kc: 0.5, ti_s: 40.0}
    action: reverse
    mode: AUTO

indicators:
  - tag: FI-102
    description: Heater feed flow
    pv: {signal: feed_flow, range: [0.0, 200.0], units: m3/h, noise_sd: 0.3}

# The APC watchdog: if the agent stops refreshing WATCHDOG.COUNT for a minute, the DCS
# puts these loops back to the mode, OP and SP they had when the watchdog was armed.
watchdog:
  timeout_s: 60.0
  loops: [TIC-101, FIC-101]

# What a step test should find. TIC-101.OP is in % of FIC-101's range (0-10 t/h), so
# 20 degC per t/h is 2 degC per % (dimensionless gain 1.0). The closed fuel flow loop adds
# a few seconds of apparent lag; the tolerance covers it.
true_models:
  - pv: TIC-101.PV
    mv: TIC-101.OP
    type: fopdt
    gain: 2.0
    deadtime_s: 267.0
    lag_s: 186.0
    conditions: {TIC-101: MAN, FIC-101: CAS, AIC-103: MAN}
    tolerance: 0.05
    note: AIC-103 in MAN, air held
  - pv: TIC-101.PV
    mv: TIC-101.OP
    type: fopdt
    gain: 1.6
    deadtime_s: 267.0
    lag_s: 186.0
    conditions: {TIC-101: MAN, FIC-101: CAS, AIC-103: AUTO}
    tolerance: 0.10
    note: >
      AIC-103 in AUTO answers each t/h of fuel with 10 % more air, worth -4 degC: the
      gain falls by a fifth (King Figure 2.11)
  - pv: FIC-101.PV
    mv: FIC-101.OP
    type: sopdt
    gain: 0.1
    deadtime_s: 0.5
    lag_s: 4.0
    lag2_s: 1.0
    conditions: {FIC-101: MAN}
    tolerance: 0.05
    note: >
      valve positioner (1 s) in series with the flow lag (4 s); the valve position
      reaches the process once a simulation step, half a step of apparent deadtime
