"""Synthetic D455 frames of a mine tunnel with retroreflective anchor and target balls."""

from __future__ import annotations

from minebl_ros.sim.noise import DepthDiagnostics, Exposure
from minebl_ros.sim.render import (
    DistractorTruth,
    NodeTruth,
    SimFrame,
    SimulatorError,
    TargetTruth,
    TunnelSimulator,
)
from minebl_ros.sim.scenario import (
    DistractorSpec,
    DustSpec,
    LampSpec,
    LightingSpec,
    MaterialSpec,
    NoiseSpec,
    PipeSpec,
    RobotTrajectory,
    Scenario,
    ScenarioError,
    SensorSpec,
    TargetSpec,
    TunnelSpec,
    WetSpec,
)

__all__ = [
    "DepthDiagnostics",
    "DistractorSpec",
    "DistractorTruth",
    "DustSpec",
    "Exposure",
    "LampSpec",
    "LightingSpec",
    "MaterialSpec",
    "NodeTruth",
    "NoiseSpec",
    "PipeSpec",
    "RobotTrajectory",
    "Scenario",
    "ScenarioError",
    "SensorSpec",
    "SimFrame",
    "SimulatorError",
    "TargetSpec",
    "TargetTruth",
    "TunnelSimulator",
    "TunnelSpec",
    "WetSpec",
]
