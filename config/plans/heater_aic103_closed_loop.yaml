# Closed-loop test of the fired heater's flue gas O2: AIC-103 stays in AUTO and its SP is
# stepped; the model fitted afterwards is PV against OP (the air damper), never against SP.
# In routine operation nobody moves this SP: AIC-103.OP moves only as its controller
# answers the O2 the fuel changes, so `stepagent discover` refuses its episodes as
# feedback (issue 28) and says which SP step would identify them.
name: AIC-103 closed loop
description: Flue gas O2 against the air damper, AIC-103 in AUTO, SP steps
mvs:
  - tag: AIC-103
    write: SP
    mode: AUTO
    low: 2.0
    high: 4.0
    max_move: 0.5
    min_hold_s: 180.0
    signal: {kind: steps, amplitude: 0.3, seed: 1}
    # 0.08 % O2 per % of air; the damper's 5 s and its positioner's 2 s beside the
    # flue gas's 30 s
    prior: {gain: 0.08, deadtime_s: 20.0, lag_s: 37.0, noise_sd: 0.02}
    tuning: {kc: 0.5, ti_s: 40.0}
cvs:
  - {tag: AIC-103.PV, low: 1.5, high: 6.0}
  - {tag: TIC-101.PV, low: 320.0, high: 380.0}
dvs: [FI-102.PV]
required_modes: {AIC-103: AUTO, FIC-101: CAS}
scan_s: 6.0
max_duration_s: 21600.0
run:
  heartbeat: {node: WATCHDOG.COUNT, interval_s: 10.0, state_node: WATCHDOG.STATE}
