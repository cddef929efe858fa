"""The package's rules, read from its import graph: the layer order, no import circle, the pose-only
boundary of the model-free controllers, and no test that edits ``sys.path``."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "kmfdq"

LAYERS = ("errors", "settings", "_runtime", "algebra", "sim", "controllers", "config", "output", "harness",
          "diff", "studies", "cli")
"""Each layer imports only from itself and the layers before it (``docs/architecture.md``)."""

MODEL_FREE = ("kmfdq.controllers.contract", "kmfdq.controllers.task", "kmfdq.controllers.kmf_dq",
              "kmfdq.controllers.broyden", "kmfdq.controllers.registry", "kmfdq.controllers.settings")
"""The model-free controllers' modules: they see poses only (``model_based`` is the declared exception)."""


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path, top_level: bool) -> set[str]:
    """The kmfdq modules a file imports when it runs (``from kmfdq.x import y`` counts kmfdq.x and kmfdq.x.y,
    where that is a module; imports for type checkers only do not count); ``top_level``: only those run at
    import time (no function bodies)."""
    tree = ast.parse(path.read_text())
    found = set()

    def visit(node):
        for child in ast.iter_child_nodes(node):
            if top_level and isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                continue
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                continue
            if isinstance(child, ast.Import):
                found.update(a.name for a in child.names)
            elif isinstance(child, ast.ImportFrom) and child.module and child.level == 0:
                found.add(child.module)
                found.update(f"{child.module}.{a.name}" for a in child.names)
            visit(child)

    visit(tree)
    return {m for m in found if m == "kmfdq" or m.startswith("kmfdq.")} & set(MODULES) | {
        m for m in found if m.split(".")[0] == "mujoco"}


MODULES = {module_name(p): p for p in PACKAGE.rglob("*.py")}


def layer(module: str) -> int | None:
    parts = module.split(".")
    return LAYERS.index(parts[1]) if len(parts) > 1 and parts[1] in LAYERS else None


def test_every_module_belongs_to_a_layer():
    loose = [m for m in MODULES if m not in ("kmfdq", "kmfdq.__main__") and layer(m) is None]
    assert not loose, loose


def test_each_layer_imports_only_from_the_layers_below():
    upward = []
    for name, path in MODULES.items():
        own = layer(name)
        if own is None:  # the package's front (kmfdq, kmfdq.__main__) may import any layer
            continue
        for dep in imports(path, top_level=False):
            theirs = layer(dep)
            if theirs is not None and theirs > own:
                upward.append(f"{name} -> {dep}")
    assert not upward, upward


def test_no_import_circle():
    graph = {name: {d for d in imports(path, top_level=True) if d in MODULES and d != name}
             for name, path in MODULES.items()}
    # a package's __init__ is imported by its submodules: an edge into it is not a circle through them
    state, circle = {}, []

    def walk(node, stack):
        state[node] = "open"
        for dep in graph[node]:
            if state.get(dep) == "open":
                circle.append(stack[stack.index(dep):] + [dep])
            elif dep not in state:
                walk(dep, stack + [dep])
        state[node] = "done"

    for name in sorted(graph):
        if name not in state:
            walk(name, [name])
    assert not circle, circle


def reach(start: str, stop: tuple[str, ...]) -> set[str]:
    """Every kmfdq module (and mujoco) that importing ``start`` can import, lazily imported ones included,
    without following the modules ``stop``."""
    seen, todo = set(), [start]
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        if m in MODULES and m not in stop:
            todo.extend(imports(MODULES[m], top_level=False) - seen)
    return seen - {start}


MODEL_BASED = ("kmfdq.controllers.model_based", "kmfdq.controllers.calibrating")
"""The declared exception: the controllers that know the nominal arm."""


@pytest.mark.parametrize("module", MODEL_FREE)
def test_model_free_controllers_never_reach_the_simulation_layer(module):
    reached = reach(module, stop=MODEL_BASED)
    bad = sorted(m for m in reached if m.startswith(("kmfdq.sim", "mujoco", "kmfdq.harness")))
    assert not bad, bad
    # only the registry names the model-based controllers (the declared exception), which it imports when built
    assert all((m in reached) == (module == "kmfdq.controllers.registry") for m in MODEL_BASED)


def test_building_a_model_free_controller_loads_no_simulator():
    code = ("import sys\n"
            "from kmfdq.controllers import registry\n"
            "from kmfdq.config import SweepConfig\n"
            "for name in ('kmfdq', 'kmf_linear', 'broyden'):\n"
            "    registry.get(name).build(SweepConfig())\n"
            "bad = [m for m in sys.modules if m.startswith(('mujoco', 'kmfdq.sim.mjx_arm', 'kmfdq.sim.engine',"
            " 'kmfdq.sim.primitives', 'kmfdq.harness'))]\n"
            "assert not bad, bad\n")
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]


def test_no_test_edits_sys_path():
    edits = [f"{p.name}:{i}" for p in (ROOT / "tests").rglob("*.py") if p.name != Path(__file__).name
             for i, line in enumerate(p.read_text().splitlines(), 1) if "sys.path." in line]
    assert not edits, edits
