"""The package's import layers: no circle, and no import from a lower layer up to a higher one.

Layers, lowest first: core (algorithms; with resources, the path helper) < sim (a data source) <
sources < bag < ros (ROS glue) < nodes < launch (processes: pipeline, supervisor, warm spares, live
runs) < the command-line modules. Nothing in minebl_ros imports the tooling in tools/minebl_tools.
Every import counts, at module level or inside a function.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "minebl_ros"
LAYERS = (
    ("minebl_ros.core", "minebl_ros.resources"),
    ("minebl_ros.sim",),
    ("minebl_ros.sources",),
    ("minebl_ros.bag",),
    ("minebl_ros.compat", "minebl_ros.ros"),
    ("minebl_ros.nodes",),
    ("minebl_ros.launch",),
    ("minebl_ros",),  # cli, evaluate, replay, offline, survey_cli
)


def _modules() -> dict[str, Path]:
    out = {}
    for f in PACKAGE.rglob("*.py"):
        parts = f.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = f
    return out


def _walk(tree: ast.AST):
    """Every node, leaving out `if TYPE_CHECKING:` blocks (annotations only, never run)."""
    todo = [tree]
    while todo:
        node = todo.pop()
        yield node
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and isinstance(child.test, ast.Name) and child.test.id == "TYPE_CHECKING":
                todo.extend(child.orelse)
                continue
            todo.append(child)


def _imports(path: Path, name: str, modules: set[str]) -> set[str]:
    """What one module imports: `from pkg import module` is the module, not the package."""
    pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in _walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(pkg.split(".")[: len(pkg.split(".")) - node.level + 1] + ([base] if base else []))
            subs = {f"{base}.{a.name}" for a in node.names} & modules
            out.update(subs if len(subs) == len(node.names) else {base} | subs)
    return out


def _layer(module: str) -> int:
    best = None
    for i, prefixes in enumerate(LAYERS):
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and (best is None or len(p) > best[1]):
                best = (i, len(p))
    assert best is not None, module
    return best[0]


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    return {m: {i for i in _imports(p, m, set(mods)) if i in mods and i != m} for m, p in mods.items()}


def test_no_module_imports_a_higher_layer_or_the_tooling() -> None:
    mods = _modules()
    bad = []
    for m, p in mods.items():
        for i in _imports(p, m, set(mods)):
            if i.split(".")[0] == "minebl_tools":
                bad.append(f"{m} imports the tooling {i}")
            elif i in mods and _layer(i) > _layer(m):
                bad.append(f"{m} (layer {_layer(m)}) imports {i} (layer {_layer(i)})")
    assert not bad, "\n".join(sorted(bad))


def test_no_import_circle() -> None:
    graph = _graph()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    cycles: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            # a package's __init__ re-exporting its own submodules is not a circle
            real = [c for c in comp if not any(o != c and o.startswith(c + ".") for o in comp)]
            if len(comp) > 1 and len(real) > 1:
                cycles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert not cycles, cycles


def test_the_checks_see_a_violation(tmp_path: Path) -> None:
    """The walker finds imports inside functions and resolves relative ones; TYPE_CHECKING blocks are left out."""
    f = tmp_path / "m.py"
    f.write_text(
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from minebl_ros.nodes import ranging_node\n"
        "def g():\n    from ..ros import tf\n    import minebl_tools.bench\n"
    )
    mods = set(_modules())
    found = _imports(f, "minebl_ros.core.m", mods)
    assert "minebl_ros.ros.tf" in found and "minebl_tools.bench" in found
    assert "minebl_ros.nodes.ranging_node" not in found
    assert _layer("minebl_ros.core.solver") < _layer("minebl_ros.ros.tf") < _layer("minebl_ros.nodes.ranging_node")
    assert _layer("minebl_ros.launch.pipeline") < _layer("minebl_ros.cli")
