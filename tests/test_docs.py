"""The README and the reference in ``docs/`` stay true to the code: every relative link
resolves (to a file, and to a heading where it names one), every ``stepagent`` command in
a shell block names subcommands and options the CLI has, and every plan in a YAML block
is a valid plan."""

from __future__ import annotations

import contextlib
import io
import re
import shlex
from pathlib import Path

import pytest
import yaml

from agent.cli import main
from agent.plan import parse_plan
from agent.sim import Plant
from agent.sim.plantfile import parse_plant

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.S | re.M)


def _page_id(page: Path) -> str:
    return str(page.relative_to(ROOT))


def _slug(heading: str) -> str:
    """A heading's anchor as GitHub makes it."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    text = FENCE.sub("", page.read_text(encoding="utf-8"))
    return {_slug(m) for m in re.findall(r"^#+ (.*)$", text, re.M)}


def _blocks(page: Path, *languages: str) -> list[str]:
    return [
        body for lang, body in FENCE.findall(page.read_text(encoding="utf-8")) if lang in languages
    ]


def _commands(page: Path) -> list[list[str]]:
    """Each ``stepagent`` command of the page's shell blocks, as its words after the
    program's name (continued lines joined, ``&&`` and ``|`` split, comments dropped)."""
    out: list[list[str]] = []
    for body in _blocks(page, "sh", "bash", "shell"):
        for line in body.replace("\\\n", " ").splitlines():
            for part in re.split(r"&&|\||;", line):
                words = shlex.split(part, comments=True)
                while words and re.fullmatch(r"[A-Z_]+=.*", words[0]):
                    words.pop(0)  # an environment variable for the command
                if words and Path(words[0]).name == "stepagent":
                    out.append(words[1:])
    return out


def test_the_reference_is_split_into_pages_the_readme_links() -> None:
    """The README is the newcomer's page (at most ~250 lines) and links every page of
    ``docs/``."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert readme.count("\n") <= 250
    linked = {Path(m).name for m in LINK.findall(readme)}
    assert {p.name for p in PAGES[1:]} <= linked


@pytest.mark.parametrize("page", PAGES, ids=_page_id)
def test_every_link_resolves(page: Path) -> None:
    """A relative link names a file that exists, and a heading of it where it names one."""
    broken: list[str] = []
    for target in LINK.findall(page.read_text(encoding="utf-8")):
        if re.match(r"[a-z]+:", target):
            continue  # https:, mailto: — not this repository's to check
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            broken.append(f"{target}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            broken.append(f"{target}: no heading #{anchor}")
    assert broken == []


COMMANDS = [(page, words) for page in PAGES for words in _commands(page)]


@pytest.mark.parametrize(
    ("page", "words"),
    COMMANDS,
    ids=[f"{_page_id(p)}: stepagent {' '.join(w)[:60]}" for p, w in COMMANDS],
)
def test_every_command_names_what_the_cli_has(page: Path, words: list[str]) -> None:
    """``stepagent ... --help`` succeeds for the command's subcommands and arguments, and
    each option it gives is one that subcommand's help lists."""
    help_text = io.StringIO()
    with (
        contextlib.redirect_stdout(help_text),
        contextlib.redirect_stderr(help_text),
        pytest.raises(SystemExit) as exit_,
    ):
        main([*words, "--help"])
    assert exit_.value.code == 0, help_text.getvalue()
    options = {w.split("=")[0] for w in words if w.startswith("--")}
    listed = set(re.findall(r"--[\w-]+", help_text.getvalue()))
    assert options <= listed, f"not options of this command: {sorted(options - listed)}"


def test_the_docs_give_commands_to_check() -> None:
    """The command test above has commands to check (a change to the pages' fences that
    hid them all would pass it unseen)."""
    assert len(COMMANDS) >= 8
    assert {w[0] for _, w in COMMANDS} >= {"demo", "serve", "check", "run", "fit", "design"}


@pytest.mark.parametrize("page", PAGES, ids=_page_id)
def test_every_plan_shown_is_a_valid_plan(page: Path) -> None:
    """A YAML block with ``mvs:`` parses as a plan."""
    for body in _blocks(page, "yaml"):
        data = yaml.safe_load(body)
        if isinstance(data, dict) and "mvs" in data:
            parse_plan(data, f"{_page_id(page)} example")


def test_every_routine_shown_runs_on_the_fired_heater() -> None:
    """A YAML block with ``routine:`` in the simulator's page builds on the fired heater
    (its loops, disturbances and paths exist) and acts within a day."""
    shown = [
        data
        for body in _blocks(ROOT / "docs" / "simulator.md", "yaml")
        if isinstance(data := yaml.safe_load(body), dict) and "routine" in data
    ]
    assert shown
    for data in shown:
        heater = yaml.safe_load((ROOT / "config" / "plants" / "fired_heater.yaml").read_text())
        heater.update(data, dt_s=3.0, scan_s=3.0)
        plant = Plant(parse_plant(heater, "docs/simulator.md routine"))
        plant.advance(86_400.0)
        assert plant.routine is not None
        assert plant.routine.log
