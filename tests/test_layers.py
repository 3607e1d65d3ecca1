"""The design's layering, enforced by walking the package (as python-control's
kwargs_test walks its own): nothing imports upward, asyncua only at the two edges, the
pure numerics free of event loops and settings, the write gateway reached only from the
safety kernel's guard."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

AGENT = Path(__file__).resolve().parents[1] / "agent"

# Room -> rooms of agent it must not import (directly, anywhere in it). A room is a
# top-level package, or one of the run's own rooms, bottom to top: the record (what a run
# writes down), the safety kernel (what a write or a return passes through), the fits
# (models from a run's records), and the run itself on top (the runner, its parts, the
# recovery), which the service and the command drive.
IN_RUN = ("record", "kernel", "fits")
RUN_ROOMS = {"run/record", "run/kernel", "run/fits", "run"}
BELOW_THE_RUN = RUN_ROOMS | {"history"}
FORBIDDEN: dict[str, set[str]] = {
    "identify": {"signals", "plan", "checks", "dcs", "sim", "export", "service", "cli"}
    | BELOW_THE_RUN,
    "signals": {"checks", "dcs", "sim", "export", "service", "cli"} | BELOW_THE_RUN,
    "sim": {"checks", "dcs", "export", "service", "cli"} | BELOW_THE_RUN,
    "dcs": {"checks", "sim", "export", "service", "cli", "demo"} | BELOW_THE_RUN,
    "checks": {"sim", "export", "service", "cli"} | BELOW_THE_RUN,
    "export": {"checks", "dcs", "sim", "service", "cli"} | BELOW_THE_RUN,
    # the records pipeline: below the checks and the run, which both take its records
    "records": {"checks", "sim", "export", "service", "cli", "demo"} | BELOW_THE_RUN,
    # the plan: what the operator approves, below everything that acts on it
    "plan": {"sim", "checks", "export", "records", "service", "cli", "demo"} | BELOW_THE_RUN,
    # the record decides nothing and fits nothing: the kernel writes it, the fits read it
    "run/record": {"sim", "checks", "export", "records", "service", "cli", "demo", "history"}
    | (RUN_ROOMS - {"run/record"}),
    # the kernel: below the fits and the runner, and never the simulation
    "run/kernel": {"sim", "checks", "export", "records", "service", "cli", "demo", "history"}
    | {"run/fits", "run"},
    "run/fits": {"sim", "service", "cli", "demo", "history", "run"},
    "run": {"sim", "service", "cli", "demo", "history"},
    # models from the historian: they read, never write (no kernel, no runner)
    "history": {"sim", "service", "cli", "demo", "run/kernel", "run"},
}
PURE = {"identify", "signals"}  # no event loop, no OPC UA, no scheduler, no settings
PURE_FORBIDDEN = {"asyncua", "apscheduler", "agent.settings"}
ASYNCUA_ALLOWED = {"dcs", "sim"}


def _imports(path: Path) -> list[str]:
    out: list[str] = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append(node.module)
    return out


def _room(parts: tuple[str, ...]) -> str:
    """The room of a module, from its path in ``agent`` (a package's parts, then the
    module's name): a top-level package or module, or one of the run's own rooms."""
    if len(parts) > 2 and parts[0] == "run" and parts[1] in IN_RUN:
        return f"run/{parts[1]}"
    return parts[0]


def _package(path: Path) -> str:
    rel = path.relative_to(AGENT).with_suffix("")
    return _room(rel.parts)


MODULES = sorted(AGENT.rglob("*.py"))


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(AGENT)))
def test_no_module_imports_upward(path: Path) -> None:
    """A module imports no package above its own in the design's layering."""
    pkg = _package(path)
    banned = FORBIDDEN.get(pkg, set())
    wrong = [
        m
        for m in _imports(path)
        if m.startswith("agent.") and _room((*m.split(".")[1:], "")) in banned
    ]
    assert wrong == [], f"{path.relative_to(AGENT)} ({pkg}) imports {wrong}"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(AGENT)))
def test_asyncua_only_at_the_edges_and_the_numerics_pure(path: Path) -> None:
    """asyncua is imported only in dcs (client) and sim (server); identify and signals
    import no asyncua, apscheduler or settings."""
    pkg = _package(path)
    imports = _imports(path)
    if pkg not in ASYNCUA_ALLOWED:
        assert not [m for m in imports if m.split(".")[0] == "asyncua"], path
    if pkg in PURE:
        bad = [m for m in imports if any(m == f or m.startswith(f + ".") for f in PURE_FORBIDDEN)]
        assert bad == [], f"{path.relative_to(AGENT)} imports {bad}"


def _is_docstring_only(tree: ast.Module) -> bool:
    return all(isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant) for n in tree.body)


#: Modules walked for their surface: every one but a package's ``__main__`` (running it
#: runs the command) and the migrations (the schema as released).
SURFACE = [p for p in MODULES if p.name != "__main__.py" and "migrations" not in p.parts]


