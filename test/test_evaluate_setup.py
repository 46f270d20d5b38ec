"""evaluate.py's replay set-up: bag checked first, parameters read as the nodes read them, the dock
pose typed end to end (no string round trip), and refusals as one MineblError naming the fault."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from minebl_ros import evaluate as ev
from minebl_ros.core.errors import MineblError
from minebl_ros.launch.pipeline import default_param_files, scenario_dock

BAGS = Path(__file__).resolve().parents[1] / "bags"


def test_a_missing_bag_is_named_before_anything_reads_it(tmp_path) -> None:
    with pytest.raises(MineblError, match=f"bag '{tmp_path / 'nope'}' does not exist"):
        ev.replay_inputs(tmp_path / "nope")


def test_the_dock_of_the_bags_scenario_is_the_initial_pose_as_numbers() -> None:
    inputs = ev.replay_inputs(BAGS / "corridor")
    files, overrides = ev.replay_params(inputs)
    dock = scenario_dock(inputs.info.custom_data["minebl.scenario"])
    assert files == [default_param_files()[1]]
    assert overrides == {"ranging_node": {"initial_pose": dock}}
    setup = ev.offline_setup(inputs)
    assert setup.initial_pose.to_xyzquat() == pytest.approx(dock)
    assert setup.anchors is inputs.source.anchors


def test_initial_pose_from_the_parameter_files_when_no_scenario(tmp_path) -> None:
    inputs = ev.replay_inputs(BAGS / "corridor")
    inputs = ev.ReplayInputs(inputs.bag, _without_scenario(inputs.info), inputs.remap, inputs.source)
    no_pose = tmp_path / "no_pose.yaml"
    no_pose.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"min_anchors": 4}}}))
    with pytest.raises(ev.EvalSetupError, match="names no scenario"):
        ev.replay_params(inputs, [no_pose])
    pose = [1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    params = tmp_path / "p.yaml"
    body = {"/**": {"ros__parameters": {"initial_pose": [9.0] * 7}}, "ranging_node": {"ros__parameters": {}}}
    body["ranging_node"]["ros__parameters"] = {"initial_pose": pose}  # the node's own section wins
    body["detector_node"] = {"ros__parameters": {"min_score": 0.5}}
    params.write_text(yaml.safe_dump(body))
    setup = ev.offline_setup(inputs, [params])
    assert setup.initial_pose.to_xyzquat() == pytest.approx(pose)
    assert setup.min_score == 0.5


def _without_scenario(info):
    from dataclasses import replace

    return replace(info, custom_data={k: v for k, v in info.custom_data.items() if k != "minebl.scenario"})


def test_truth_topic_and_file_together_are_refused(tmp_path) -> None:
    with pytest.raises(ev.EvalSetupError, match="not both"):
        ev.ground_truth_source(BAGS / "corridor", "/tf", None, tmp_path / "t.csv")
    assert ev.ground_truth_source(BAGS / "corridor") is None
