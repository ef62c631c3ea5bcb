"""The house rules of the package's imports (issue 18), read from the source with ``ast``:
no circle among module-level imports, the store and the analysis never start JAX, and the
parameter types and the YAML schema are JAX-free (so that validation answers at once)."""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "marv_jax"

# Modules that must not import JAX at module level, directly or through another module.
JAX_FREE = {"tree", "types", "columns", "config", "cache", "cli", "results", "check", "stats",
            "io", "report"}
# The store and the analysis read rows; they never import the engine or the model at module
# level (``report`` imports ``sensitivity`` and ``worst_case`` inside ``--dgsm``: it runs the
# engine — a known exception of issue 18, listed in FUNCTION_LEVEL_EXCEPTIONS).
ANALYSIS = {"results", "check", "stats", "report"}
ENGINE_AND_MODEL = {"campaign", "simulate", "sampling", "integrate", "dynamics", "aero", "wind",
                    "atmosphere", "actuator", "tlc", "command", "sensors", "flight_computer",
                    "metrics", "sensitivity", "worst_case", "compare", "margins", "cases",
                    "rare", "converge", "cluster"}
FUNCTION_LEVEL_EXCEPTIONS = {("report", "sensitivity"), ("report", "worst_case")}


def _imports(path: Path, module_level: bool) -> set[str]:
    """Names imported by ``path``: 'jax' for any jax import, 'marv_jax.X' for the package's."""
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
            if name == "jax" or name.startswith("jax.") or name.startswith("jaxlib"):
                out.add("jax")
            elif name.startswith("marv_jax."):
                mod = name.split(".")[1]
                if (PKG / f"{mod}.py").exists():
                    out.add(mod)
    return out


def _graph(module_level: bool = True) -> dict[str, set[str]]:
    return {p.stem: _imports(p, module_level) - {p.stem}
            for p in PKG.glob("*.py") if p.stem != "__init__"}


def test_no_import_circles():
    graph = _graph()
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


def test_jax_free_modules_stay_jax_free():
    graph = _graph()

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

    for mod in sorted(JAX_FREE):
        path = reaches_jax(mod)
        assert path is None, "imports JAX at module level: " + " → ".join(path)


def test_analysis_does_not_import_the_engine():
    for mod in sorted(ANALYSIS):
        module_level = _imports(PKG / f"{mod}.py", module_level=True)
        assert not module_level & ENGINE_AND_MODEL, (mod, module_level & ENGINE_AND_MODEL)
        anywhere = _imports(PKG / f"{mod}.py", module_level=False) & ENGINE_AND_MODEL
        assert {(mod, m) for m in anywhere} <= FUNCTION_LEVEL_EXCEPTIONS, (mod, anywhere)
