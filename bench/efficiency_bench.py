"""Plant time to a good enough model: the textbook's manual steps, a fixed PRBS, a GBN,
and the adaptive test (a plan's ``stop_when``).

Run: ``python -m bench.efficiency_bench [--seeds 20]`` (prints Markdown tables; about
a minute per seed on two cores).

"Good enough" is the issue's figure: every CV/MV pair's gain 95 % interval within ±10 %
of the gain, and its deadtime's and lag's within ±25 % of theirs. Every method moves the
MV by the plan's amplitude (the same MV budget) on the same plant with the same noise
seed; every seed is another noise record.

- **manual**: the textbook's protocol (King, ch. 2): after the baseline, step up by the
  amplitude, wait for steady state, step back down, wait, three times; "steady" is the
  agent's own test (:func:`agent.checks.steady.steady_state`, the R-statistic and a
  slope test over one settling time of the prior, every CV).
- **prbs**, **gbn**: the plan's designs played whole (a fixed plan cannot stop
  itself).
- **adaptive**: the agent itself (:func:`agent.run.execute` over OPC UA in lockstep)
  running the plan's PRBS with ``stop_when`` (gain ±10 %, response ±25 %, the plan's
  default refit interval: a third of the priors' settling time within 1 .. 5 min, so
  5 min on the heater and 66 s on the rig), ending when its own rule says the models
  are good enough; its time is the test's length in ``data.csv``. The rule counts the
  return and the settle recorded after it (``count_return``, the default: the record
  the test leaves, predicted by the Cramér-Rao bound of the current model). It waits
  for one whole signal period, so a second row runs the same PRBS design with
  :data:`ADAPTIVE_PERIODS` periods; the next two play the plan's GBN and steps designs
  instead (neither has a period to wait for). With this ``stop_when`` ``stepagent
  design`` recommends the GBN on both plants: "adaptive, GBN" is the adaptive test as
  the agent would design it. The last row is the GBN judged on the data so far alone
  (``count_return: false``, refit every 5 min: the rule before the return counted).

The in-process methods are simulated scan by scan on the same plant model (each move at
its scan, each row the value in force over the scan, as the recorder writes) and fitted
by the run's own pipeline (:func:`agent.run.fits.fitting.fit_plan`, warm-started from the
previous refit) every 5 min of test. A method's test time is from its first move to
its end (the manual protocol's last settle, the fixed plan's end, the adaptive test's
stop); its final intervals are the worst pair's at that end (for the adaptive test, of
the fit of its whole record, the settle after the return included), and "true gain
inside" counts the seeds whose final 95 % interval of the first CV's gain holds the
plant file's true gain. "Until settled at base"
adds what a test ending away from its base still costs the plant: the return and one
settling time of the priors (the agent records it, and its final fit uses those rows;
the manual protocol's last step is its return, so both columns are the same for it).

``--to-manual`` instead asks the adaptive GBN, on each seed, for the manual protocol's
own final gain interval on that seed. ``--bound`` prints what the Cramér-Rao bound at
the prior allows within 0.4× the manual protocol's time (the best up-down doublet, then
the return and its settle) against the manual protocol's own bound: whether "the
manual's intervals in 0.4× its time" is within reach at this amplitude at all. "First
met" is when a refit first showed the figure met, an oracle no fixed protocol has (the
adaptive test also waits for one signal period and one settling time before it
believes it).
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import statistics
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agent.checks.steady import steady_state
from agent.errors import DataFileError
from agent.identify.crb import cramer_rao
from agent.identify.models import ProcessModel
from agent.logs import configure_logging
from agent.plan import Plan, parse_plan
from agent.run.fits.fitting import PlanFit, fit_plan
from agent.run.record.recorder import Recorder
from agent.signals.plan_design import design_mv
from agent.sim import Mode, Plant, load_plant_file
from bench.run_models_bench import AIC_MAN, run_once

ROOT = Path(__file__).resolve().parents[1]
GAIN_REL, DYN_REL = 0.10, 0.25
REFIT_S = 300.0
_Z95 = 1.959963984540054
#: The adaptive test's stop_when: the figure, the refit interval the plan's default (a
#: third of the priors' settling time within 1 .. 5 min: 5 min on the heater, 66 s on
#: the rig), the return and its settle counted (the default).
STOP: dict[str, Any] = {"gain_ci95_rel": GAIN_REL, "dynamics_ci95_rel": DYN_REL}
#: The stop rule before it counted the return: the data so far alone, every 5 min.
ALONE = STOP | {"count_return": False, "refit_every_s": REFIT_S}
#: The adaptive test waits for one whole signal period: a PRBS of more, shorter periods
#: lets it stop sooner (the variant's rows).
ADAPTIVE_PERIODS = 6


@dataclass(frozen=True)
class Case:
    """One plant and plan."""

    name: str
    plant_file: str
    plan_file: str
    changes: dict[str, Any]
    modes: dict[str, Mode]
    settle_s: float


CASES = (
    Case(
        "fired heater, TIC-101.OP (AIC-103 in MAN)",
        "fired_heater.yaml",
        "heater_tic101_open_loop.yaml",
        {"required_modes": AIC_MAN},
        {"TIC-101": Mode.MAN, "AIC-103": Mode.MAN},
        5400.0,
    ),
    Case(
        "pure-deadtime rig, TIC-601.OP",
        "pure_deadtime.yaml",
        "pure_deadtime_open_loop.yaml",
        {},
        {},
        600.0,
    ),
)


@dataclass(frozen=True)
class Trial:
    """One method on one seed: when the figure was first met (s of test, ``None``:
    never), and the worst pair's relative half-widths at the method's end.

    ``end_s`` is the test's length from the first move; ``settled_s`` the plant time
    from the first move until the MV is back at its base and the plant has settled (the
    manual protocol's last step is that return; the agent returns the MV and records one
    settling time after it, which its final fit uses). ``covered``: the final 95 %
    interval of the first CV's gain holds the plant's true gain."""

    met_s: float | None
    end_s: float
    gain: float
    deadtime: float
    lag: float
    settled_s: float
    covered: bool = False


def _plant(case: Case, seed: int) -> Plant:
    spec = load_plant_file(ROOT / "config" / "plants" / case.plant_file)
    plant = Plant(spec.model_copy(update={"seed": seed}))
    for tag, mode in case.modes.items():
        plant.set_mode_as_operator(tag, mode)
    plant.advance(case.settle_s)
    return plant


def _plan(case: Case, **more: Any) -> Plan:
    data = yaml.safe_load((ROOT / "config" / "plans" / case.plan_file).read_text())
    data["server"] = {"endpoint": "opc.tcp://127.0.0.1:4840", "policy": "None", "mode": "None"}
    data["server"]["username"] = None
    data.update(case.changes, **more)
    return parse_plan(data, case.plan_file)


def true_gain(case: Case, plan: Plan) -> float:
    """The plant file's true gain of the first CV against the MV, in the case's modes."""
    spec = load_plant_file(ROOT / "config" / "plants" / case.plant_file)
    pv, mv = plan.cvs[0].tag, plan.mvs[0].node
    for tm in spec.true_models:
        agree = all(
            tag not in case.modes or case.modes[tag].name == mode
            for tag, mode in tm.conditions.items()
        )
        if tm.pv == pv and tm.mv == mv and agree:
            return float(tm.gain)
    raise LookupError(f"{case.plant_file} has no true model of {pv} against {mv}")


def covers(doc: dict[str, Any], pv: str, gain: float) -> bool:
    """The models document's 95 % interval of ``pv``'s gain holds ``gain``."""
    for m in doc["models"]:
        if m["pv"] == pv and m.get("input") != "dv":
            lo, hi = m["ci95"]["gain"]
            return lo is not None and hi is not None and lo <= gain <= hi
    return False


def _rel(ci: list[float | None], value: float) -> float:
    lo, hi = ci
    return math.inf if lo is None or hi is None or value <= 0 else (hi - lo) / 2.0 / value


def worst(doc: dict[str, Any], controlled: set[str]) -> tuple[float, float, float]:
    """The worst pair's gain, deadtime and lag 95 % half-widths, relative (``inf`` when
    a side is open); DVs' and controlled PVs' models are not the test's pairs."""
    g = d = t = 0.0
    for m in doc["models"]:
        if m["pv"] in controlled or m.get("input") == "dv":
            continue
        g = max(g, _rel(m["ci95"]["gain"], abs(m["gain"])))
        d = max(d, _rel(m["ci95"]["deadtime_s"], m["deadtime_s"]))
        t = max(t, _rel(m["ci95"]["lag_s"], m["lag_s"]))
    return g, d, t


