"""A minimal DMC built from a ``stepagent export --format dmc`` file, against the same DMC
built from the plant file's true model: the heater's TIC-101 on a +5 °C set-point change.

Run: ``python -m bench.dmc_bench [RUN_DIR ...]`` (without run directories it runs
``stepagent demo`` into a temporary directory first, about a minute; prints a Markdown
table).

The DMC: unconstrained, single loop, 30 s interval, 60 coefficients, prediction horizon 50,
5 moves, move suppression λ; its model the step-response curve read from the ``.mdl``
file (the coefficient lines of the TIC-101.PV/TIC-101.OP curve), its free response
from the past moves and the last measurement (the standard DMC bias). The plant it
controls is the plant file's ``true_models`` entry for the conditions of the demo's runs
(TIC-101.PV against TIC-101.OP with AIC-103 in AUTO: K 1.6 °C/%, θ 267 s, τ 186 s),
simulated exactly at the interval — not the full simulator, whose O2 loop the FOPDT
truth leaves out. Overshoot is the PV's largest excursion past the new set-point as a
percentage of the change; settling time the last time the PV is outside ±2 % of it.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import numpy.typing as npt

from agent.export.dmc import write_dmc
from agent.export.matrix import build_matrix, load_source
from agent.sim import Mode, Plant, load_plant_file

__all__ = ["closed_loop", "heater", "main", "mdl_curve", "true_curve"]

PLANT_FILE = Path(__file__).resolve().parents[1] / "config" / "plants" / "fired_heater.yaml"
CV, MV, SIGNAL = "TIC-101.PV", "TIC-101.OP", "outlet_temp"
SETTLE_S = 3600.0
INTERVAL_S, N, P, M, LAMBDA = 30.0, 60, 50, 5, 4.0
STEP, SPAN = 5.0, 120  # °C; intervals simulated (1 h)


def mdl_curve(path: Path, cv: str, independent: str) -> npt.NDArray[np.float64]:
    """One curve of a ``.mdl`` file, read by its documented layout (docs/export.md)."""
    lines = path.read_text(encoding="utf-8").splitlines()
    at = 2 + int(lines[1])
    ni, nd, nc = (int(v) for v in lines[at : at + 3])
    tags_at = at + 6
    inds = [ln.split()[1] for ln in lines[tags_at : tags_at + ni]]
    deps = [ln.split()[1] for ln in lines[tags_at + ni : tags_at + ni + nd]]
    cursor = tags_at + ni + nd
    per_curve = 1 + -(-nc // 5)  # its head, then five coefficients a line
    cursor += deps.index(cv) * (11 + ni * per_curve) + 11 + inds.index(independent) * per_curve
    values = " ".join(lines[cursor + 1 : cursor + per_curve]).split()
    return np.array([float(v) for v in values])


def heater() -> Plant:
    """The simulated heater settled with TIC-101 in MAN (its OP the MV, FIC-101 in CAS and
    AIC-103 in AUTO, as in the demo's runs)."""
    plant = Plant(load_plant_file(PLANT_FILE))
    plant.set_mode_as_operator("TIC-101", Mode.MAN)
    plant.advance(SETTLE_S)
    return plant


def true_curve() -> npt.NDArray[np.float64]:
    """The simulator's own response to a unit OP step, noise-free, at the interval (a
    +4 % step, per %)."""
    plant = heater()
    op0, y0 = plant.value(f"{MV}"), plant.signal(SIGNAL)
    plant.write(MV, op0 + 4.0)
    out = []
    for _ in range(N):
        plant.advance(INTERVAL_S)
        out.append((plant.signal(SIGNAL) - y0) / 4.0)
    return np.array(out)


def closed_loop(curve: npt.NDArray[np.float64]) -> tuple[float, float]:
    """Overshoot (% of the step) and settling time (min) of the DMC on the simulator."""
    a = np.asarray(curve, dtype=float)
    dyn = np.array([[a[i - j] if i >= j else 0.0 for j in range(M)] for i in range(P)])
    gain = np.linalg.solve(dyn.T @ dyn + LAMBDA * np.eye(M), dyn.T)[0]
    plant = heater()
    op0, y0 = plant.value(MV), plant.signal(SIGNAL)
    du = np.zeros(SPAN)
    y = np.zeros(SPAN)
    for k in range(SPAN):
        y[k] = plant.signal(SIGNAL) - y0  # noise-free: the bench measures the controller
        # Free response: past moves through the model, corrected by the measurement.
        past = np.zeros(P)
        now = 0.0
        for j in range(1, min(k, N) + 1):
            mv = du[k - j]
            now += mv * a[min(j, N) - 1]
            past += mv * a[np.minimum(np.arange(1, P + 1) + j, N) - 1]
        du[k] = gain @ (STEP - (past + y[k] - now))
        plant.write(MV, op0 + float(np.sum(du[: k + 1])))
        plant.advance(INTERVAL_S)
    overshoot = 100.0 * max(0.0, (y.max() - STEP) / STEP)
    outside = np.nonzero(np.abs(y - STEP) > 0.02 * STEP)[0]
    settle = (outside[-1] + 1) * INTERVAL_S / 60.0 if outside.size else 0.0
    return overshoot, float(settle)


def main() -> None:
    """Print the table: the exported model's DMC against the true model's."""
    with tempfile.TemporaryDirectory() as tmp:
        runs = [Path(p) for p in sys.argv[1:]]
        if not runs:
            demo = Path(tmp) / "demo"
            cmd = [sys.executable, "-m", "agent.cli", "demo", "--out", str(demo)]
            subprocess.run(cmd, check=True, capture_output=True)
            runs = sorted(p for p in demo.iterdir() if (p / "models.json").is_file())
        sources = [load_source(p) for p in runs]
        curves = {"the simulator's own step response": true_curve()}
        for label, chosen in [
            *((s.name, [s]) for s in sources),
            ("all (newest per pair)", sources),
        ]:
            if len(sources) == 1 and len(chosen) > 1:
                continue
            mdl = write_dmc(
                Path(tmp) / "heater.mdl",
                build_matrix(chosen, INTERVAL_S, N),
                [s.name for s in chosen],
            )
            curves[f"exported .mdl: {Path(label).name}"] = mdl_curve(mdl, CV, MV)
        print(f"| DMC model ({INTERVAL_S:g} s, N {N}, P {P}, M {M}, λ {LAMBDA:g}) "
              "| overshoot | settling (±2 %) |")  # fmt: skip
        print("| --- | ---: | ---: |")
        for name, curve in curves.items():
            over, settle = closed_loop(curve)
            print(f"| {name} | {over:.2f} % | {settle:.1f} min |")


if __name__ == "__main__":
    main()
