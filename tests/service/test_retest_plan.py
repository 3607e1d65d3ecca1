"""The re-test the monitoring proposes for drifting models (issue 28): the plan that fitted
them, cut to the drifting MVs, each one's prior the model in use and ``stop_when`` the
precision it had; nothing for a drifting DV."""

from __future__ import annotations

from pathlib import Path

from agent.plan import parse_plan
from agent.service.monitoring import retest_plan

ROOT = Path(__file__).resolve().parents[2]
TWO_MV = (ROOT / "config" / "plans" / "heater_two_mv_open_loop.yaml").read_text()


def _entry(mv: str, gain: float, rel: float | None = 0.04) -> dict[str, object]:
    return {"pv": "TIC-101.PV", "mv": mv, "type": "fopdt", "gain": gain, "deadtime_s": 270.0,
            "lag_s": 180.0, "gain_ci95_rel": rel, "fit": {"noise_sd": 0.25}}  # fmt: skip


def test_a_retest_keeps_only_the_drifting_mv_with_the_model_as_its_prior() -> None:
    """Of the two-MV plan only TIC-101 is kept, its prior the model in use, the target
    the gain's ±4 % the model had; the plan is valid and says why it was proposed."""
    proposal = retest_plan(TWO_MV, [(_entry("TIC-101.OP", 2.0), "gain 2.4 preferred")])
    assert proposal is not None
    doc, reason = proposal
    assert [m["tag"] for m in doc["mvs"]] == ["TIC-101"]
    assert doc["mvs"][0]["prior"] == {"gain": 2.0, "deadtime_s": 270.0, "lag_s": 180.0,
                                      "noise_sd": 0.25}  # fmt: skip
    assert doc["stop_when"]["gain_ci95_rel"] == 0.04
    assert "gain 2.4 preferred" in doc["description"]
    assert "±4 %" in reason
    plan = parse_plan(doc, "retest")
    assert [mv.tag for mv in plan.mvs] == ["TIC-101"]


def test_a_drifting_dv_gets_no_retest_and_a_wide_model_a_bounded_target() -> None:
    """A DV cannot be tested: no plan; a model known only to ±80 % asks for ±50 %."""
    assert retest_plan(TWO_MV, [(_entry("FI-102.PV", -0.5), "gain -0.6 preferred")]) is None
    proposal = retest_plan(TWO_MV, [(_entry("AIC-103.OP", -0.4, 0.8), "deadtime 300 s")])
    assert proposal is not None
    assert proposal[0]["stop_when"]["gain_ci95_rel"] == 0.5
