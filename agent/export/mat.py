"""The model matrix as a MATLAB file (``scipy.io.savemat``): what ``tf`` needs, with
``ioDelay`` for the continuous models and ``Ts`` for the exact discrete ones.

Variables (``ny`` CVs × ``nu`` independents; cells are MATLAB cell arrays)::

    cvs, independents        cell {ny}, {nu}: tags
    roles                    cell {nu}: 'mv' or 'dv'
    cv_units, independent_units
    interval_s, n_coefficients, time_to_steady_state_s
    K, deadtime_s            ny × nu (0 where zeroed; integrating K per second)
    include, ramp            ny × nu, 1/0
    grade, reason, type      cell {ny, nu}
    num, den                 cell {ny, nu}: the delay-free continuous model, powers of s
                             (tf(num, den, 'ioDelay', deadtime_s))
    numd, dend               cell {ny, nu}: the exact discrete model at the interval,
                             deadtime included, equal lengths, so the same vectors are
                             powers of z⁻¹ and, descending, of z (tf(numd, dend, interval_s))
    step                     n_coefficients × ny × nu: the curves as the csv has them

A zeroed curve has num = numd = 0, den = dend = 1.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import scipy.io

from agent.export.matrix import ModelMatrix

__all__ = ["mat_variables", "write_mat"]


def _cells(shape: tuple[int, ...]) -> Any:
    return np.empty(shape, dtype=object)


def mat_variables(matrix: ModelMatrix) -> dict[str, Any]:
    """The variables :func:`write_mat` saves (layout in the module docstring)."""
    ny, nu = len(matrix.cvs), len(matrix.independents)
    num, den, numd, dend = (_cells((ny, nu)) for _ in range(4))
    grade, reason, kind = (_cells((ny, nu)) for _ in range(3))
    k, theta = np.zeros((ny, nu)), np.zeros((ny, nu))
    include, ramp = np.zeros((ny, nu)), np.zeros((ny, nu))
    step = np.zeros((matrix.n_coefficients, ny, nu))
    ind_units = _cells((nu,))
    ind_units[:] = ""
    cv_units = _cells((ny,))
    cv_units[:] = ""
    for i, cv in enumerate(matrix.cvs):
        for j, ind in enumerate(matrix.independents):
            c = matrix.curves[(cv, ind)]
            grade[i, j], reason[i, j] = c.grade, c.reason or ""
            kind[i, j] = c.model.type if c.model is not None else ""
            step[:, i, j] = c.coefficients
            if c.model is not None:
                cv_units[i] = c.units[0] or cv_units[i]
                ind_units[j] = c.units[1] or ind_units[j]
            if not c.include or c.model is None:
                num[i, j], den[i, j] = np.zeros(1), np.ones(1)
                numd[i, j], dend[i, j] = np.zeros(1), np.ones(1)
                continue
            k[i, j], theta[i, j] = c.model.gain, c.model.deadtime_s
            include[i, j], ramp[i, j] = 1.0, float(c.ramp)
            n, d = c.model.transfer()
            num[i, j], den[i, j] = np.asarray(n, dtype=float), np.asarray(d, dtype=float)
            b, a = c.model.discrete_tf(matrix.interval_s)
            width = max(len(b), len(a))
            numd[i, j] = np.pad(np.asarray(b, dtype=float), (0, width - len(b)))
            dend[i, j] = np.pad(np.asarray(a, dtype=float), (0, width - len(a)))
    cvs, inds, roles = _cells((ny,)), _cells((nu,)), _cells((nu,))
    cvs[:] = list(matrix.cvs)
    inds[:] = list(matrix.independents)
    roles[:] = [matrix.role(i) for i in matrix.independents]
    return {
        "cvs": cvs,
        "independents": inds,
        "roles": roles,
        "cv_units": cv_units,
        "independent_units": ind_units,
        "interval_s": matrix.interval_s,
        "n_coefficients": matrix.n_coefficients,
        "time_to_steady_state_s": matrix.time_to_steady_state_s,
        "K": k,
        "deadtime_s": theta,
        "include": include,
        "ramp": ramp,
        "grade": grade,
        "reason": reason,
        "type": kind,
        "num": num,
        "den": den,
        "numd": numd,
        "dend": dend,
        "step": step,
    }


def write_mat(path: Path, matrix: ModelMatrix) -> Path:
    """Write the matrix as a MATLAB ``.mat`` file (layout in the module docstring).

    Parameters
    ----------
    path
        The file (written whole or not at all).
    matrix
        The model matrix.
    """
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("wb") as fh:
        scipy.io.savemat(fh, mat_variables(matrix), oned_as="column")
    tmp.replace(path)
    return path