def _met(figures: tuple[float, float, float]) -> bool:
    g, d, t = figures
    return g <= GAIN_REL and d <= DYN_REL and t <= DYN_REL


def simulate(
    case: Case, plan: Plan, seed: int, level: Callable[[float, list[dict[str, Any]]], float | None]
) -> Trial:
    """Record the plant scan by scan with the MV at ``level(t from the first move, rows)``
    (``None``: the method is done), refitting every :data:`REFIT_S` of test."""
    plant = _plant(case, seed)
    tags = plan.recorded_tags()
    node = plan.mvs[0].node
    base = plant.value(node)
    baseline = plan.baseline_duration_s()
    scan = plan.scan_s
    rows: list[dict[str, Any]] = []
    previous: PlanFit | None = None
    met: float | None = None
    figures = (math.inf, math.inf, math.inf)
    k = 0
    next_fit = REFIT_S
    while True:
        t = k * scan - baseline  # from the first move
        value = base if t < 0 else level(t, rows)
        if value is None:
            break
        if value != plant.value(node):
            plant.write(node, value)
        row: dict[str, Any] = {"time": plant.now, "phase": "baseline" if t < 0 else "test"}
        row.update({tag: plant.value(tag) for tag in tags})
        rows.append(row)
        if t >= next_fit:
            next_fit += REFIT_S
            previous, figures = _refit(plan, rows, previous)
            if met is None and _met(figures):
                met = t
        plant.advance(scan)
        k += 1
    end = max(0.0, (k - 1) * scan - baseline)
    previous, figures = _refit(plan, rows, previous)
    if met is None and _met(figures):
        met = end
    # Ended away from its base, the MV still has to go back and the plant to settle.
    back = 0.0 if abs(plant.value(node) - base) < 1e-9 else plan.after_duration_s()
    covered = previous is not None and covers(previous.doc, plan.cvs[0].tag, true_gain(case, plan))
    return Trial(met, end, *figures, settled_s=end + back, covered=covered)


