"""Detectors of retroreflective position nodes (balls) in colour images."""

from __future__ import annotations

from minebl_ros.core.detection.classical import ClassicalParams, Detection, DetectionError, detect_nodes

__all__ = ["ClassicalParams", "Detection", "DetectionError", "detect_nodes"]
