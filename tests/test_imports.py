"""The package's floors: the algorithms import neither the run machinery nor the experiments, the run machinery does
not import the experiments, no module imports another in a circle, and the paper's pieces import without Meta-World."""

import ast
import subprocess
import sys
from pathlib import Path

from conftest import field_docs

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "tsac_lite"
FLOORS = ("algos", "run", "experiments")
"""The sub-packages from the bottom up: a module may import its own floor and those below it."""


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, top_level_only: bool, at_run_time: bool = False) -> set[str]:
    """tsac_lite modules a module imports (at its top level only, or anywhere, deferred imports included); with
    ``at_run_time``, leaving out those under ``if TYPE_CHECKING:``, which only type checkers run."""
    tree = ast.parse(path.read_text())
    nodes = tree.body if top_level_only else list(_walk(tree, at_run_time))
    found = set()
    for node in nodes:
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("tsac_lite"):
            found.add(node.module)
            found |= {f"{node.module}.{a.name}" for a in node.names}
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("tsac_lite")}
    return found


def _walk(node: ast.AST, at_run_time: bool):
    """Every node under ``node`` (as ``ast.walk``), without the bodies of ``if TYPE_CHECKING:`` with ``at_run_time``."""
    yield node
    for child in ast.iter_child_nodes(node):
        if at_run_time and isinstance(child, ast.If) and ast.unparse(child.test) in ("TYPE_CHECKING",
                                                                                      "typing.TYPE_CHECKING"):
            for other in child.orelse:
                yield from _walk(other, at_run_time)
            continue
        yield from _walk(child, at_run_time)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in PACKAGE.rglob("*.py") if p.stem != "__main__"}


def _floor(module: str) -> int | None:
    parts = module.split(".")
    return FLOORS.index(parts[1]) if len(parts) > 1 and parts[1] in FLOORS else None


def test_the_package_has_three_floors():
    modules = _modules()
    for floor in FLOORS:
        assert any(m.startswith(f"tsac_lite.{floor}.") for m in modules), floor
    loose = sorted(m for m in modules if _floor(m) is None and m.count(".") > 1)
    assert loose == [], f"modules outside the floors: {loose}"


def test_no_module_imports_a_floor_above_its_own():
    modules = _modules()
    upward = []
    for name, path in modules.items():
        own = _floor(name)
        if own is None:
            continue
        for imported in _imports(path, top_level_only=False):
            other = _floor(imported)
            if other is not None and other > own:
                upward.append(f"{name} imports {imported}")
    assert upward == []
    # the parse sees edges (so the test can fail): the loop imports the algorithms' contract
    assert "tsac_lite.algos.contract" in _imports(modules["tsac_lite.run.replay"], top_level_only=True)


def test_no_module_imports_another_in_a_circle():
    modules = _modules()
    # Every import counts, a deferred one (inside a function) too: a circle closed by one still couples both modules.
    graph = {name: {m for m in _imports(path, top_level_only=False, at_run_time=True) if m in modules and m != name}
             for name, path in modules.items()}
    assert "tsac_lite.algos.registry" in graph["tsac_lite.run.config"]  # the parse sees edges
    assert "tsac_lite.run.training" in graph["tsac_lite.experiments.runner"]  # deferred ones too
    state: dict[str, str] = {}

    def visit(node, path):
        state[node] = "open"
        for nxt in sorted(graph[node]):
            assert state.get(nxt) != "open", " -> ".join([*path, node, nxt])
            if nxt not in state:
                visit(nxt, [*path, node])
        state[node] = "done"

    for name in sorted(graph):
        if name not in state:
            visit(name, [])


def test_the_algorithms_import_without_meta_world():
    code = ("import sys, tsac_lite.algos.registry, tsac_lite.algos.editing, tsac_lite.algos.lagrangian, "
            "tsac_lite.run.config; "
            "print(sorted(m for m in ('metaworld', 'mujoco', 'tsac_lite.run.envs') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_the_algo_field_names_every_algorithm():
    from tsac_lite.algos import registry
    from tsac_lite.run import config

    docs = field_docs(config.TrainConfig)["algo"]
    assert all(name in docs for name in registry.ALGORITHMS)