def _refit(
    plan: Plan, rows: list[dict[str, Any]], previous: PlanFit | None
) -> tuple[PlanFit | None, tuple[float, float, float]]:
    df = pd.DataFrame(rows)
    df["time"] = pd.to_datetime(df["time"], utc=True)
    warm = {r.pv: r for r in previous.results} if previous is not None else None
    try:
        fitted = fit_plan(plan, df, {}, source="bench", run={}, warm=warm)
    except DataFileError:
        return previous, (math.inf, math.inf, math.inf)
    controlled = {r.pv for r in fitted.results for p in r.paths if p.grade == "-"}
    return fitted, worst(fitted.doc, controlled)


def manual(case: Case, plan: Plan, seed: int) -> Trial:
    """Up, settle, down, settle, three times; a step has settled when every CV passes the
    agent's steady-state test on the scans since the step (at most one settling time of
    the prior), checked every scan once a deadtime and a lag have passed."""
    mv = plan.mvs[0]
    prior = mv.prior
    assert prior is not None
    window = math.ceil((prior.deadtime_s + 4.0 * prior.lag_s) / plan.scan_s)
    a = mv.signal.amplitude
    steps = 6
    state = {"step": 0, "at": 0, "base": math.nan}

    def settled(rows: list[dict[str, Any]]) -> bool:
        recent = rows[max(int(state["at"]), len(rows) - window) :]
        times = np.arange(len(recent)) * plan.scan_s
        return all(
            steady_state(cv.tag, times, np.array([r[cv.tag] for r in recent])).status.value
            == "PASS"
            for cv in plan.cvs
        )

    def level(t: float, rows: list[dict[str, Any]]) -> float | None:
        if state["step"] == 0:  # the first move: up from where the MV is
            state.update(step=1, at=len(rows), base=float(rows[-1][mv.node]))
        since = (len(rows) - int(state["at"])) * plan.scan_s
        if since >= prior.deadtime_s + prior.lag_s and settled(rows):
            if state["step"] == steps:
                return None  # the last step down has settled
            state.update(step=int(state["step"]) + 1, at=len(rows))
        return state["base"] + a if int(state["step"]) % 2 == 1 else state["base"]

    return simulate(case, plan, seed, level)


