"""Simulated frames and the bundled anchor map, shared by the tests."""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

import yaml

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.sim.render import TunnelSimulator
from minebl_ros.sim.scenario import Scenario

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


RESULTS = PARAMS.parent / "bench" / "results.json"
GATE_FACTOR = 3.0
"""An accuracy gate is at most this many times the figure `make bench` measured (and the README
states) for the same scenario: a real regression fails, a noisy short run does not."""


@lru_cache(maxsize=1)
def _results() -> dict:
    return json.loads(RESULTS.read_text())


def stated(*path: str) -> float:
    """A figure of bench/results.json (the README's and BENCHMARKS.md's one source), by its keys."""
    v = _results()
    for k in path:
        v = v[k]
    return float(v)


def gate(*path: str, factor: float = GATE_FACTOR) -> float:
    """The accuracy gate for a stated figure: ``factor`` times it."""
    return factor * stated(*path)