@pytest.mark.parametrize("path", SURFACE, ids=lambda p: str(p.relative_to(AGENT)))
def test_each_module_opens_with_its_job_and_says_what_it_offers(path: Path) -> None:
    """As python-control's meta-tests walk their package: every module has a docstring
    (its one job), declares ``__all__`` unless it is a package's docstring alone, and
    every name in ``__all__`` exists — a name moved to another module and not
    re-exported fails here, not in a user's import."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    assert ast.get_docstring(tree), f"{path.relative_to(AGENT)} has no docstring"
    rel = path.relative_to(AGENT.parent).with_suffix("")
    name = ".".join(rel.parts[:-1] if rel.parts[-1] == "__init__" else rel.parts)
    module = importlib.import_module(name)
    if not _is_docstring_only(tree):
        assert hasattr(module, "__all__"), f"{name} declares no __all__"
    missing = [n for n in getattr(module, "__all__", ()) if not hasattr(module, n)]
    assert missing == [], f"{name}.__all__ names what it does not have: {missing}"


def test_only_the_safety_kernel_reaches_the_write_gateway() -> None:
    """The write gateway is imported by the safety kernel alone, in the one module that
    builds it (``run/kernel/plant.py``'s :func:`plant_guard`, so the runner and recovery never
    hold one), and only the guard calls a gateway's write."""
    users = {
        str(p.relative_to(AGENT))
        for p in MODULES
        if any(m.startswith("agent.dcs.gateway") for m in _imports(p))
    }
    assert users == {"run/kernel/plant.py"}, users
    for path in MODULES:
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Attribute)
                and node.func.attr == "write"
                and isinstance(node.func.value, ast.Attribute | ast.Name)
                and getattr(node.func.value, "attr", getattr(node.func.value, "id", ""))
                in {"_gw", "gw", "gateway"}
            ):
                assert path.relative_to(AGENT) == Path("run/kernel/guard.py"), path


def test_the_command_is_the_top_and_each_subcommand_its_own_module() -> None:
    """No module outside ``agent/cli/`` imports the command, and the command's modules
    import one another only for what they share: the argument helpers, and the
    approval's prompt and signature (``run --approve-as``)."""
    outside = [
        str(p.relative_to(AGENT))
        for p in MODULES
        if _package(p) != "cli" and any(m.split(".")[:2] == ["agent", "cli"] for m in _imports(p))
    ]
    assert outside == []
    shared = {"agent.cli.arguments", "agent.cli.approve"}
    for path in sorted((AGENT / "cli").glob("*.py")):
        if path.stem in {"__init__", "__main__"}:
            continue
        siblings = {m for m in _imports(path) if m.startswith("agent.cli")}
        assert siblings <= shared - {f"agent.cli.{path.stem}"}, (path.name, siblings)


def test_no_module_decides_on_a_tasks_cancel_count() -> None:
    """No ``Task.cancelling()`` in the agent: Python 3.11's TaskGroup leaves the count
    raised after a child fails while the group exits (cpython#116720), so a decision on
    it (skip a flush, turn a timeout into a cancel) goes wrong after every STOP."""
    callers = [
        f"{p.relative_to(AGENT)}:{node.lineno}"
        for p in MODULES
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8")))
        if isinstance(node, ast.Call)
        and isinstance(node.func, ast.Attribute)
        and node.func.attr in {"cancelling", "uncancel"}
    ]
    assert callers == []


def _module_name(path: Path, root: Path) -> str:
    rel = path.relative_to(root.parent).with_suffix("")
    parts = rel.parts[:-1] if rel.parts[-1] == "__init__" else rel.parts
    return ".".join(parts)


def _module_level_imports(tree: ast.Module, known: set[str]) -> set[str]:
    """The modules of ``known`` a module imports at its top level: its own statements and
    those nested in ``if`` (``if TYPE_CHECKING`` included: a circle of annotations is a
    circle of the design), ``try`` and ``with`` blocks, not in functions or classes.
    ``from agent.x import y`` is an import of ``agent.x.y`` when that is a module, else
    of ``agent.x``; a package's ``__init__`` is not counted as imported by its
    submodules' imports."""
    out: set[str] = set()
    stack: list[ast.stmt] = list(tree.body)
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If | ast.With):
            stack += [*node.body, *getattr(node, "orelse", [])]
        elif isinstance(node, ast.Try):
            stack += [*node.body, *node.orelse, *node.finalbody]
            for handler in node.handlers:
                stack += handler.body
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name in known}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for alias in node.names:
                full = f"{node.module}.{alias.name}"
                if full in known:
                    out.add(full)
                elif node.module in known:
                    out.add(node.module)
    return out


def import_cycles(root: Path) -> list[list[str]]:
    """The import circles among the modules of the package at ``root``: each strongly
    connected set of more than one module (or a module importing itself) in the graph
    of :func:`_module_level_imports`, by Tarjan's algorithm."""
    names = {_module_name(p, root): p for p in sorted(root.rglob("*.py"))}
    graph = {
        m: sorted(_module_level_imports(ast.parse(p.read_text(encoding="utf-8")), set(names)))
        for m, p in names.items()
    }
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            part: list[str] = []
            while not part or part[-1] != v:
                part.append(stack.pop())
                on_stack.discard(part[-1])
            if len(part) > 1 or v in graph[v]:
                cycles.append(sorted(part))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    return sorted(cycles)


