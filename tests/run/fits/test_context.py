"""The cascade's conversion a model carries: the secondary's SP per % of the primary's OP."""

from __future__ import annotations

import numpy as np
import pytest

from agent.run.fits.context import op_to_sp

#: FIC-101's 0-10 t/h over the OP's 0-100 %.
PER_OP = 0.1


def _auto_op(n: int, seed: int) -> np.ndarray:
    """An OP in AUTO: a new value every scan (a controller answering noise and moves)."""
    rng = np.random.default_rng(seed)
    return 50.0 + np.cumsum(rng.normal(0.0, 0.3, n))


def test_a_closed_loop_op_moving_every_scan_still_gives_the_conversion() -> None:
    """No two scans alike: every row counts, the slope is the DCS's mapping."""
    op = _auto_op(600, 1)
    assert not np.any(op[1:] == op[:-1])
    assert op_to_sp(op, PER_OP * op) == pytest.approx(PER_OP, rel=1e-9)


def test_a_read_that_saw_the_op_before_the_move_does_not_bias_it() -> None:
    """Half the rows' SP reads show the OP of the row before: the sum of the two slopes."""
    op = _auto_op(800, 2)
    rng = np.random.default_rng(3)
    early = rng.random(op.size) < 0.5
    seen = np.where(early, np.r_[op[0], op[:-1]], op)
    sp = 2.0 + PER_OP * seen
    assert op_to_sp(op, sp) == pytest.approx(PER_OP, rel=1e-3)


def test_rows_of_another_stretch_are_not_paired() -> None:
    """The first row of a stretch has no row before it: a jump between stretches is not
    a move the SP failed to follow."""
    op = _auto_op(400, 4)
    op[200:] += 30.0  # the second stretch, at another operating point
    seen = np.r_[op[0], op[:-1]]  # every read sees the OP of the row before
    follows = np.ones(op.size, dtype=bool)
    follows[200] = False
    sp = PER_OP * seen
    sp[200] = PER_OP * op[200]  # its row before is not in the record
    assert op_to_sp(op, sp, follows) == pytest.approx(PER_OP, rel=1e-9)


def test_no_cascade_no_conversion() -> None:
    """An SP that does not follow the OP, or an OP that never moved: none."""
    op = _auto_op(300, 5)
    assert op_to_sp(op, np.random.default_rng(6).normal(5.0, 1.0, op.size)) is None
    assert op_to_sp(np.full(300, 50.0), np.full(300, 5.0)) is None
