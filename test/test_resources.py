"""resources.py: the params directory, scenarios by name, and parameter files read as a node reads them."""

from __future__ import annotations

import pytest
import yaml

from minebl_ros.core.errors import MineblError
from minebl_ros.resources import ParamFileError, node_params, params_dir, read_param_file, scenario_path


def test_bundled_files_and_scenarios_are_found() -> None:
    assert (params_dir() / "minebl.yaml").is_file()
    assert scenario_path("default") == params_dir() / "scenarios" / "default.yaml"
    with pytest.raises(MineblError, match="unknown scenario 'nope'"):
        scenario_path("nope")


def test_node_params_wildcard_then_own_section_later_files_win(tmp_path) -> None:
    a, b = tmp_path / "a.yaml", tmp_path / "b.yaml"
    a.write_text(
        yaml.safe_dump(
            {
                "ranging_node": {"ros__parameters": {"x": 1, "y": 1}},
                "/**": {"ros__parameters": {"x": 0, "z": 0}},
                "detector_node": {"ros__parameters": {"w": 5}},
            }
        )
    )
    b.write_text(yaml.safe_dump({"/ranging_node": {"ros__parameters": {"y": 2}}}))
    assert node_params([a, b], "ranging_node") == {"x": 1, "y": 2, "z": 0}
    assert node_params([a, b]) == {"x": 0, "z": 0}
    assert node_params([a], "/detector_node") == {"x": 0, "z": 0, "w": 5}


def test_unreadable_parameter_files_name_the_file(tmp_path) -> None:
    with pytest.raises(ParamFileError, match=f"'{tmp_path / 'x.yaml'}' does not exist"):
        read_param_file(tmp_path / "x.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("a: [1, 2\n")
    with pytest.raises(ParamFileError, match="is not readable YAML") as err:
        node_params([bad], "ranging_node")
    assert isinstance(err.value, ValueError) and isinstance(err.value, MineblError)
    listed = tmp_path / "list.yaml"
    listed.write_text("- 1\n")
    with pytest.raises(ParamFileError, match="not a mapping"):
        read_param_file(listed)
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    assert read_param_file(empty) == {} and node_params([empty], "n") == {}
