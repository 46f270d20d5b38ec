"""Synthetic D455 frames of a mine tunnel with retroreflective anchor and target balls."""

from __future__ import annotations

from minebl_ros.core.sim.render import NodeTruth, SimFrame, SimulatorError, TargetTruth, TunnelSimulator
from minebl_ros.core.sim.scenario import (
    NoiseSpec,
    RobotTrajectory,
    Scenario,
    ScenarioError,
    TargetSpec,
    TunnelSpec,
)

__all__ = [
    "NodeTruth",
    "NoiseSpec",
    "RobotTrajectory",
    "Scenario",
    "ScenarioError",
    "SimFrame",
    "SimulatorError",
    "TargetSpec",
    "TargetTruth",
    "TunnelSimulator",
    "TunnelSpec",
]
