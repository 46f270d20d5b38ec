"""Simulated frames and the bundled anchor map, shared by the tests."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import yaml

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.sim.render import TunnelSimulator
from minebl_ros.core.sim.scenario import Scenario

PARAMS = Path(__file__).resolve().parents[1] / "params"


@lru_cache(maxsize=1)
def bundled_anchors() -> AnchorMap:
    p = yaml.safe_load((PARAMS / "anchors.yaml").read_text())["/**"]["ros__parameters"]
    return AnchorMap.from_flat(p["anchor_ids"], p["anchor_positions"], radius=p["anchor_radius"])


@lru_cache(maxsize=1)
def default_simulator() -> TunnelSimulator:
    sc = Scenario.from_dict(yaml.safe_load((PARAMS / "scenarios" / "default.yaml").read_text()))
    amap = bundled_anchors()
    return TunnelSimulator(sc, list(amap.ids), amap.positions)


def scenario_simulator(name: str) -> tuple[TunnelSimulator, AnchorMap]:
    """A bundled scenario's simulator and the anchor map it names."""
    sc = Scenario.from_dict(yaml.safe_load((PARAMS / "scenarios" / f"{name}.yaml").read_text()))
    p = yaml.safe_load((PARAMS / sc.anchor_map).read_text())["/**"]["ros__parameters"]
    amap = AnchorMap.from_flat(p["anchor_ids"], p["anchor_positions"], radius=p["anchor_radius"])
    return TunnelSimulator(sc, list(amap.ids), amap.positions), amap
