"""The layers of ../shared/DESIGN.md, read from the code: every module's imports (ast), module
level and function level alike, against one table of allowed arrows.

The table below is the picture a reader checks against the design's block diagram: a floor
may import itself and the floors it lists, nothing else. Function-level imports count as
arrows (an import inside a function does not hide one), and each must say on its line, or
the line above, why it is not at the top of its module (a heavy or optional dependency).
"""

from __future__ import annotations

import ast
from collections import defaultdict
from functools import cache
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("companiond", "hal", "sim_bridge")

#: floor -> the module prefixes that make it up (the longest prefix wins)
FLOORS: dict[str, tuple[str, ...]] = {
    "core": ("companiond.core",),
    "model": ("companiond.model",),
    "hal": ("hal",),
    "estimation": ("companiond.estimation",),
    "guidance": ("companiond.guidance",),
    "control": ("companiond.control",),
    "stack": ("companiond.stack",),
    "identify": ("companiond.identify",),
    "diagnose": ("companiond.diagnose",),
    "monitor": ("companiond.monitor",),
    "sim_bridge": ("sim_bridge",),
    "daemon": ("companiond.daemon", "companiond.bus", "companiond.safety", "companiond.config",
               "companiond.notify"),
    "commands": ("companiond.commands", "companiond.cli", "companiond.demo",
                 "companiond.ground", "companiond.demo_fleet", "companiond.__main__"),
    # fleet diagnosis: diagnose's public entry point over many recordings, and the report
    "fleet": ("companiond.fleet",),
    "package": ("companiond",),  # companiond/__init__.py: the version and the BLAS setting
}

#: floor -> the floors it may import (besides itself). Read top to bottom it is the block
#: diagram upside down: the shared vocabulary at the bottom, the command line at the top.
ALLOWED: dict[str, frozenset[str]] = {
    "package": frozenset(),
    "core": frozenset(),
    "model": frozenset({"core"}),
    "hal": frozenset({"core"}),
    "estimation": frozenset({"model", "core"}),
    "guidance": frozenset({"model", "core"}),
    "control": frozenset({"model", "core"}),
    "stack": frozenset({"estimation", "guidance", "control", "model", "core"}),
    "identify": frozenset({"model", "core"}),
    "monitor": frozenset({"identify", "model", "core"}),
    "diagnose": frozenset({"identify", "model", "hal", "core"}),
    "sim_bridge": frozenset({"model", "hal", "core"}),
    "fleet": frozenset({"diagnose", "identify", "model", "hal", "core", "package"}),
    # DESIGN.md: "daemon, bus -> stack, monitor, hal, leaf": the pure core through the stack
    "daemon": frozenset({"stack", "monitor", "hal", "core", "package"}),
    "commands": frozenset(FLOORS),
}


def floor_of(module: str) -> str:
    best = max(((prefix, floor) for floor, prefixes in FLOORS.items() for prefix in prefixes
                if module == prefix or module.startswith(prefix + ".")),
               key=lambda pf: len(pf[0]), default=None)
    if best is None:
        raise KeyError(f"{module}: in no floor of the table")
    return best[1]


@cache
def modules() -> dict[str, Path]:
    out = {}
    for package in PACKAGES:
        for path in sorted((REPO / package).rglob("*.py")):
            parts = list(path.relative_to(REPO).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


def _resolve(module: str, node: ast.ImportFrom | ast.Import) -> list[str]:
    """The project modules an import statement names."""
    known = modules()
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        base = node.module or ""
        if node.level:
            package = module.split(".")
            if modules()[module].name != "__init__.py":
                package = package[:-1]
            package = package[:len(package) - (node.level - 1)]
            base = ".".join(package + ([node.module] if node.module else []))
        submodules = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in known]
        # `from package import submodule` is an arrow to the submodule; a name defined in
        # the module itself is an arrow to the module
        names = submodules if len(submodules) == len(node.names) else [base, *submodules]
    out = []
    for name in names:
        while name and name not in known:  # `import a.b.c` names a, a.b and a.b.c
            name = name.rpartition(".")[0]
        if name and name.split(".")[0] in PACKAGES:
            out.append(name)
    return out


@cache
def imports() -> list[tuple[str, str, int, bool]]:
    """``(importer, imported, line, inside a function)`` for every project import."""
    out = []
    for module, path in modules().items():
        tree = ast.parse(path.read_text(), str(path))
        in_function = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                in_function |= {id(n) for n in ast.walk(node)}
        for node in ast.walk(tree):
            if isinstance(node, ast.Import | ast.ImportFrom):
                for target in _resolve(module, node):
                    if target != module:
                        out.append((module, target, node.lineno, id(node) in in_function))
    return out


