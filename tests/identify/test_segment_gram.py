"""The separable problem's Gram matrix summed segment by segment is the dense product's,
for every structure's columns and the rows a scan or a fit takes."""

from __future__ import annotations

import numpy as np
import pytest

from agent.identify.models import ModelType
from agent.identify.problem import SEGMENTED_GRAM_FROM, Layout, Separable
from agent.identify.structures import structure

NATS: dict[str, list[float]] = {
    "fopdt": [4.5, 8.0],
    "integrating": [4.5, 8.0],
    "sopdt": [10.0, 30.0, 5.0],
}


@pytest.mark.parametrize("kinds", [("fopdt", "fopdt"), ("integrating", "sopdt")])
@pytest.mark.parametrize("rows", [slice(0, None), slice(0, None, 4), slice(1234, None)])
def test_the_gram_by_segment_is_the_dense_product(
    kinds: tuple[ModelType, ModelType], rows: slice
) -> None:
    """Twelve segments of two inputs (a weight dropping some rows): the matrix summed by
    segment equals ``xs.T @ xs`` to rounding, and the linear parameters solved from it
    the dense product's (rows from 1234 leave three segments out: singular either way)."""
    rng = np.random.default_rng(7)
    n_seg, per = 12, 400
    n = n_seg * per
    assert n_seg >= SEGMENTED_GRAM_FROM
    u1 = np.repeat(rng.choice([-1.0, 1.0], n // 25), 25)
    u2 = np.repeat(rng.choice([-1.0, 1.0], n // 40), 40)
    layout = Layout(tuple(range(0, n, per)), rng.random(n) > 0.05)
    prob = Separable(rng.normal(size=n), [u1, u2], 1.0, [structure(k) for k in kinds], 0, layout)
    nats = [np.array(NATS[k]) for k in kinds]
    xs, _ = prob.design(nats, rows)
    assert prob.weight is not None
    xs = xs * prob.weight[rows][:, None]
    dense = xs.T @ xs
    by_segment = prob._gram(xs, rows, prob._owners(nats, rows))
    np.testing.assert_allclose(by_segment, dense, rtol=0, atol=1e-12 * np.abs(dense).max())
    unweighed, _ = prob.design(nats, rows)
    beta, _, _ = prob.solve(nats, rows)
    reference, _ = prob._linear(unweighed, rows, None)  # the dense product's solve
    np.testing.assert_allclose(beta, reference, rtol=1e-9, atol=1e-12)
