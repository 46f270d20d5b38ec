"""launch/minebl.launch.py names only executables, parameter files and parameters that exist.

The launch package has no wheel here, so the file is checked by parsing it (its module constants
and every parameter dictionary it builds); where launch is importable the description is also
generated and its nodes expanded. params/diagnostic_analyzers.yaml matches the nodes' status names.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import re
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / "launch" / "minebl.launch.py"
BUILT_IN = {"use_sim_time"}  # every rclpy node declares it


def _constants(tree: ast.Module) -> dict:
    out = {}
    for node in tree.body:
        if isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name):
            try:
                out[node.targets[0].id] = ast.literal_eval(node.value)
            except ValueError:
                continue
    return out


def _console_scripts() -> set[str]:
    text = (ROOT / "setup.py").read_text()
    return set(re.findall(r'"(\w+) = minebl_ros\.', text))


def _declared(node: str) -> set[str]:
    module = importlib.import_module(f"minebl_ros.nodes.{node}")
    names = {s.name for s in module.SPECS} | BUILT_IN
    source = Path(module.__file__).read_text()
    return names | set(re.findall(r'declare_parameter\(\s*"(\w+)"', source))


@pytest.fixture(scope="module")
def launch_file() -> tuple[ast.Module, dict]:
    tree = ast.parse(LAUNCH.read_text())
    return tree, _constants(tree)


def test_executables_and_files_exist(launch_file) -> None:
    _, c = launch_file
    assert set(c["NODES"]) <= _console_scripts()
    assert all(n in c["ARGUMENTS"]["nodes"] for n in c["NODES"])
    assert set(c["DEFAULT_NODES"]) <= set(c["NODES"]) and set(c["LIFECYCLE_NODES"]) <= set(c["NODES"])
    assert c["PACKAGE"] == "minebl_ros"
    for f in c["DEFAULT_PARAM_FILES"]:
        assert (ROOT / "params" / f).is_file(), f
    assert set(c["ARGUMENTS"]) == set(c["DEFAULTS"])
    assert c["DEFAULTS"]["nodes"] == ",".join(c["DEFAULT_NODES"])
    # setup.py installs the launch directory into the package's share.
    assert '"/launch", sorted(glob("launch/*.launch.py"))' in (ROOT / "setup.py").read_text()


def test_parameters_set_are_declared_by_the_nodes(launch_file) -> None:
    tree, c = launch_file
    # Every dictionary the node factory builds is a parameter dictionary.
    factory = next(f for f in ast.walk(tree) if isinstance(f, ast.FunctionDef) and f.name == "_nodes")
    node_keys = {
        k.value
        for d in ast.walk(factory)
        if isinstance(d, ast.Dict)
        for k in d.keys
        if isinstance(k, ast.Constant) and isinstance(k.value, str)
    }
    assert node_keys == {"use_sim_time", "autostart"}
    assert {"executable", "parameters", "namespace"} <= {
        kw.arg for call in ast.walk(factory) if isinstance(call, ast.Call) for kw in call.keywords
    }
    for node in c["NODES"]:
        assert "use_sim_time" in _declared(node)
    for node in c["LIFECYCLE_NODES"]:
        assert "autostart" in _declared(node)
    # The default parameter files set only parameters the nodes declare (per node section, and
    # every /** key by at least one node).
    declared = {n: _declared(n) for n in c["NODES"]}
    for f in c["DEFAULT_PARAM_FILES"]:
        doc = yaml.safe_load((ROOT / "params" / f).read_text())
        for section, body in doc.items():
            params = set((body or {}).get("ros__parameters", {}))
            if section.strip("/") in declared:
                assert params <= declared[section.strip("/")], (f, section, params - declared[section.strip("/")])
            else:
                assert section == "/**", (f, section)
                assert all(any(p in d for d in declared.values()) for p in params), (f, params)


def _launch_installed() -> bool:
    try:
        from launch_ros.actions import Node  # noqa: F401

        from launch import LaunchDescription  # noqa: F401 - the repo's launch/ directory is no package
    except ImportError:
        return False
    return True


@pytest.mark.skipif(not _launch_installed(), reason="launch and launch_ros are not installed (no wheels)")
def test_generated_description_expands_to_the_nodes() -> None:  # pragma: no cover - apt installs only
    from launch import LaunchContext

    spec = importlib.util.spec_from_file_location("minebl_launch", LAUNCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    desc = mod.generate_launch_description()
    ctx = LaunchContext()
    for entity in desc.entities:
        if hasattr(entity, "default_value"):
            entity.visit(ctx)
    nodes = mod._nodes(ctx)
    assert [n.node_executable for n in nodes] == list(mod.DEFAULT_NODES)


def test_diagnostic_analyzers_cover_every_node_status() -> None:
    doc = yaml.safe_load((ROOT / "params" / "diagnostic_analyzers.yaml").read_text())
    group = doc["analyzers"]["ros__parameters"]["minebl"]
    assert group["type"] == "diagnostic_aggregator/AnalyzerGroup"
    prefixes = [p for a in group["analyzers"].values() for p in a["startswith"]]
    assert all(a["type"] == "diagnostic_aggregator/GenericAnalyzer" for a in group["analyzers"].values())
    names = []
    for node in ("camera_node", "detector_node", "ranging_node", "pose_solver_node"):
        source = (ROOT / "minebl_ros" / "nodes" / f"{node}.py").read_text()
        stage = re.search(r'f"\{self\.get_name\(\)\}: (\w+)"', source).group(1)
        names.append(f"{node}: {stage}")
    assert sorted(names) == sorted(prefixes)


def test_status_hardware_id_is_the_node_name() -> None:
    from minebl_ros.ros.diagnostics import NodeHealth

    class Log:
        def warning(self, *_a, **_k) -> None: ...

        error = info = warning

    assert NodeHealth("pose_solver_node: pose", Log(), ()).status().hardware_id == "pose_solver_node"
    assert NodeHealth("x: y", Log(), (), hardware_id="123622270").status().hardware_id == "123622270"
