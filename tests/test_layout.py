"""The house rules of the package's imports, read from the source with ``ast``.

The packages are floors, each importing only the floors below it (the data flow
scenario → engine → store → analysis, with the model and the numerics underneath and the
studies, which drive the engine, on top)::

    cli, api    the command line and the Python API
    studies     compare, sensitivity (Sobol'), dgsm, worst_case, rare, converge, margins, cases
    analysis    stats, report, check, worlds          — reads the store, never the engine/model
    engine      sampling, campaign, cache, cluster
    store       io, results
    scenario    config
    model       types, vehicle, aero, dynamics, …, simulate
    numerics    tree, trig, integrate, metrics, columns

Checked: no circle among module-level imports; no import (module level or inside a function)
from a floor to a higher one; the analysis imports neither the engine, the model nor the
studies, anywhere; the store, the analysis, the schema, the parameter types and the command
line stay JAX-free at import; the tests mirror the packages; the rare-event package's modules
follow the import order its docstring gives and stay under ``RARE_MAX_LINES`` lines each.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "marv_jax"
FLOORS = {"numerics": 0, "model": 1, "scenario": 2, "store": 3, "engine": 4, "analysis": 5,
          "studies": 6, "cli": 7, "api": 7}
# Modules that must not reach JAX through their module-level imports (a command that only
# validates, reads or reports answers without starting JAX).
JAX_FREE_PACKAGES = {"scenario", "store", "analysis"}
JAX_FREE_MODULES = {"numerics.tree", "numerics.columns", "model.types", "engine.cache", "cli",
                    "api", "studies.rare"}  # rare: marv rare checks its arguments before JAX starts
NOT_FOR_ANALYSIS = {"engine", "model", "studies"}


def _name(path: Path) -> str:
    """'engine.campaign' for marv_jax/engine/campaign.py, 'cli' for marv_jax/cli.py."""
    parts = path.relative_to(PKG).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts) or "__init__"


MODULES = {_name(p): p for p in PKG.rglob("*.py")}


def _floor(mod: str) -> int | None:
    return FLOORS.get(mod.split(".")[0])


def _imports(path: Path, module_level: bool) -> set[str]:
    """What ``path`` imports: 'jax' for any JAX import, the package's modules by their names."""
    tree = ast.parse(path.read_text())
    nodes = tree.body if module_level else list(ast.walk(tree))
    out = set()
    for node in nodes:
        if isinstance(node, ast.If):  # e.g. ``if TYPE_CHECKING:`` blocks are not run
            continue
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            if name == "jax" or name.startswith(("jax.", "jaxlib")):
                out.add("jax")
            elif name.startswith("marv_jax."):
                mod = name.removeprefix("marv_jax.")
                if mod in MODULES:
                    out.add(mod)
    return out


def _graph(module_level: bool) -> dict[str, set[str]]:
    return {m: _imports(p, module_level) - {m} for m, p in MODULES.items()}


def test_every_module_lives_on_a_floor():
    loose = sorted(m for m in MODULES if m != "__init__" and _floor(m) is None)
    assert not loose, f"modules outside the packages: {loose}"


def test_no_import_circles():
    graph = _graph(module_level=True)
    state: dict[str, int] = {}

    def visit(node, stack):
        state[node] = 1
        for nxt in sorted(graph.get(node, ()) - {"jax"}):
            if state.get(nxt) == 1:
                raise AssertionError("import circle: " + " → ".join(stack + [node, nxt]))
            if nxt not in state:
                visit(nxt, stack + [node])
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node, [])


def test_no_upward_imports():
    upward = sorted((m, d) for m, deps in _graph(module_level=False).items()
                    for d in deps - {"jax"}
                    if _floor(m) is not None and _floor(d) is not None and _floor(d) > _floor(m))
    assert not upward, f"imports from a floor to a higher one: {upward}"


