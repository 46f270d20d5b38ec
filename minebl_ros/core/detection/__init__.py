"""Detectors of retroreflective position nodes (balls) in colour images, and their centre errors."""

from __future__ import annotations

from typing import NamedTuple

from minebl_ros.core.detection.classical import ClassicalParams, Detection, DetectionError, detect_nodes


class CentreErrorModel(NamedTuple):
    """A detector's ball-centre error per image axis: sqrt(sigma_px^2 + (growth (r - knee_px)+)^2) px
    for a ball of image radius r px (large, close balls: uneven lighting and blooming pull the centre)."""

    sigma_px: float
    growth: float
    knee_px: float

    def variance_px(self, radius_px: float) -> float:
        grow = self.growth * max(radius_px - self.knee_px, 0.0)
        return self.sigma_px**2 + grow * grow


CENTRE_ERROR_MODELS: dict[str, CentreErrorModel] = {
    # Hand calibration on the bundled scenarios (RangingParams' defaults); the family fit
    # (benchmarks/centre_error.py, tuning seeds: 0.11 px, 0.035 past 3 px) agrees within 10 % to 7 px.
    "classical": CentreErrorModel(0.12, 0.065, 6.0),
    # benchmarks/centre_error.py on the families' tuning seeds: 0.18-0.20 px RMS below 3.5 px radius,
    # 0.26 at 3.5-5 px, 0.33 at 5-7 px (classical: 0.11-0.15): fit 0.205 px, 0.127 past 3 px.
    "onnx": CentreErrorModel(0.205, 0.127, 3.0),
}
"""Measured centre-error model per detector name (the ``detector`` field of NodeDetection)."""

__all__ = [
    "CENTRE_ERROR_MODELS",
    "CentreErrorModel",
    "ClassicalParams",
    "Detection",
    "DetectionError",
    "detect_nodes",
]
