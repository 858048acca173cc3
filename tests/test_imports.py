"""The module graph: no cycles among tsac_lite's modules, and the paper's pieces import without Meta-World."""

import ast
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "tsac_lite"


def _top_level_imports(path: Path) -> set[str]:
    """tsac_lite modules imported at a module's top level (imports inside functions are deferred, not edges)."""
    found = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("tsac_lite"):
            if node.module == "tsac_lite":
                found |= {f"tsac_lite.{a.name}" for a in node.names}
            else:
                found.add(node.module)
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("tsac_lite.")}
    return found


def test_no_module_imports_another_in_a_circle():
    modules = {f"tsac_lite.{p.stem}": p for p in PACKAGE.glob("*.py") if p.stem not in ("__init__", "__main__")}
    graph = {name: _top_level_imports(path) & set(modules) for name, path in modules.items()}
    assert graph["tsac_lite.config"] and "tsac_lite.registry" in graph["tsac_lite.config"]  # the parse sees edges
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
    assert _top_level_imports(PACKAGE / "registry.py") == set()  # the registry is a leaf


def test_the_losses_import_without_meta_world():
    code = ("import sys, tsac_lite.sac, tsac_lite.editing, tsac_lite.tsac, tsac_lite.lagrangian, tsac_lite.config; "
            "print(sorted(m for m in ('metaworld', 'mujoco', 'tsac_lite.envs') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_the_algo_field_names_every_algorithm():
    from tsac_lite import config, registry

    docs = config.field_docs(config.TrainConfig)["algo"]
    assert all(name in docs for name in registry.ALGORITHMS)
