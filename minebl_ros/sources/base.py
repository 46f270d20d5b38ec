"""What a camera source hands to camera_node: one aligned colour + depth frame and its intrinsics."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from minebl_ros.core.camera_model import CameraIntrinsics
from minebl_ros.core.errors import MineblError


class SourceError(MineblError, RuntimeError):
    """A camera source that cannot deliver frames: no device, device lost, bad configuration."""


@dataclass(frozen=True, eq=False)
class CameraFrame:
    """One frame, depth aligned to colour.

    stamp_ns: capture time in the ROS clock's epoch (ns), already mapped from device time by the
    source; color (H, W, 3) uint8 RGB; depth_mm (H, W) uint16 millimetres, 0 = no reading;
    infra (H, W) uint8 or None (the left IR imager, where retroreflectors are brightest);
    truth: ground truth when the source is the simulator (a SimFrame), else None.
    """

    stamp_ns: int
    color: np.ndarray
    depth_mm: np.ndarray
    intrinsics: CameraIntrinsics
    infra: np.ndarray | None = None
    truth: Any = None


class FrameSource(Protocol):
    """A camera. ``read`` blocks at most timeout seconds and returns None when no frame came."""

    @property
    def rate_hz(self) -> float: ...

    def start(self) -> None: ...

    def read(self, timeout: float) -> CameraFrame | None: ...

    def stop(self) -> None: ...