def test_analysis_reads_only_the_store():
    for mod, deps in _graph(module_level=False).items():
        if mod.startswith("analysis"):
            bad = sorted(d for d in deps if d.split(".")[0] in NOT_FOR_ANALYSIS)
            assert not bad, f"{mod} imports {bad}: the analysis reads the store only"


def test_jax_free_modules_stay_jax_free():
    graph = _graph(module_level=True)

    def reaches_jax(mod, seen=()):
        deps = graph.get(mod, set())
        if "jax" in deps:
            return [mod, "jax"]
        for dep in sorted(deps - {"jax"}):
            if dep not in seen:
                path = reaches_jax(dep, seen + (mod,))
                if path:
                    return [mod] + path
        return None

    free = {m for m in MODULES if m.split(".")[0] in JAX_FREE_PACKAGES} | JAX_FREE_MODULES
    for mod in sorted(free):
        path = reaches_jax(mod)
        assert path is None, "imports JAX at module level: " + " → ".join(path)


def test_the_tests_mirror_the_packages():
    """Every test folder is a package's name; every package with code has its tests folder."""
    folders = {p.name for p in (ROOT / "tests").iterdir()
               if p.is_dir() and not p.name.startswith((".", "_"))}
    packages = {p.name for p in PKG.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert folders <= packages, f"test folders that are no package: {folders - packages}"
    untested = sorted(packages - folders)
    assert not untested, f"packages without a tests folder: {untested}"


def test_the_package_exports_resolve():
    """Every name of ``marv_jax.__all__`` (imported lazily from its home) exists there."""
    import marv_jax

    for name in marv_jax.__all__:
        assert getattr(marv_jax, name) is not None, name


def test_the_source_explains_rather_than_narrates():
    """Comments and docstrings say what the code is, not which issue brought it: no 'issue N'
    in the package (the history is in git, CHANGELOG.md and docs/findings.md)."""
    import re

    hits = [f"{p.relative_to(ROOT)}:{i}" for p in sorted(PKG.rglob("*.py"))
            for i, line in enumerate(p.read_text().splitlines(), 1)
            if re.search(r"\bissues? \d+", line, re.IGNORECASE)]
    assert not hits, f"issue numbers in the source: {hits}"


RARE = PKG / "studies" / "rare"
RARE_MAX_LINES = 500  # one concept a module


def _rare_order() -> list[str]:
    """The modules of ``studies/rare/`` in the import order its ``__init__`` docstring lists
    (the indented block after "in import order"; a line's first word is the module)."""
    doc = ast.get_docstring(ast.parse((RARE / "__init__.py").read_text()))
    block = doc.split("in import order", 1)[1].split("::", 1)[1].strip("\n").split("\n\n")[0]
    return [line.split()[0] for line in block.splitlines() if line.strip()]


def test_rare_modules_are_small():
    long = {p.name: n for p in sorted(RARE.glob("*.py"))
            if (n := len(p.read_text().splitlines())) > RARE_MAX_LINES}
    assert not long, f"studies/rare/ modules over {RARE_MAX_LINES} lines: {long}"


def test_rare_follows_its_import_order():
    """Every module of ``studies/rare/`` is in the docstring's order once, and imports (at
    module level or inside a function) only the modules above it, never the package itself: so
    there is no circle inside the package, whatever the ``__init__`` imports first."""
    order = _rare_order()
    found = sorted(p.stem for p in RARE.glob("*.py") if p.stem != "__init__")
    assert sorted(order) == found, (order, found)
    graph = _graph(module_level=False)
    for i, mod in enumerate(order):
        inside = {d.removeprefix("studies.rare.") for d in graph[f"studies.rare.{mod}"]
                  if d == "studies.rare" or d.startswith("studies.rare.")}
        assert "studies.rare" not in inside, f"rare.{mod} imports the package rare"
        later = sorted(inside - set(order[:i]))
        assert not later, f"rare.{mod} imports {later}, not above it in the order"
