"""A warm-started refit (the online identifier's) lands where a cold fit of the same data
does: same structure, same parameters, same intervals."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pytest

from agent.identify import FitResult, estimate, fit, search, start
from agent.identify.models import ProcessModel

TS = 3.0


def _record(
    model: ProcessModel, n: int, seed: int, sd: float = 0.05
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    rng = np.random.default_rng(seed)
    u = np.r_[np.zeros(30), np.repeat(rng.choice([-1.0, 1.0], n // 15 + 1), 15)][:n]
    y = 10.0 + model.simulate(u, TS) + sd * rng.standard_normal(n)
    return y, u


def _searches_forbidden(monkeypatch: pytest.MonkeyPatch) -> None:
    """From here on, a structure search, an ARX start or a deadtime scan fails the test."""

    def refuse(*_: object, **__: object) -> None:
        raise AssertionError("a warm refit searched from nothing")

    for module, name in (
        (search, "_scan"),
        (start, "_arx_init"),
        (search, "_initial_second_order"),
        (estimate, "choose"),
        (estimate, "choose_miso"),
    ):
        monkeypatch.setattr(module, name, refuse)


def _same(warm: FitResult, cold: FitResult) -> None:
    assert [p.model.type for p in warm.paths] == [p.model.type for p in cold.paths]
    for w, c in zip(warm.paths, cold.paths, strict=True):
        for name, value in c.ci95.items():
            assert w.ci95[name] == pytest.approx(value, rel=1e-4, abs=1e-6), name
        assert w.model.gain == pytest.approx(c.model.gain, rel=1e-5)
        assert w.model.deadtime_s == pytest.approx(c.model.deadtime_s, rel=1e-4, abs=1e-3)
        assert w.model.lag_s == pytest.approx(c.model.lag_s, rel=1e-4)
        assert w.grade == c.grade
    assert warm.metrics.noise_sd == pytest.approx(cold.metrics.noise_sd, rel=1e-6)


@pytest.mark.parametrize(
    "true",
    [
        ProcessModel("fopdt", 0.8, 22.7, 45.0),
        ProcessModel("sopdt", 1.5, 12.0, 60.0, 20.0, 0.0),
        ProcessModel("integrating", 0.01, 15.0, 30.0),
    ],
    ids=["fopdt", "sopdt", "integrating"],
)
def test_a_warm_refit_of_more_data_equals_a_cold_fit_of_it(
    true: ProcessModel, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Warm-started from a fit of the first 60 % of the record (the structure kept, no
    deadtime scan, no ARX start), the refit of the whole record is the cold fit's."""
    y, u = _record(true, 1500, seed=11)
    early = fit(y[:900], {"mv": u[:900]}, TS)
    cold = fit(y, {"mv": u}, TS)
    _searches_forbidden(monkeypatch)
    warm = fit(y, {"mv": u}, TS, warm=early)
    assert cold.paths[0].model.type == true.type
    _same(warm, cold)
    assert warm.choice == early.choice  # why the structure: the cold fit's reason, kept


def test_a_warm_miso_refit_equals_a_cold_one(monkeypatch: pytest.MonkeyPatch) -> None:
    """Two MVs fitted jointly: warm from the first 60 %, the same as cold."""
    rng = np.random.default_rng(5)
    n = 2000
    u1 = np.repeat(rng.choice([-1.0, 1.0], n // 12 + 1), 12)[:n]
    u2 = np.repeat(rng.choice([-1.0, 1.0], n // 17 + 1), 17)[:n]
    y = (
        ProcessModel("fopdt", 2.0, 30.0, 60.0).simulate(u1, TS)
        + ProcessModel("fopdt", -0.7, 9.0, 25.0).simulate(u2, TS)
        + 0.05 * rng.standard_normal(n)
    )
    cut = 1200
    early = fit(y[:cut], {"a": u1[:cut], "b": u2[:cut]}, TS)
    cold = fit(y, {"a": u1, "b": u2}, TS)
    _searches_forbidden(monkeypatch)
    warm = fit(y, {"a": u1, "b": u2}, TS, warm=early)
    _same(warm, cold)


def test_a_warm_start_for_other_inputs_is_a_cold_fit() -> None:
    """A previous fit of other MVs (an MV that started moving since) is no start: the
    refit is the cold fit."""
    y, u = _record(ProcessModel("fopdt", 0.8, 22.7, 45.0), 1200, seed=2)
    other = fit(y, {"another": u}, TS)
    _same(fit(y, {"mv": u}, TS, warm=other), fit(y, {"mv": u}, TS))
