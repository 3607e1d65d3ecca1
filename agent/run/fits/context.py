"""What a fitted model carries beside its parameters, for an MPC engineer: the units, the
time to steady state and the coefficient count at the scan, the loops' modes it holds
for, the response in words, the operating point, and for a cascade's primary the
conversion to the secondary's set-point an MPC moves."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from agent.identify import PathResult
from agent.identify.report import describe_response
from agent.plan import Plan

__all__ = ["add_context", "op_to_sp"]


def add_context(
    model: dict[str, Any],
    path: PathResult,
    plan: Plan,
    meta: dict[str, Any],
    good: pd.DataFrame,
) -> None:
    """What an MPC engineer needs beside the parameters: the units, the time to steady
    state and the coefficient count at the scan, the loops' modes the model holds for,
    and the operating point (the baseline's median PV, the MV before the first move)."""
    pv, mv = model["pv"], model["mv"]
    model["units"] = {"pv": meta.get(pv, {}).get("units"), "mv": meta.get(mv, {}).get("units")}
    settle = path.model.settling_time_s()
    model["settling_time_s"] = settle
    model["coefficients"] = len(path.model.step_response(plan.scan_s, settle).coefficients)
    model["conditions"] = dict(plan.wanted_modes())
    model["response"] = describe_response(path.model, pv, mv)
    base = good[good["phase"] == "baseline"] if "phase" in good else good.iloc[:0]
    source = "baseline"
    if base.empty:  # data without a baseline (an older run, a file): the first scan
        base, source = good.iloc[:1], "first scan"
    secondary = plan.secondary_of(mv.rsplit(".", 1)[0]) if mv.endswith(".OP") else None
    if secondary is not None and f"{secondary}.SP" in good:
        factor = op_to_sp(good[mv].to_numpy(dtype=float), good[f"{secondary}.SP"].to_numpy())
        if factor is not None:  # an MPC moves the secondary's SP, in its units
            model["secondary"] = {
                "sp": f"{secondary}.SP",
                "sp_per_op": factor,
                "gain_per_sp": model["gain"] / factor,
                "units": meta.get(f"{secondary}.SP", {}).get("units"),
            }
    pvs, mvs = base[pv].dropna(), base[mv].dropna()
    if pvs.empty or mvs.empty:  # no good PV in the baseline's rows: the first good scan
        pvs, mvs, source = good[pv].dropna().iloc[:1], good[mv].dropna().iloc[:1], "first scan"
    model["operating_point"] = {"pv": float(pvs.median()), "mv": float(mvs.iloc[0]), "from": source}


def op_to_sp(op: npt.NDArray[np.float64], sp: npt.NDArray[np.float64]) -> float | None:
    """The secondary's SP per % of the primary's OP, by least squares over the test (the
    DCS maps the OP onto the secondary's range); ``None`` when the OP did not move or the
    SP did not follow it (r² below 0.99: not a cascade in CAS over the test).

    Only scans whose OP in force equals the one before are used: the SP is *read*, and a
    scan's read may come before that scan's move (then it shows the SP of the OP before).
    """
    held = np.r_[False, op[1:] == op[:-1]]
    ok = np.isfinite(op) & np.isfinite(sp) & held
    x, y = op[ok], np.asarray(sp, dtype=float)[ok]
    if x.size < 3 or np.ptp(x) == 0.0:
        return None
    slope, intercept = np.polyfit(x, y, 1)
    resid = y - (slope * x + intercept)
    spread = float(np.sum((y - y.mean()) ** 2))
    if spread == 0.0 or 1.0 - float(resid @ resid) / spread < 0.99:
        return None
    return float(slope)
