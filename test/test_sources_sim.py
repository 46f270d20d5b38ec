"""SimSource pacing: frames follow the clock, skipped when rendering lags, loop or finish at the end."""

from __future__ import annotations

import pytest
from simdata import default_simulator

from minebl_ros.sources.base import SourceError
from minebl_ros.sources.sim import SimSource


class FakeClock:
    def __init__(self) -> None:
        self.ns = 1_000_000_000_000

    def now(self) -> int:
        return self.ns

    def sleep(self, s: float) -> None:
        self.ns += int(round(s * 1e9))


def make(loop: bool = True):
    clock = FakeClock()
    return SimSource(default_simulator(), loop=loop, clock_ns=clock.now, sleep=clock.sleep), clock


def test_frames_are_paced_and_stamped_at_the_scenario_rate() -> None:
    src, clock = make()
    src.start()
    frames = [src.read(1.0) for _ in range(3)]
    assert [f.truth.index for f in frames] == [0, 1, 2]
    period = int(1e9 / src.rate_hz)
    assert frames[1].stamp_ns - frames[0].stamp_ns == period
    assert frames[0].depth_mm.dtype.name == "uint16" and frames[0].color.shape[2] == 3


def test_lagging_reader_skips_frames_instead_of_slowing_the_scene() -> None:
    src, clock = make()
    src.start()
    src.read(1.0)
    clock.ns += int(0.2e9)  # rendering or publishing took 200 ms
    f = src.read(1.0)
    assert f.truth.index == 6 and src.skipped == 5


def test_timeout_returns_none_and_end_without_loop_finishes() -> None:
    src, clock = make(loop=False)
    src.start()
    src.read(1.0)
    assert src.read(0.001) is None
    clock.ns += int(src.simulator.num_frames / src.rate_hz * 1e9)
    assert src.read(1.0) is None and src.finished


def test_loop_restarts_at_frame_zero() -> None:
    src, clock = make(loop=True)
    src.start()
    src.read(1.0)
    clock.ns += int(src.simulator.num_frames / src.rate_hz * 1e9)
    f = src.read(1.0)
    assert f.truth.index == 0


def test_read_before_start_is_an_error() -> None:
    src, _ = make()
    with pytest.raises(SourceError, match="before start"):
        src.read(0.1)