def forbidden_arrows() -> list[str]:
    bad = []
    for importer, imported, line, _ in imports():
        a, b = floor_of(importer), floor_of(imported)
        if a != b and b not in ALLOWED[a]:
            bad.append(f"{modules()[importer].relative_to(REPO)}:{line}: {importer} ({a}) "
                       f"imports {imported} ({b})")
    return bad


def cycles() -> list[list[str]]:
    """The module-level import cycles (Tarjan's strongly connected components)."""
    graph = defaultdict(set)
    for importer, imported, _, _ in imports():
        graph[importer].add(imported)
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(modules()):
        if v not in index:
            visit(v)
    return found


def test_every_module_is_in_a_floor():
    for module in modules():
        floor_of(module)


def test_no_import_crosses_the_floors():
    bad = forbidden_arrows()
    assert not bad, "arrows the design does not draw:\n" + "\n".join(bad)


def test_no_import_cycles():
    found = cycles()
    assert not found, "import cycles:\n" + "\n".join(" <-> ".join(c) for c in found)


def test_estimation_guidance_and_control_import_no_io():
    """The functional core (STYLE.md rule 1): no asyncio, MAVLink, zenoh or files' formats."""
    io = ("asyncio", "pymavlink", "zenoh", "serial", "socket")
    for module, path in modules().items():
        if floor_of(module) not in ("core", "model", "estimation", "guidance", "control",
                                    "stack"):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import | ast.ImportFrom):
                names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                         else [node.module or ""])
                for name in names:
                    assert name.split(".")[0] not in io, f"{module} imports {name}"


def _in_import_block(line: str) -> bool:
    """A line of a block of imports: an import, a name inside its parentheses, or the blank
    line isort puts between the standard library and the project."""
    text = line.strip()
    return (not text or text.startswith(("from ", "import ")) or text == ")"
            or text.rstrip(",").isidentifier())


def test_function_level_imports_say_why():
    """An import inside a function is there for start-up or memory (a heavy or optional
    dependency) and says so in a comment on its line or in the two lines above its block."""
    unexplained = []
    for path in modules().values():
        lines = path.read_text().splitlines()
        tree = ast.parse("\n".join(lines))
        for func in ast.walk(tree):
            if not isinstance(func, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            for node in ast.walk(func):
                if isinstance(node, ast.Import | ast.ImportFrom):
                    block = range(node.lineno - 1, node.end_lineno)
                    first = node.lineno - 1  # the reason may head a block of imports
                    while first > 0 and _in_import_block(lines[first - 1]):
                        first -= 1
                    above = lines[max(first - 2, 0):first]  # a comment heading the block
                    if not any("#" in lines[i] for i in block) and not (
                            any("#" in line for line in above)
                            or any("#" in lines[i] for i in range(first, node.lineno - 1))):
                        unexplained.append(f"{path.relative_to(REPO)}:{node.lineno}: "
                                           f"{lines[node.lineno - 1].strip()}")
    assert not unexplained, "function-level imports without a reason:\n" + "\n".join(
        sorted(set(unexplained)))


# --- the test itself can fail: an arrow added by hand is caught -------------------------------


@pytest.mark.parametrize(("importer", "imported", "expected"), [
    ("hal.links", "companiond.control.gains", "hal.links (hal) imports companiond.control"),
    ("companiond.model.dynamics", "companiond.cli", "(model) imports companiond.cli"),
    ("companiond.daemon.daemon", "sim_bridge.bridge", "(daemon) imports sim_bridge.bridge"),
    ("companiond.estimation.ekf", "hal.codec", "(estimation) imports hal.codec"),
    ("companiond.daemon.daemon", "companiond.guidance.mission",
     "(daemon) imports companiond.guidance.mission"),
])
def test_a_forbidden_arrow_is_reported(monkeypatch, importer, imported, expected):
    extra = (importer, imported, 1, False)
    real = imports()
    monkeypatch.setitem(globals(), "imports", lambda: [*real, extra])
    assert any(expected in line for line in forbidden_arrows())


def test_a_cycle_is_reported(monkeypatch):
    real = imports()
    # the model importing the leaf is fine; the leaf importing the model back closes a cycle
    extra = ("companiond.core.frames", "companiond.model.dynamics", 1, True)
    monkeypatch.setitem(globals(), "imports", lambda: [*real, extra])
    found = cycles()
    assert any({"companiond.core.frames", "companiond.model.dynamics"} <= set(c) for c in found)
