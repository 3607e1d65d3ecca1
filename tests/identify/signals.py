"""Test inputs and closed-loop data made inside the tests (no plant needed)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.signal import lfilter, max_len_seq

from agent.identify import ProcessModel

FloatArray = npt.NDArray[np.float64]


def prbs(
    n: int, hold: int, amplitude: float = 1.0, nbits: int = 7, lead_in: int = 20
) -> FloatArray:
    """A PRBS of ±amplitude, each bit held ``hold`` samples, after ``lead_in`` zeros."""
    seq = max_len_seq(nbits)[0].astype(float) * 2.0 - 1.0
    bits = np.tile(seq, n // (len(seq) * hold) + 2)
    signal = np.repeat(bits, hold)[: n - lead_in] * amplitude
    return np.concatenate([np.zeros(lead_in), signal])


def steps(n: int, at: int, size: float) -> FloatArray:
    """A single step of ``size`` at sample ``at``."""
    u = np.zeros(n)
    u[at:] = size
    return u


def closed_loop_pi(
    model: ProcessModel,
    sp: FloatArray,
    ts: float,
    kc: float,
    ti_s: float,
    noise: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray]:
    """PV and OP of a velocity-form PI loop around ``model`` (reverse action), exactly sampled.

    Returns deviations from the operating point: ``(pv, op)``.
    """
    b, a = model.discrete_tf(ts)
    n = len(sp)
    pv, op = np.zeros(n), np.zeros(n)
    e_prev = 0.0
    nb, na = len(b), len(a)
    for k in range(n):
        # y[k] from past inputs and outputs (b[0] is 0 for a sampled process).
        acc = sum(b[j] * op[k - j] for j in range(1, nb) if k - j >= 0)
        acc -= sum(a[j] * pv[k - j] for j in range(1, na) if k - j >= 0)
        pv[k] = acc
        measured = pv[k] + (noise[k] if noise is not None else 0.0)
        e = sp[k] - measured
        op[k] = (op[k - 1] if k else 0.0) + kc * ((e - e_prev) + ts / ti_s * e)
        e_prev = e
    return pv + (noise if noise is not None else 0.0), op


def closed_loop_pi_dv(
    model: ProcessModel,
    dv_model: ProcessModel,
    sp: FloatArray,
    dv: FloatArray,
    ts: float,
    kc: float,
    ti_s: float,
    noise: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """As :func:`closed_loop_pi`, with a measured disturbance ``dv`` acting on the PV
    through ``dv_model`` (open loop: the loop answers it through the PV only).

    Returns deviations from the operating point: ``(pv, op)``, the PV with ``noise``.
    """
    b, a = model.discrete_tf(ts)
    bd, ad = dv_model.discrete_tf(ts)
    from_dv = lfilter(bd, ad, dv)
    n = len(sp)
    pv, op = np.zeros(n), np.zeros(n)
    e_prev = 0.0
    for k in range(n):
        acc = sum(b[j] * op[k - j] for j in range(1, len(b)) if k - j >= 0)
        acc -= sum(a[j] * pv[k - j] for j in range(1, len(a)) if k - j >= 0)
        pv[k] = acc
        e = sp[k] - (pv[k] + from_dv[k] + noise[k])
        op[k] = (op[k - 1] if k else 0.0) + kc * ((e - e_prev) + ts / ti_s * e)
        e_prev = e
    return pv + from_dv + noise, op