def test_no_import_circle_between_the_agents_modules() -> None:
    """No module of agent imports, through others, itself (module level and ``if
    TYPE_CHECKING`` imports; the scheduler reaches the service through a protocol)."""
    assert import_cycles(AGENT) == []


def test_the_circle_finder_finds_a_circle(tmp_path: Path) -> None:
    """The finder sees a circle through a ``TYPE_CHECKING`` import, and none in a chain."""
    pkg = tmp_path / "agent" / "p"
    pkg.mkdir(parents=True)
    (tmp_path / "agent" / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("from agent.p.a import A\n")
    (pkg / "a.py").write_text("from agent.p import b\nA = 1\n")
    (pkg / "b.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from agent.p.c import C\n"
    )
    (pkg / "c.py").write_text("def f() -> None:\n    from agent.p.a import A\n")
    assert import_cycles(tmp_path / "agent") == []  # c imports a inside a function only
    (pkg / "c.py").write_text("import agent.p.a\n")
    assert import_cycles(tmp_path / "agent") == [["agent.p.a", "agent.p.b", "agent.p.c"]]


MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 80
#: Modules over MAX_MODULE_LINES, each with its reason.
LONG_MODULES: dict[str, str] = {}
#: Functions over MAX_FUNCTION_LINES without a ``# long:`` reason at their top (in files
#: not for this change to edit, or not yet split), each with its reason.
LONG_FUNCTIONS: dict[str, str] = {
    "service/migrations/versions/0001_initial.py::upgrade": (
        "a migration is the schema as released: never edited, never split"
    ),
    "sim/plant.py::Plant._tag_infos": "the simulated plant's tag table, a TagInfo a line",
}


def _function_sizes(path: Path) -> list[tuple[str, int, bool]]:
    """Each function's qualified name (``Class.method``, ``outer.inner``), its length
    from ``def`` to its last line less its docstring, and whether a ``# long:`` comment
    between its signature and its first statement gives a reason."""
    lines = path.read_text(encoding="utf-8").splitlines()
    out: list[tuple[str, int, bool]] = []

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                name = prefix + child.name
                if not isinstance(child, ast.ClassDef):
                    body = child.body
                    first = body[0]
                    has_doc = isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant)
                    doc = (first.end_lineno or first.lineno) - first.lineno + 1 if has_doc else 0
                    start = body[1].lineno if has_doc and len(body) > 1 else first.lineno
                    size = (child.end_lineno or child.lineno) - child.lineno + 1 - doc
                    head = lines[child.lineno - 1 : start - 1]
                    reason = any(line.strip().startswith("# long: ") for line in head)
                    out.append((name, size, reason))
                visit(child, name + ".")
            else:
                visit(child, prefix)

    visit(ast.parse("\n".join(lines)), "")
    return out


def test_no_module_over_600_lines_and_no_function_over_80_without_a_reason() -> None:
    """No module of agent is over 600 lines and no function over 80 (its docstring not
    counted), except a function that says why at its top (``# long: ...``) and the ones
    listed above with theirs; a listed one no longer over its limit leaves the list."""
    long_modules = {
        str(p.relative_to(AGENT))
        for p in MODULES
        if len(p.read_text(encoding="utf-8").splitlines()) > MAX_MODULE_LINES
    }
    assert long_modules - set(LONG_MODULES) == set(), "over 600 lines, no reason listed"
    assert set(LONG_MODULES) - long_modules == set(), "listed, but no longer over 600 lines"
    long_functions = {
        f"{p.relative_to(AGENT)}::{name}": reason
        for p in MODULES
        for name, size, reason in _function_sizes(p)
        if size > MAX_FUNCTION_LINES
    }
    unexplained = {k for k, said in long_functions.items() if not said}
    assert unexplained - set(LONG_FUNCTIONS) == set(), "over 80 lines, no reason given"
    assert set(LONG_FUNCTIONS) - unexplained == set(), "listed, but not over 80 lines unexplained"


def test_the_size_rule_counts_what_it_says(tmp_path: Path) -> None:
    """A function's length is from ``def`` to its last line less its docstring, a method's
    name is ``Class.method``, and only a ``# long:`` comment at its top is a reason."""
    lines = [f"x{i} = {i}" for i in range(79)]
    body, method_body = ("\n".join(" " * n + line for line in lines) for n in (4, 8))
    path = tmp_path / "m.py"
    path.write_text(
        f'def short():\n    """Doc.\n\n    More."""\n{body}\n\n\n'
        f"class C:\n    def long(self):\n        # long: a reason\n{method_body}\n"
        f"        y = 1\n\n    def bare(self):\n{method_body}\n        y = 1\n"
    )
    sizes = _function_sizes(path)
    assert sizes == [("short", 80, False), ("C.long", 82, True), ("C.bare", 81, False)]
