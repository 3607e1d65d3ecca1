"""The plans a service instance offers: the files of ``config/plans`` (a plan's id is its
file stem), read afresh each time, pointed at this instance's DCS.

One instance tests one DCS. With ``STEPAGENT_DCS_ENDPOINT`` set, the plans naming that
endpoint are offered as written; unset, the service serves the simulated heater itself
and every plan is pointed at it (None security on loopback, as the demo does) under one
stable name, :func:`embedded_endpoint` of the instance, not the simulation's random
port: what an
approval signs is the plan file, its limits and the DCS the service is configured for,
so a restart (a new port) voids no approval, and a run's leases and pending returns name
the same plant before and after it. The service's clients of the embedded simulation
connect to wherever it listens now, whatever the plan names.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import quote

from agent.errors import ConfigError
from agent.plan import Plan, load_plan
from agent.run.kernel.approval import file_sha256

__all__ = ["PlanBook", "PlanEntry", "UnknownPlanError", "embedded_endpoint", "titled"]


def embedded_endpoint(instance: str) -> str:
    """The endpoint a plan names when service ``instance`` serves its own simulation: a
    name, not an address (the simulation listens on a random loopback port, new at every
    start), and the instance's own (each instance simulates a plant of its own: two never
    share a lease)."""
    return f"opc.tcp://embedded-simulation/{quote(instance, safe='')}/stepagent/sim"


class UnknownPlanError(KeyError):
    """No plan of that id is offered here.

    Parameters
    ----------
    plan_id
        The id asked for.
    hint
        What was meant, when ``plan_id`` is a plan's title (``""`` otherwise).
    """

    def __init__(self, plan_id: str, hint: str = "") -> None:
        super().__init__(plan_id)
        self.plan_id = plan_id
        self.message = f"no plan {plan_id!r} here" + (f": {hint}" if hint else "")


@dataclass(frozen=True)
class PlanEntry:
    """One plan file.

    Attributes
    ----------
    id
        The file stem (``heater_tic101_open_loop``).
    path
        The file.
    plan
        The validated plan, pointed at this instance's DCS (``None`` when invalid).
    file_sha256
        SHA-256 of the file's bytes (what an approval binds).
    error
        Why the file is not a valid plan, in one line.
    """

    id: str
    path: Path
    plan: Plan | None
    file_sha256: str
    error: str = ""

    def valid(self) -> Plan:
        """The plan.

        Raises
        ------
        ConfigError
            When the file is not a valid plan (its one-line reason).
        """
        if self.plan is None:
            raise ConfigError(str(self.path), "", self.id, self.error or "not a valid plan")
        return self.plan


class PlanBook:
    """The plan files of one directory, pointed at one DCS.

    Parameters
    ----------
    directory
        ``config/plans``.
    embedded
        When the service serves its own simulation, the name every plan is pointed at
        (:func:`embedded_endpoint`); else ``None``.
    endpoint
        The configured DCS endpoint (plans naming another are not offered).
    """

    def __init__(self, directory: Path, *, embedded: str | None, endpoint: str | None) -> None:
        self.directory = directory
        self.embedded = embedded
        self.endpoint = endpoint

    def _pointed(self, plan: Plan) -> Plan:
        if self.embedded is None:
            return plan
        server = plan.server.model_copy(
            update={
                "endpoint": self.embedded,
                "policy": "None",
                "mode": "None",
                "username": None,
            }
        )
        return plan.model_copy(update={"server": server})

    def _entry(self, path: Path) -> PlanEntry:
        sha = file_sha256(path)
        try:
            plan = self._pointed(load_plan(path))
        except ConfigError as exc:
            return PlanEntry(path.stem, path, None, sha, str(exc))
        return PlanEntry(path.stem, path, plan, sha)

    def all(self) -> list[PlanEntry]:
        """Every plan file offered here, by id."""
        out = []
        for path in sorted(self.directory.glob("*.yaml")):
            entry = self._entry(path)
            if self._elsewhere(entry):
                continue  # another instance's DCS
            out.append(entry)
        return out

    def _elsewhere(self, entry: PlanEntry) -> bool:
        """The plan names another DCS than this instance's."""
        if self.embedded is not None or self.endpoint is None or entry.plan is None:
            return False
        return entry.plan.server.endpoint != self.endpoint

    def get(self, plan_id: str) -> PlanEntry:
        """The plan of that id.

        Raises
        ------
        UnknownPlanError
            When there is none here.
        """
        entries = self.all()
        for entry in entries:
            if entry.id == plan_id:
                return entry
        titled = [e.id for e in entries if e.plan is not None and e.plan.name == plan_id]
        hint = f"a plan goes by its id, {titled[0]!r} for {plan_id!r}" if titled else ""
        raise UnknownPlanError(plan_id, hint)

    def titles(self) -> dict[str, str]:
        """Each valid plan's title (its ``name``) by its id."""
        return {e.id: e.plan.name for e in self.all() if e.plan is not None}

    def for_plan(self, plan: Plan) -> Plan:
        """A plan from a run directory, pointed at this DCS as the book's plans are."""
        return self._pointed(plan)


def titled(
    entries: list[dict[str, Any]], titles: Mapping[str, str], key: str = "plan"
) -> list[dict[str, Any]]:
    """``entries`` (runs, schedules, models) each with ``plan_title``: the title of the
    plan its ``key`` names (``None`` for a plan no longer offered here)."""
    return [{**e, "plan_title": titles.get(str(e.get(key)))} for e in entries]
