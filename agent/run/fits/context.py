"""What a fitted model carries beside its parameters, for an MPC engineer: the units, the
time to steady state and the coefficient count at the scan, the response in words, the
operating point, and for a cascade's primary the conversion to the secondary's set-point
an MPC moves (what it holds for: :mod:`agent.run.fits.conditions`)."""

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
    state and the coefficient count at the scan, the response in words, and the
    operating point (the baseline's median PV, the MV before the first move)."""
    pv, mv = model["pv"], model["mv"]
    model["units"] = {"pv": meta.get(pv, {}).get("units"), "mv": meta.get(mv, {}).get("units")}
    settle = path.model.settling_time_s()
    model["settling_time_s"] = settle
    model["coefficients"] = len(path.model.step_response(plan.scan_s, settle).coefficients)
    model["response"] = describe_response(path.model, pv, mv)
    base = good[good["phase"] == "baseline"] if "phase" in good else good.iloc[:0]
    source = "baseline"
    if base.empty:  # data without a baseline (an older run, a file): the first scan
        base, source = good.iloc[:1], "first scan"
    secondary = plan.secondary_of(mv.rsplit(".", 1)[0]) if mv.endswith(".OP") else None
    if secondary is not None and f"{secondary}.SP" in good:
        # The OP as the scan read it, beside the SP read with it (an OP the run writes
        # is recorded as the value in force, its read as ``<OP>.read``).
        op = good[f"{mv}.read"] if f"{mv}.read" in good else good[mv]
        step_s = good["time"].diff().dt.total_seconds().to_numpy() if "time" in good else None
        follows = None if step_s is None else np.isclose(step_s, plan.scan_s, rtol=0.05)
        factor = op_to_sp(
            op.to_numpy(dtype=float), good[f"{secondary}.SP"].to_numpy(dtype=float), follows
        )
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


def op_to_sp(
    op: npt.NDArray[np.float64],
    sp: npt.NDArray[np.float64],
    follows: npt.NDArray[np.bool_] | None = None,
) -> float | None:
    """The secondary's SP per % of the primary's OP, by least squares over the whole test
    (the DCS maps the OP onto the secondary's range); ``None`` when the OP did not move or
    the SP did not follow it (r² below 0.99: not a cascade in CAS over the test).

    The SP is *read* at the scan, and a read may see the SP of the OP before a move
    written at that scan (or, on a DCS, of the OP of the controller cycle before). So the
    SP of each row is regressed on the OP of that row *and* of the row before: whichever
    of the two the read saw, the SP per % is the sum of the two slopes. Every row with
    both OPs and the SP counts, so a closed-loop record, whose OP moves every scan, has
    its conversion as an open-loop one has.

    Parameters
    ----------
    op
        The primary's OP, one value per row of the records, %.
    sp
        The secondary's SP read at those rows, its PV units.
    follows
        One flag per row: it is the scan right after the row before (rows of several
        stretches end to end: the first row of each has no row before it). Default: all.

    Returns
    -------
    float or None
        SP units per % of OP.
    """
    x = np.asarray(op, dtype=float)
    y = np.asarray(sp, dtype=float)
    now, before, read = x[1:], x[:-1], y[1:]
    ok = np.isfinite(now) & np.isfinite(before) & np.isfinite(read)
    if follows is not None:
        ok &= np.asarray(follows, dtype=bool)[1:]
    now, before, read = now[ok], before[ok], read[ok]
    if read.size < 4 or np.ptp(now) == 0.0:
        return None
    design = np.column_stack([now, before, np.ones_like(now)])
    coef, *_ = np.linalg.lstsq(design, read, rcond=None)
    resid = read - design @ coef
    spread = float(np.sum((read - read.mean()) ** 2))
    if spread == 0.0 or 1.0 - float(resid @ resid) / spread < 0.99:
        return None
    return float(coef[0] + coef[1])
