"""What a :class:`~agent.identify.problem.Separable` remembers between residuals: the
newest first-order responses and free responses, by the parameters that make them."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from agent.lti import first_order_response

__all__ = ["MEMO_FROM_ROWS", "MEMO_SIZE", "Memo"]

FloatArray = npt.NDArray[np.float64]
Key = tuple[float | int | None, ...]

#: Values a :class:`Memo` keeps, the newest.
MEMO_SIZE = 8
#: Records from which they are remembered: on a shorter one (250 to 1,000 samples) a
#: response costs about what remembering it does (a finite difference in a lag moves
#: both of a second order's parts but along the lag ratio), on 3,000 it saves 4 %.
MEMO_FROM_ROWS = 2000


class Memo:
    """The newest values of a function, at most :data:`MEMO_SIZE` of them, by key.

    A finite-difference Jacobian moves one parameter at a time: a step in a second
    order's lag ratio leaves its first lag's first-order part and free response as they
    were, and a step in a deadtime leaves every free response. The values are the
    function's own, computed once (never written to after).
    """

    def __init__(self) -> None:
        self.kept: dict[Key, FloatArray] = {}

    def get(self, key: Key) -> FloatArray | None:
        """The value kept for ``key``, or ``None``."""
        return self.kept.get(key)

    def put(self, key: Key, value: FloatArray) -> FloatArray:
        """Keep ``value`` for ``key`` (the oldest value goes when full); ``value``."""
        if MEMO_SIZE <= 0:  # nothing remembered
            return value
        if len(self.kept) >= MEMO_SIZE:
            del self.kept[next(iter(self.kept))]
        self.kept[key] = value
        return value

    def first_order(
        self, i: int, a: int
    ) -> Callable[[float, float, float, FloatArray], FloatArray]:
        """:func:`agent.lti.first_order_response` of path ``i``'s segment from row ``a``,
        remembered by lag and deadtime."""

        def response(tau_s: float, theta_s: float, ts: float, u: FloatArray) -> FloatArray:
            key = (i, a, tau_s, theta_s)
            hit = self.kept.get(key)
            if hit is None:
                hit = self.put(key, first_order_response(tau_s, theta_s, ts, u))
            return hit

        return response