def designed(kind: str) -> Callable[[Case, Plan, int], Trial]:
    """The plan's design of ``kind``, played whole."""

    def run(case: Case, plan: Plan, seed: int) -> Trial:
        mv = plan.mvs[0]
        base = _plant(case, seed).value(mv.node)
        sch = design_mv(plan, mv, kind, base)
        times = np.asarray(sch.times_s)
        values = np.asarray(sch.values)

        def level(t: float, _: list[dict[str, Any]]) -> float | None:
            if t >= sch.duration_s:
                return None
            i = int(np.searchsorted(times, t + 1e-9, side="right")) - 1
            return float(values[i]) if i >= 0 else base

        return simulate(case, plan, seed, level)

    return run


async def adaptive(
    case: Case,
    seed: int,
    signal: dict[str, Any] | None = None,
    stop: dict[str, Any] | None = None,
) -> Trial:
    """The agent's own run with ``stop_when`` (``stop``, default :data:`STOP`), over OPC
    UA in lockstep (with ``signal``'s fields instead of the plan's, when given: another
    kind, more periods)."""
    plant = _plant(case, seed)
    changes: dict[str, Any] = {"stop_when": stop or STOP, **case.changes}
    if signal:
        data = yaml.safe_load((ROOT / "config" / "plans" / case.plan_file).read_text())
        for mv in data["mvs"]:
            mv["signal"].update(signal)
        changes["mvs"] = data["mvs"]
    with tempfile.TemporaryDirectory() as tmp:
        out, _ = await run_once(plant, case.plan_file, Path(tmp), **changes)
        assert out.models is not None, out.reason
        df = Recorder.read(out.run_dir.data)
        plan = out.run_dir.plan()
        tested = float((df["phase"] == "test").sum()) * plan.scan_s
        settled = float((df["phase"] != "baseline").sum()) * plan.scan_s
        ended = out.models["run"].get("ended")
        controlled = {m["pv"] for m in out.models["models"] if m.get("grade") == "-"}
        figures = worst(out.models, controlled)
        covered = covers(out.models, plan.cvs[0].tag, true_gain(case, plan))
    met = tested if ended == "sufficient" else None
    return Trial(met, tested, *figures, settled_s=settled, covered=covered)


def _minutes(v: float | None) -> str:
    return "never" if v is None else f"{v / 60:.0f}"


def _median(values: list[float]) -> float:
    return statistics.median(values) if values else math.nan


