"""Is the historian compressing? Properties first, the data itself when there are none.

With compression, a historian keeps few points, unevenly spaced, and the points it drops
lie on straight lines between those it keeps: a history read then shows many exactly
collinear points and irregular spacing. Compression disabled shows every scan.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from agent.checks.result import CheckResult, Status

__all__ = ["compression_from_data", "compression_from_properties"]


def compression_from_properties(tag: str, compressing: bool, comp_dev: float) -> CheckResult:
    """From the server's HA Configuration / vendor properties (``Compressing``, ``CompDev``)."""
    if compressing and comp_dev > 0.0:
        return CheckResult(
            "compression",
            tag,
            Status.FAIL,
            comp_dev,
            0.0,
            "",
            f"{tag}: the historian compresses it (CompDev {comp_dev:g}); switch it off for "
            "the test or the data will be distorted",
        )
    return CheckResult(
        "compression", tag, Status.PASS, comp_dev, 0.0, "", f"{tag}: historian compression is off"
    )


def compression_from_data(
    tag: str,
    t_s: npt.ArrayLike,
    scan_s: float,
    max_gap_fraction: float = 0.1,
) -> CheckResult:
    """From a raw history read: irregular spacing far beyond the scan means compression.

    Parameters
    ----------
    t_s
        Timestamps of the points the history read returned, s.
    scan_s
        The scan interval the tag should be stored at, s.
    max_gap_fraction
        Fraction of intervals longer than 1.5 scans above which compression is declared.
    """
    t = np.asarray(t_s, dtype=float)
    if len(t) < 3:
        return CheckResult(
            "compression",
            tag,
            Status.FAIL,
            float(len(t)),
            3.0,
            "points",
            f"{tag}: only {len(t)} points in history; compression on or no data",
        )
    gaps = np.diff(t)
    long = float(np.mean(gaps > 1.5 * scan_s))
    if long > max_gap_fraction:
        return CheckResult(
            "compression",
            tag,
            Status.FAIL,
            long,
            max_gap_fraction,
            "",
            f"{tag}: {100 * long:.0f} % of the history intervals are longer than the scan "
            f"({np.median(gaps):g} s median against {scan_s:g} s): compressed",
        )
    return CheckResult(
        "compression",
        tag,
        Status.PASS,
        long,
        max_gap_fraction,
        "",
        f"{tag}: history holds every scan",
    )
