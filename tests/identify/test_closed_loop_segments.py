"""A closed loop's OP and a measured disturbance fitted jointly over episodes: some with an
SP step (the feed still), some with a feed step (the OP answering it through the loop),
as discovery in routine history finds them (issue 28)."""

from __future__ import annotations

import numpy as np

from agent.identify import fit
from agent.identify.models import ProcessModel
from agent.identify.moving import alone_segments, moving_segments
from agent.identify.problem import Layout

from .signals import closed_loop_pi_dv

TS = 6.0
#: The fired heater's outlet temperature: against TIC-101.OP, and against its feed.
OP = ProcessModel("fopdt", 1.6, 267.0, 186.0)
FEED = ProcessModel("fopdt", -0.5, 120.0, 240.0)
ROWS, STEP_AT, LEAD_IN = 400, 165, 69


def _episodes(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[tuple[int, int]]]:
    """Seven SP steps (2-6 °C) and four feed steps (4-10 m³/h, two in the first of them),
    each an episode from rest (PV, OP, the feed as measured, end to end), the loop the
    heater's TIC-101 (PI 0.35, 200 s)."""
    rng = np.random.default_rng(seed)
    pvs, ops, feeds, spans, at = [], [], [], [], 0
    for k in range(11):
        n = ROWS + (100 if k == 7 else 0)
        sp, feed = np.zeros(n), np.zeros(n)
        if k < 7:
            sp[STEP_AT:] = rng.uniform(2.0, 6.0) * rng.choice([-1.0, 1.0])
        else:
            feed[STEP_AT:] = rng.uniform(4.0, 10.0) * rng.choice([-1.0, 1.0])
            if k == 7:
                feed[STEP_AT + 100 :] += rng.uniform(4.0, 10.0) * rng.choice([-1.0, 1.0])
        noise = 0.25 * rng.standard_normal(n)
        pv, op = closed_loop_pi_dv(OP, FEED, sp, feed, TS, 0.35, 200.0, noise)
        pvs.append(350.0 + pv)
        ops.append(50.0 + op)
        feeds.append(120.0 + feed + 0.3 * rng.standard_normal(n))
        spans.append((at, at + n))
        at += n
    return np.concatenate(pvs), np.concatenate(ops), np.concatenate(feeds), spans


def test_which_segments_each_input_moves_in_and_alone() -> None:
    """The OP moves in every episode, the feed only in its own: the OP moves alone in
    the SP steps' episodes, the feed nowhere."""
    _, op, feed, spans = _episodes(1)
    layout = Layout(tuple(a for a, _ in spans))
    dus = [np.concatenate([x[a:b] - x[a] for a, b in spans]) for x in (op, feed)]
    moving = moving_segments(dus, layout)
    assert moving[0].all()
    assert moving[1].tolist() == [False] * 7 + [True] * 4
    assert alone_segments(moving).tolist() == [[True] * 7 + [False] * 4, [False] * 11]


def test_an_op_under_feedback_and_the_feed_it_answers_are_both_found() -> None:
    """Fitted jointly over the eleven episodes, both paths within 5 % in gain, their
    intervals holding the truth. (Started from single-path fits over every episode, the
    OP's fit took the feed's effect it answers for its own, and the joint fit stopped in
    a minimum of the two cancelling: the OP's gain 4.4, the feed's -1.9, on this seed;
    on seeds 1-8, four of eight. Now all eight within 1 % in gain.)"""
    pv, op, feed, spans = _episodes(1)
    ignore = np.zeros(pv.size, dtype=bool)
    for a, _ in spans:
        ignore[a : a + LEAD_IN] = True
    result = fit(pv, {"OP": op, "FEED": feed}, TS, model="fopdt", segments=spans, ignore=ignore)
    for path, truth in zip(result.paths, (OP, FEED), strict=True):
        m = path.model
        assert abs(m.gain / truth.gain - 1.0) < 0.05, (path.mv, m)
        for name in ("gain", "deadtime_s"):
            lo, hi = path.ci95[name]
            assert lo <= getattr(truth, name) <= hi, (path.mv, name, lo, hi)
