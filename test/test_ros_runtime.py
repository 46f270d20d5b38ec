"""ros/runtime.py spin_node: a node that cannot start (MineblError from its construction) exits 2 with
one line; any other exception from construction is a fault and propagates."""

from __future__ import annotations

import pytest

from minebl_ros.ros.params import ParamError
from minebl_ros.ros.runtime import spin_node


def test_a_start_up_refusal_exits_2_with_one_line(capsys) -> None:
    def refuse():
        raise ParamError("ranging_node: min_anchors must be at least 3, got 2\n(from bad.yaml)")

    assert spin_node(refuse, args=[]) == 2
    err = capsys.readouterr().err
    assert err == "error: ranging_node: min_anchors must be at least 3, got 2 (from bad.yaml)\n"


def test_a_plain_value_error_is_not_taken_for_a_refusal() -> None:
    def bug():
        raise ValueError("a bug")

    with pytest.raises(ValueError, match="a bug"):
        spin_node(bug, args=[])
