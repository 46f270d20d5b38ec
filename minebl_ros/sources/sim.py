"""The built-in mine simulator as a camera source, paced by the wall clock."""

from __future__ import annotations

import time
from collections.abc import Callable

from minebl_ros.sim.render import TunnelSimulator
from minebl_ros.sources.base import CameraFrame, SourceError


class SimSource:
    """Frames of a TunnelSimulator at its scenario rate.

    The frame index follows elapsed time, so when rendering falls behind the rate frames are
    skipped rather than the scene slowed down: the robot moves at its true speed either way.
    ``rendered`` and ``skipped`` count what happened, for the node's diagnostics.
    """

    def __init__(
        self,
        simulator: TunnelSimulator,
        loop: bool = True,
        clock_ns: Callable[[], int] = time.time_ns,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.simulator = simulator
        self.loop = loop
        self._clock_ns = clock_ns
        self._sleep = sleep
        self._t0: int | None = None
        self._last = -1
        self.rendered = 0
        self.skipped = 0
        self.finished = False

    @property
    def rate_hz(self) -> float:
        return self.simulator.scenario.rate_hz

    @property
    def epoch_ns(self) -> int | None:
        """Clock time (ns) of scenario time 0 of the current pass (None before start()).

        Frame k is stamped ``epoch_ns + k * period``; a loop starts a new pass with a new epoch, so
        whatever follows the scenario's clock (the simulated odometry and IMU) starts over with it.
        """
        return self._t0

    def now_ns(self) -> int:
        """The clock the frames are paced and stamped by."""
        return self._clock_ns()

    def start(self) -> None:
        self._t0 = self._clock_ns()
        self._last = -1
        self.finished = False

    def stop(self) -> None:
        self._t0 = None

    def read(self, timeout: float) -> CameraFrame | None:
        """The next due frame, waiting for its time; None after timeout or at the end without loop."""
        if self._t0 is None:
            raise SourceError("simulator source read before start()")
        period_ns = int(1e9 / self.rate_hz)
        deadline = self._clock_ns() + int(timeout * 1e9)
        while True:
            now = self._clock_ns()
            k = (now - self._t0) // period_ns
            if k > self._last:
                break
            due = self._t0 + (self._last + 1) * period_ns
            if due > deadline:
                self._sleep(max(0.0, (deadline - now) * 1e-9))
                return None
            self._sleep((due - now) * 1e-9)
        n = self.simulator.num_frames
        if k >= n:
            if not self.loop:
                self.finished = True
                return None
            self._t0, k, self._last = now, 0, -1
        self.skipped += max(0, int(k) - self._last - 1) if self._last >= 0 else 0
        self._last = int(k)
        frame = self.simulator.frame(int(k))
        self.rendered += 1
        stamp = self._t0 + int(k) * period_ns
        return CameraFrame(
            stamp_ns=stamp,
            color=frame.color,
            depth_mm=frame.depth_mm,
            intrinsics=self.simulator.intrinsics,
            infra=getattr(frame, "infra", None),
            truth=frame,
        )
