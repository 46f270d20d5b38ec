"""Synthetic anchor layouts for tests and benchmarks: a six-anchor view ahead of the camera, a long mine."""

from __future__ import annotations

import numpy as np

from minebl_ros.core.anchors import AnchorMap

N = 10_000


def tunnel_view(x: float) -> np.ndarray:
    """Six anchors 2.5 to 8 m ahead of a camera at x along the tunnel, on both walls and the roof,
    as the depth camera sees them (the solver's usual input)."""
    return np.array(
        [
            [x + 2.9, 2.45, 2.6],
            [x + 3.9, -2.45, 1.3],
            [x + 4.8, 0.0, 2.95],
            [x + 5.8, 2.45, 2.2],
            [x + 6.7, -2.45, 1.0],
            [x + 7.7, 2.45, 1.6],
        ]
    )


def long_mine(n: int = N, seed: int = 0) -> AnchorMap:
    """n anchors every 0.5 m along a 5 km mine, on both walls and the roof, with 10 cm of survey jitter."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    x = 0.5 * k + rng.uniform(-0.1, 0.1, n)
    y = np.select([k % 3 == 0, k % 3 == 1], [2.4, -2.4], 0.0) + rng.uniform(-0.1, 0.1, n)
    z = np.where(k % 3 == 2, 2.9, 0.8 + rng.uniform(0.0, 1.4, n))
    return AnchorMap(tuple(f"A{i:05d}" for i in k), np.column_stack([x, y, z]))
