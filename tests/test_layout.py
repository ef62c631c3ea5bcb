"""The house rules of the package's imports, read from the source with ``ast``.

The packages are floors, each importing only the floors below it (the data flow
scenario → engine → store → analysis, with the model and the numerics underneath and the
studies, which drive the engine, on top)::

    cli, api    the command line and the Python API
    studies     compare, sensitivity (Sobol'), dgsm, worst_case, rare, converge, margins, cases
    analysis    stats, report, check, worlds          — reads the store (and the row schema
                                                        model.columns), never the engine/model
    engine      sampling, campaign, cache, cluster
    store       io, results
    scenario    config (a package: units, errors, yamlio, schema, …, params), docs
    model       types, vehicle, aero, dynamics, …, simulate, metrics, columns
    numerics    tree, trig, integrate                 — no vehicle in them

Checked: no circle among module-level imports; no import (module level or inside a function)
from a floor to a higher one; the analysis imports neither the engine, the model (but its row
schema) nor the studies, anywhere; the store, the analysis, the schema, the parameter types
and the command line stay JAX-free at import; the tests mirror the packages; a package split
by concept (``scenario.config``, ``studies.rare``) is modules that follow the import order its
docstring gives, none over ``MAX_MODULE_LINES`` lines, with no circle among them,
function-level imports included.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "marv_jax"
FLOORS = {"numerics": 0, "model": 1, "scenario": 2, "store": 3, "engine": 4, "analysis": 5,
          "studies": 6, "cli": 7, "api": 7}
# Modules that must not reach JAX through their module-level imports (a command that only
# validates, reads or reports answers without starting JAX).
JAX_FREE_PACKAGES = {"scenario", "store", "analysis"}
JAX_FREE_MODULES = {"numerics.tree", "model.columns", "model.types", "engine.cache", "cli",
                    "api", "studies.rare"}  # rare: marv rare checks its arguments before JAX starts
NOT_FOR_ANALYSIS = {"engine", "model", "studies"}
# The one model module the store and the analysis read: the rows' schema (statuses, metric
# columns, their labels), JAX-free — the contract between the engine that writes rows and the
# analysis that reads them.
ROW_SCHEMA = "model.columns"
# Packages of one concept a module (each __init__: the package's public face and import order).
SPLIT_PACKAGES = ("scenario.config", "studies.rare")
MAX_MODULE_LINES = 500


def _name(path: Path) -> str:
    """'engine.campaign' for marv_jax/engine/campaign.py, 'cli' for marv_jax/cli.py."""
    parts = path.relative_to(PKG).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts) or "__init__"


MODULES = {_name(p): p for p in PKG.rglob("*.py")}


def _floor(mod: str) -> int | None:
    return FLOORS.get(mod.split(".")[0])


def _absolute(path: Path, module: str | None, level: int) -> str:
    """The absolute name of ``from <level dots><module> import …`` written in ``path``."""
    if level == 0:
        return module or ""
    package = ["marv_jax", *path.relative_to(PKG).parent.parts]  # the package ``path`` is in
    base = package[: len(package) - (level - 1)]
    return ".".join(base + ([module] if module else []))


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
        elif isinstance(node, ast.ImportFrom):
            module = _absolute(path, node.module, node.level)
            names = [module] + [f"{module}.{a.name}" for a in node.names]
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


def _assert_no_circle(graph: dict[str, set[str]]) -> None:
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


def test_no_import_circles():
    _assert_no_circle(_graph(module_level=True))


@pytest.mark.parametrize("package", SPLIT_PACKAGES)
def test_a_split_package_is_short_modules_in_its_stated_order(package):
    """A package split by concept (``scenario/config/``, ``studies/rare/``) holds one concept a
    module: none longer than ``MAX_MODULE_LINES``; its modules import one another, never the
    package (whose ``__init__`` imports them all), form no circle (an import inside a function
    included), and follow the order its ``__init__``'s docstring lists (each module imports only
    those listed before it)."""
    modules = {m: p for m, p in MODULES.items() if m.startswith(package + ".")}
    assert len(modules) >= 8, f"{package} is not split into modules: {sorted(modules)}"
    long = {m: n for m, p in modules.items()
            if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES}
    assert not long, f"modules of {package} over {MAX_MODULE_LINES} lines: {long}"
    graph = {m: deps for m, deps in _graph(module_level=False).items() if m in modules}
    through = sorted(m for m, deps in graph.items() if package in deps)
    assert not through, f"modules of {package} that import the package itself: {through}"
    _assert_no_circle({m: deps & set(modules) for m, deps in graph.items()})
    doc = ast.get_docstring(ast.parse(MODULES[package].read_text())) or ""
    order = [f"{package}.{m}" for m in re.findall(r"^    ([a-z_]+) {2,}", doc, re.MULTILINE)]
    assert sorted(order) == sorted(modules), f"{package}'s docstring lists {order}"
    later = {m: dep for i, m in enumerate(order) for dep in graph[m] & set(order[i:])}
    assert not later, f"modules of {package} importing one listed after them: {later}"


def test_no_upward_imports():
    upward = sorted((m, d) for m, deps in _graph(module_level=False).items()
                    for d in deps - {"jax"}
                    if _floor(m) is not None and _floor(d) is not None and _floor(d) > _floor(m))
    assert not upward, f"imports from a floor to a higher one: {upward}"


def test_analysis_reads_only_the_store():
    for mod, deps in _graph(module_level=False).items():
        if mod.startswith("analysis"):
            bad = sorted(d for d in deps
                         if d.split(".")[0] in NOT_FOR_ANALYSIS and d != ROW_SCHEMA)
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
    hits = [f"{p.relative_to(ROOT)}:{i}" for p in sorted(PKG.rglob("*.py"))
            for i, line in enumerate(p.read_text().splitlines(), 1)
            if re.search(r"\bissues? \d+", line, re.IGNORECASE)]
    assert not hits, f"issue numbers in the source: {hits}"


def test_a_status_is_compared_through_its_enum():
    """A run's status has one home (``model.columns.Status``) and a failed run one predicate
    (``store.results.failed_mask``): no module compares a status with a literal ``"ok"``."""
    hits = [f"{p.relative_to(ROOT)}:{i}" for p in sorted(PKG.rglob("*.py"))
            for i, line in enumerate(p.read_text().splitlines(), 1)
            if re.search(r"""[!=]=\s*["']ok["']|["']ok["']\s*[!=]=""", line)
            and not line.lstrip().startswith(("#", '"""', "``"))]
    assert not hits, f"statuses compared with 'ok' by hand: {hits}"