def table(case: Case, trials: dict[str, list[Trial]]) -> list[str]:
    """One row per method: its plant time (median and worst over the seeds), against the
    manual protocol's, its final intervals, and when the figure was first met."""
    lines = [
        f"### {case.name}\n",
        "| method | test, min (median) | worst | × manual | until settled at base, min "
        "(median) | × manual | final gain ± % | deadtime ± % | lag ± % | figure met (of "
        "seeds) | true gain inside its interval (of seeds) | first met, min (median) |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    reference = _median([t.end_s for t in trials["manual"]])
    for name, ts in trials.items():
        ends = [t.end_s for t in ts]
        settled = _median([t.settled_s for t in ts])
        met = [t.met_s for t in ts if t.met_s is not None]
        final_met = sum(1 for t in ts if _met((t.gain, t.deadtime, t.lag)))
        lines.append(
            f"| {name} | {_median(ends) / 60:.0f} | {max(ends) / 60:.0f} | "
            f"{_median(ends) / reference:.2f} | {settled / 60:.0f} | {settled / reference:.2f} | "
            f"{100 * _median([t.gain for t in ts]):.2f} | "
            f"{100 * _median([t.deadtime for t in ts]):.2f} | "
            f"{100 * _median([t.lag for t in ts]):.2f} | {final_met}/{len(ts)} | "
            f"{sum(t.covered for t in ts)}/{len(ts)} | {_minutes(_median(met) if met else None)} |"
        )
    return lines


async def to_manual(seeds: int) -> None:
    """On each seed, the adaptive GBN asked for the manual protocol's own final gain
    interval on that seed (``stop_when.gain_ci95_rel``; its response's ±25 %, which both
    meet long before): how long it takes, against the manual protocol's length."""
    print("## The adaptive GBN asked for the manual protocol's final gain interval\n")
    for case in CASES:
        plan = _plan(case)
        rows: list[tuple[Trial, Trial]] = []
        for seed in range(1, seeds + 1):
            by_hand = manual(case, plan, seed)
            asked = STOP | {"gain_ci95_rel": by_hand.gain}
            rows.append((by_hand, await adaptive(case, seed, {"kind": "gbn"}, asked)))
        ratios = [a.end_s / m.end_s for m, a in rows]
        settled = [a.settled_s / m.settled_s for m, a in rows]
        good = [_as_good(m, a) for m, a in rows]
        within = sum(1 for g, r in zip(good, ratios, strict=True) if g and r <= 0.4)
        print(f"### {case.name}\n")
        print(
            "| method | test, min (median) | worst | × manual, per seed (median) | worst × | "
            "until settled at base, × manual (median) | final gain ± % | deadtime ± % | "
            "lag ± % |"
        )
        print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
        for name, pick in (("manual", 0), ("adaptive GBN, to the manual's gain", 1)):
            ts = [r[pick] for r in rows]
            ends = [t.end_s for t in ts]
            ratio = (
                f"{_median(ratios):.2f} | {max(ratios):.2f} | {_median(settled):.2f}"
                if pick
                else "1.00 | 1.00 | 1.00"
            )
            print(
                f"| {name} | {_median(ends) / 60:.0f} | {max(ends) / 60:.0f} | {ratio} | "
                f"{100 * _median([t.gain for t in ts]):.2f} | "
                f"{100 * _median([t.deadtime for t in ts]):.2f} | "
                f"{100 * _median([t.lag for t in ts]):.2f} |"
            )
        print(
            f"\nSeeds where the adaptive test ended on its rule with its gain, deadtime and "
            f"lag intervals all as narrow as the manual's or narrower: {sum(good)}/{seeds}; "
            f"and within 0.4× the manual's time: {within}/{seeds}.\n"
        )


def _bound_rel(prior: ProcessModel, u: np.ndarray, ts: float, noise: float) -> tuple[float, float]:
    """The gain's and the response's relative 95 % bound of record ``u`` (after 20 scans
    at base)."""
    b = cramer_rao(prior, np.concatenate((np.zeros(20), u)), ts, noise)
    dyn = max(b.deadtime_s, b.lag_s) / (prior.deadtime_s + prior.lag_s)
    return _Z95 * b.gain / abs(prior.gain), _Z95 * dyn


def _bound_row(case: Case, seeds: int) -> str:
    plan = _plan(case)
    mv = plan.mvs[0]
    assert mv.prior is not None
    assert mv.prior.noise_sd is not None
    prior, noise, ts = mv.prior.model(), mv.prior.noise_sd, plan.scan_s
    a = mv.signal.amplitude
    length = _median([manual(case, plan, seed).end_s for seed in range(1, seeds + 1)])
    hold = round(length / 6 / ts)
    by_hand = np.concatenate([np.full(hold, a if k % 2 == 0 else 0.0) for k in range(6)])
    manual_gain, _ = _bound_rel(prior, by_hand, ts, noise)
    after = plan.after_duration_s()
    budget = 0.4 * length - after
    best = (math.inf, math.inf, 0.0, 0.0)
    step = 10 * ts
    for t1 in np.arange(step, budget, step):
        for t2 in np.arange(step, budget - t1 + 1e-9, step):
            u = np.concatenate(
                (
                    np.full(round(t1 / ts), a),
                    np.full(round(t2 / ts), -a),
                    np.zeros(round(after / ts)),
                )
            )
            g, d = _bound_rel(prior, u, ts, noise)
            if g < best[0]:
                best = (g, d, float(t1), float(t2))
    g, d, t1, t2 = best
    return (
        f"| {case.name} | {length / 60:.0f} | {100 * manual_gain:.2f} | "
        f"{0.4 * length / 60:.1f} | {after / 60:.1f} | {t1 / 60:.1f} + {t2 / 60:.1f} | "
        f"{100 * g:.2f} | {100 * d:.2f} | {g / manual_gain:.2f} |"
    )


def bound(seeds: int) -> None:
    """What the Cramér-Rao bound allows within 0.4× the manual protocol, at the prior
    and its noise (white): the manual protocol's gain bound (its steps of its median
    length on ``seeds`` seeds), against the best of the tests that fit in 0.4× of its
    time until settled — up by the amplitude for ``t1``, down to minus it for ``t2``
    (twice the amplitude: the most a step can move within the budget), back to the base
    and the settle the agent records after it (``after_duration_s``)."""
    print("## The bound within 0.4× the manual protocol (Cramér-Rao, at the prior)\n")
    print(
        "| plant | manual, min | its gain bound ± % | 0.4× manual, min | settle after the "
        "return, min | best doublet t1 + t2, min | its gain bound ± % | its response ± % | "
        "best / manual |"
    )
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for case in CASES:
        print(_bound_row(case, seeds))
    print()


def _as_good(by_hand: Trial, adapted: Trial) -> bool:
    """The adaptive test ended on its rule, every interval as narrow as the manual's."""
    return (
        adapted.met_s is not None
        and adapted.gain <= by_hand.gain
        and adapted.deadtime <= by_hand.deadtime
        and adapted.lag <= by_hand.lag
    )


async def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else "")
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument(
        "--to-manual",
        action="store_true",
        help="instead: the adaptive GBN asked for the manual protocol's gain interval",
    )
    parser.add_argument(
        "--bound",
        action="store_true",
        help="instead: the Cramér-Rao bound of the best doublet within 0.4× the manual",
    )
    args = parser.parse_args()
    configure_logging("console", "error")
    logging.getLogger("asyncua").setLevel(logging.ERROR)
    if args.bound:
        bound(args.seeds)
        return
    if args.to_manual:
        await to_manual(args.seeds)
        return
    print("## Plant time until every pair's gain is within ±10 % and its deadtime and lag")
    print("## within ±25 % (95 % intervals)\n")
    for case in CASES:
        plan = _plan(case)
        variants: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {
            "adaptive": ({}, STOP),
            f"adaptive, PRBS of {ADAPTIVE_PERIODS} periods": (
                {"periods": ADAPTIVE_PERIODS},
                STOP,
            ),
            "adaptive, GBN": ({"kind": "gbn"}, STOP),
            "adaptive, steps": ({"kind": "steps"}, STOP),
            "adaptive, GBN, on the data so far alone": ({"kind": "gbn"}, ALONE),
        }
        trials: dict[str, list[Trial]] = {"manual": [], "prbs": [], "gbn": []}
        trials.update({name: [] for name in variants})
        for seed in range(1, args.seeds + 1):
            trials["manual"].append(manual(case, plan, seed))
            trials["prbs"].append(designed("prbs")(case, plan, seed))
            trials["gbn"].append(designed("gbn")(case, plan, seed))
            for name, (signal, stop) in variants.items():
                trials[name].append(await adaptive(case, seed, signal, stop))
        print("\n".join(table(case, trials)) + "\n")


if __name__ == "__main__":
    asyncio.run(main())
