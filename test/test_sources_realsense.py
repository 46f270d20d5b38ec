"""RealSenseSource without hardware: frames fed through a pyrealsense2 software_device.

The source runs its normal path (sensor open/start with a frame callback, pairing, composite
frameset, rs.align to colour, conversion, clock mapping); only the device comes from a factory.
Config and clock-mapping tests need no pyrealsense2. Without pyrealsense2 (it needs libusb-1.0 at
load time) the device tests skip, except under MINEBL_REQUIRE_ROS=1 (`make test`), where the
module fails to import.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections import deque

import numpy as np
import pytest

from minebl_ros.sources.base import FrameSource, SourceError
from minebl_ros.sources.realsense import (
    ContextDevices,
    DeviceClock,
    RealSenseConfig,
    RealSenseConfigError,
    RealSenseSource,
)

try:
    import pyrealsense2 as rs
except ImportError as exc:  # pragma: no cover - depends on the machine
    if os.environ.get("MINEBL_REQUIRE_ROS") == "1":
        raise ImportError(
            f"MINEBL_REQUIRE_ROS=1 but pyrealsense2 cannot be imported ({exc}); "
            "`make venv` installs it and libusb-1.0-0"
        ) from exc
    rs = None
    RS_MISSING = str(exc)
else:
    RS_MISSING = ""

needs_rs = pytest.mark.skipif(rs is None, reason=f"pyrealsense2 cannot be imported: {RS_MISSING}")

SMALL = (424, 240)
HW = "hardware_clock"


# -- configuration ---------------------------------------------------------------------------------
def test_config_defaults_and_modes():
    c = RealSenseConfig()
    assert (c.width, c.height, c.fps, c.serial) == (848, 480, 30, "")
    assert c.exposure_us == 0 and c.emitter_enabled and c.laser_power is None and not c.enable_infra
    assert RealSenseConfig(width=1280, height=720).width == 1280
    assert RealSenseConfig(serial="  123  ").serial == "123"
    assert "any" in c.wanted and "'123'" in RealSenseConfig(serial="123").wanted


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        (dict(width=800, height=600), "800x600"),
        (dict(fps=25), "fps"),
        (dict(width=1280, height=720, fps=60), "1280x720"),
        (dict(exposure_us=-1), "exposure_us"),
        (dict(exposure_us=200_000), "exposure_us"),
        (dict(color_exposure_us=-5), "color_exposure_us"),
        (dict(laser_power=-1.0), "laser_power"),
        (dict(laser_power=float("nan")), "laser_power"),
        (dict(laser_power=150.0, emitter_enabled=False), "emitter_enabled"),
        (dict(timeout_s=0.0), "timeout_s"),
        (dict(reconnect_initial_s=-1.0), "reconnect_initial_s"),
        (dict(reconnect_initial_s=5.0, reconnect_max_s=1.0), "reconnect_max_s"),
        (dict(serial=123), "serial"),
    ],
)
def test_config_rejects(kwargs, words):
    with pytest.raises(RealSenseConfigError, match=words) as err:
        RealSenseConfig(**kwargs)
    assert isinstance(err.value, SourceError) and isinstance(err.value, ValueError)


# -- device clock -> host clock --------------------------------------------------------------------
def test_clock_hardware_domain_takes_minimum_delay():
    rng = np.random.default_rng(3)
    clock = DeviceClock(window_s=10.0)
    base = 1_700_000_000_000_000_000
    delays = rng.uniform(2e6, 30e6, 200).astype(np.int64)  # 2 to 30 ms transport + pick-up
    stamps, arrivals = [], []
    for i, d in enumerate(delays):
        dev_ms = 1000.0 + i * 1000.0 / 30
        arrival = base + int(dev_ms * 1e6) + int(d)
        stamps.append(clock.map(dev_ms, HW, arrival))
        arrivals.append(arrival)
        # the stamp is device time plus the smallest delay seen so far
        assert abs(stamps[-1] - (base + int(round(dev_ms * 1e6)) + int(delays[: i + 1].min()))) <= 1
    stamps, arrivals = np.array(stamps), np.array(arrivals)
    assert np.all(np.diff(stamps) > 0)
    assert np.all(stamps <= arrivals)
    assert np.all(arrivals - stamps < 30e6)
    # once the minimum is found the spacing is the device's, not the jittery arrival's
    late = np.diff(stamps[100:]) / 1e6
    assert np.allclose(late, 1000 / 30, atol=1e-3) or delays[100:].min() < delays[:100].min()


def test_clock_window_follows_drift_and_resets_on_device_clock_jump():
    clock = DeviceClock(window_s=1.0)
    base = 10**18
    # device clock 100 ppm slow: the true offset grows; a 1 s window keeps up with it
    for i in range(300):
        dev_ms = i * 10.0
        host = base + int(i * 10e6 * 1.0001) + 1_000_000
        s = clock.map(dev_ms, HW, host)
    # stamp = capture + (constant) delay, lagging by the drift over one window (0.1 ms) at most
    assert 0 <= host - s <= 110_000
    # device restarts its clock at 0: estimate resets, stamps stay increasing and near host time
    host2 = host + 33_000_000
    s2 = clock.map(0.0, HW, host2)
    assert s2 > s and s2 == host2


def test_clock_host_domains_used_directly_when_plausible():
    clock = DeviceClock()
    now = time.time_ns()
    dev_ms = (now - 5_000_000) / 1e6
    assert clock.map(dev_ms, "global_time", now) == int(round(dev_ms * 1e6))
    assert clock.map(dev_ms + 33.3, "system_time", now + 34_000_000) == int(round((dev_ms + 33.3) * 1e6))


def test_clock_host_domain_far_off_is_mapped_by_offset(caplog):
    clock = DeviceClock()
    now = time.time_ns()
    with caplog.at_level(logging.WARNING, logger="minebl_ros.sources.realsense"):
        s = clock.map(1000.0, "global_time", now)
    assert s == now and "mapping them by offset" in caplog.text


def test_clock_never_goes_back():
    clock = DeviceClock()
    a = clock.map(5000.0, HW, 10**18)
    clock.reset()
    b = clock.map(10.0, HW, 10**18 - 10**9)  # new device, host clock stepped back
    assert b > a


# -- a software RealSense --------------------------------------------------------------------------
class SoftCamera:
    """A software_device shaped like a D455: 'Stereo Module' (depth z16, infra1 y8), 'RGB Camera'."""

    def __init__(
        self,
        size=SMALL,
        fps=30,
        depth_units=0.001,
        serial="SW0455",
        coeffs=(0.0,) * 5,
        model=None,
        infra=False,
        options=False,
    ):
        self.w, self.h = size
        self.fps = fps
        self.dev = rs.software_device()
        self.dev.register_info(rs.camera_info.name, "Intel RealSense D455 (software)")
        self.dev.register_info(rs.camera_info.serial_number, serial)
        self.depth = self.dev.add_sensor("Stereo Module")
        self.color = self.dev.add_sensor("RGB Camera")
        self.depth.add_read_only_option(rs.option.depth_units, depth_units)
        if options:
            self.depth.add_option(rs.option.emitter_enabled, option_range(0, 1, 1, 1), True)
            self.depth.add_option(rs.option.laser_power, option_range(0, 360, 30, 150), True)
            for s, hi in ((self.depth, 165000), (self.color, 10000)):
                s.add_option(rs.option.enable_auto_exposure, option_range(0, 1, 1, 1), True)
                s.add_option(rs.option.exposure, option_range(1, hi, 1, 100), True)
        self.intr = rs.intrinsics()
        self.intr.width, self.intr.height = self.w, self.h
        self.intr.fx, self.intr.fy = 0.5 * self.w, 0.5 * self.w + 1.25
        self.intr.ppx, self.intr.ppy = self.w / 2 - 0.5 + 1.5, self.h / 2 - 0.5 - 0.75
        self.intr.model = model if model is not None else rs.distortion.brown_conrady
        self.intr.coeffs = list(coeffs)
        self.dp = self.depth.add_video_stream(self._stream(rs.stream.depth, 0, 1, rs.format.z16, 2))
        self.cp = self.color.add_video_stream(self._stream(rs.stream.color, 0, 2, rs.format.rgb8, 3))
        self.ip = None
        if infra:
            self.ip = self.depth.add_video_stream(self._stream(rs.stream.infrared, 1, 3, rs.format.y8, 1))
        ident = rs.extrinsics()
        ident.rotation, ident.translation = [1, 0, 0, 0, 1, 0, 0, 0, 1], [0, 0, 0]
        self.dp.register_extrinsics_to(self.cp, ident)
        if self.ip is not None:
            self.ip.register_extrinsics_to(self.cp, ident)
        self._keep: deque = deque(maxlen=64)  # pixel buffers outlive the frames that point at them
        self.n = 0

    def _stream(self, kind, index, uid, fmt, bpp):
        v = rs.video_stream()
        v.type, v.index, v.uid, v.fmt, v.bpp = kind, index, uid, fmt, bpp
        v.width, v.height, v.fps, v.intrinsics = self.w, self.h, self.fps, self.intr
        return v

    def _send(self, sensor, profile, pixels, bpp, ts_ms, domain):
        pixels = np.ascontiguousarray(pixels)
        self._keep.append(pixels)
        f = rs.software_video_frame()
        f.pixels, f.stride, f.bpp = pixels, self.w * bpp, bpp
        f.timestamp, f.domain, f.frame_number = ts_ms, getattr(rs.timestamp_domain, domain), self.n
        f.profile = profile.as_video_stream_profile()
        sensor.on_video_frame(f)

    def push(self, depth, color, ts_ms=None, domain=HW, infra=None, skip_depth=False):
        ts_ms = 1000.0 + self.n * 1000.0 / self.fps if ts_ms is None else ts_ms
        if not skip_depth:
            self._send(self.depth, self.dp, depth, 2, ts_ms, domain)
        if infra is not None:
            self._send(self.depth, self.ip, infra, 1, ts_ms, domain)
        self._send(self.color, self.cp, color, 3, ts_ms, domain)
        self.n += 1
        return ts_ms


def option_range(lo, hi, step, default):
    # by attribute: rs.option_range(min, max, step, default) stores its 3rd argument as the default
    r = rs.option_range()
    r.min, r.max, r.step, r.default = lo, hi, step, default
    return r


def pattern(w, h, seed=0):
    """Colour with structure in every channel; depth: 2 m wall with a 1.2 m patch (a known target)."""
    yy, xx = np.mgrid[:h, :w]
    color = np.stack([(xx * 7) % 256, (yy * 5) % 256, (xx + yy + seed) % 256], axis=-1).astype(np.uint8)
    depth = np.full((h, w), 2000, np.uint16)
    depth[h // 4 : h // 2, w // 3 : w // 2] = 1200
    depth[:4, :] = 0  # no reading stays no reading
    return color, depth


def config(size=SMALL, **kw):
    return RealSenseConfig(width=size[0], height=size[1], **kw)


def source_for(cam, **kw):
    return RealSenseSource(config((cam.w, cam.h), **kw), device_factory=lambda: cam.dev)


def read_pushed(src, cam, depth, color, timeout=2.0, **push):
    cam.push(depth, color, **push)
    frame = src.read(timeout)
    assert frame is not None, "no frame read back"
    return frame


def near_input(out, inp):
    """Each valid aligned pixel equals the input at that pixel or one of its 8 neighbours."""
    h, w = inp.shape
    pad = np.pad(inp, 1, mode="edge")
    ok = np.zeros(out.shape, bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            ok |= out == pad[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
    return ok | (out == 0)


# -- round trip ------------------------------------------------------------------------------------
@needs_rs
@pytest.mark.parametrize("size", [SMALL, (848, 480)])
def test_colour_depth_round_trip(size):
    cam = SoftCamera(size)
    src: FrameSource = source_for(cam)
    assert src.rate_hz == 30.0
    src.start()
    try:
        color, depth = pattern(*size)
        f = read_pushed(src, cam, depth, color)
        assert f.color.shape == (size[1], size[0], 3) and f.color.dtype == np.uint8
        assert np.array_equal(f.color, color)
        assert f.depth_mm.shape == (size[1], size[0]) and f.depth_mm.dtype == np.uint16
        assert f.infra is None and f.truth is None
        # Alignment keeps geometry (identical intrinsics, identity extrinsics), to within a pixel:
        # librealsense's align is no bit-exact identity even then. Rounding of the projected pixel
        # corners leaves a few whole rows/columns of holes (0) and, keeping the nearer depth where
        # two pixels land on one, spreads an edge by up to one pixel.
        valid = f.depth_mm > 0
        assert not valid[:3].any()  # fed zeros stay zeros (row 3 may take row 4's depth)
        assert valid[4:].mean() > 0.95
        assert near_input(f.depth_mm, depth).all()
        assert (f.depth_mm[valid] == depth[valid]).mean() > 0.98
        fed = depth == 1200
        out = f.depth_mm == 1200
        grown = np.zeros_like(fed)
        grown[1:-1, 1:-1] = fed[1:-1, 1:-1] | fed[:-2, 1:-1] | fed[2:, 1:-1] | fed[1:-1, :-2] | fed[1:-1, 2:]
        grown |= np.roll(np.roll(fed, 1, 0), 1, 1) | np.roll(np.roll(fed, -1, 0), -1, 1)
        assert not (out & ~grown).any()  # the patch does not move
        assert out[fed].mean() > 0.95  # and keeps its pixels but for hole lines
        a, b = np.argwhere(out), np.argwhere(fed)
        assert np.abs(a.min(0) - b.min(0)).max() <= 1 and np.abs(a.max(0) - b.max(0)).max() <= 1
        assert np.abs(a.mean(0) - b.mean(0)).max() < 1.0
    finally:
        src.stop()


@needs_rs
@pytest.mark.parametrize("units", [0.001, 0.0001, 0.0025])
def test_depth_scale_to_millimetres(units):
    cam = SoftCamera(depth_units=units)
    src = source_for(cam)
    src.start()
    try:
        w, h = SMALL
        z16 = np.full((h, w), 12345, np.uint16)
        z16[: h // 2] = 0
        z16[h // 2 :, : w // 2] = 30001
        f = read_pushed(src, cam, z16, pattern(w, h)[0])
        scale = src.depth_scale
        assert scale == pytest.approx(units, rel=1e-6)
        expect = np.minimum(np.rint(z16 * scale * 1000.0), 65535).astype(np.uint16)
        valid = f.depth_mm > 0
        assert valid[h // 2 :].mean() > 0.9 and not valid[: h // 2 - 1].any()
        assert np.array_equal(f.depth_mm[valid], expect[valid])
        exact = valid & (z16 * units * 1000 < 65535)  # beyond 65.535 m it saturates
        assert np.abs(f.depth_mm[exact] - z16[exact] * units * 1000).max() <= 0.5 + 1e-6 * 65535
    finally:
        src.stop()


@needs_rs
def test_intrinsics_from_colour_profile():
    coeffs = (0.11, -0.052, 0.0012, -0.0007, 0.013)
    cam = SoftCamera(coeffs=coeffs, model=rs.distortion.inverse_brown_conrady)
    src = source_for(cam)
    src.start()
    try:
        color, depth = pattern(*SMALL)
        f = read_pushed(src, cam, depth, color)
        k = f.intrinsics
        assert k is src.intrinsics
        assert (k.width, k.height) == SMALL
        assert (k.fx, k.fy, k.cx, k.cy) == pytest.approx((cam.intr.fx, cam.intr.fy, cam.intr.ppx, cam.intr.ppy))
        assert k.distortion == pytest.approx(coeffs, rel=1e-6)
    finally:
        src.stop()


@needs_rs
def test_non_plumb_bob_model_is_refused():
    cam = SoftCamera(model=rs.distortion.kannala_brandt4)
    with pytest.raises(SourceError, match="plumb-bob"):
        source_for(cam).start()


@needs_rs
def test_infrared_passes_through():
    cam = SoftCamera(infra=True)
    src = source_for(cam, enable_infra=True)
    src.start()
    try:
        color, depth = pattern(*SMALL)
        ir = (np.arange(SMALL[0] * SMALL[1]) % 251).astype(np.uint8).reshape(SMALL[1], SMALL[0])
        f = read_pushed(src, cam, depth, color, infra=ir)
        assert f.infra is not None and f.infra.dtype == np.uint8 and np.array_equal(f.infra, ir)
        # a colour+depth set without its infrared frame is not delivered
        cam.push(depth, color)
        assert src.read(0.2) is None
    finally:
        src.stop()


@needs_rs
def test_pairs_by_timestamp_and_returns_newest():
    cam = SoftCamera()
    src = source_for(cam)
    src.start()
    try:
        c0, d0 = pattern(*SMALL, seed=0)
        c1, d1 = pattern(*SMALL, seed=1)
        cam.push(d0, c0, skip_depth=True)  # colour without depth: never delivered
        assert src.read(0.1) is None
        cam.push(d0, c0)
        cam.push(d1, c1)  # two complete sets queued: the newest comes out, the older is dropped
        f = src.read(1.0)
        assert f is not None and np.array_equal(f.color, c1)
        assert src.read(0.1) is None
        assert src.dropped >= 1
    finally:
        src.stop()


# -- time ------------------------------------------------------------------------------------------
@needs_rs
def test_hardware_timestamps_map_to_host_clock():
    cam = SoftCamera()
    host = {"now": 0}
    src = RealSenseSource(config(), device_factory=lambda: cam.dev, clock=lambda: host["now"])
    src.start()
    try:
        base = time.time_ns()
        color, depth = pattern(*SMALL)
        delays = [9, 4, 7, 3, 12, 3, 5, 8]  # ms after capture
        stamps = []
        for i, d in enumerate(delays):
            ts = 1000.0 + i * 1000.0 / 30
            host["now"] = base + int(ts * 1e6) + d * 1_000_000
            f = read_pushed(src, cam, depth, color, ts_ms=ts)
            stamps.append(f.stamp_ns)
            expect = base + int(round(ts * 1e6)) + min(delays[: i + 1]) * 1_000_000
            assert abs(f.stamp_ns - expect) <= 1
            assert f.stamp_ns <= host["now"]
        assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))
    finally:
        src.stop()


@needs_rs
def test_real_clock_stamps_monotonic_and_near_host_time():
    cam = SoftCamera()
    src = source_for(cam)
    src.start()
    try:
        color, depth = pattern(*SMALL)
        stamps = []
        for _ in range(6):
            f = read_pushed(src, cam, depth, color)  # hardware_clock from 1000 ms
            stamps.append(f.stamp_ns)
            assert 0 <= time.time_ns() - f.stamp_ns < 500_000_000
        assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))
    finally:
        src.stop()
    # global_time frames (librealsense's host-mapped device clock, the D400 default) keep their stamp
    cam = SoftCamera()
    src = source_for(cam)
    src.start()
    try:
        for _ in range(3):
            ts = time.time_ns() / 1e6 - 20.0
            f = read_pushed(src, cam, depth, color, ts_ms=ts, domain="global_time")
            assert f.stamp_ns == int(round(ts * 1e6))
    finally:
        src.stop()


@needs_rs
def test_read_without_frames_returns_none_within_timeout():
    cam = SoftCamera()
    src = source_for(cam)
    src.start()
    try:
        t0 = time.monotonic()
        assert src.read(0.25) is None
        assert 0.2 <= time.monotonic() - t0 < 0.6
        assert src.connected and src.losses == 0
    finally:
        src.stop()


# -- devices missing, lost and back ----------------------------------------------------------------
@needs_rs
def test_no_device_raises_naming_serial():
    # the real context of this machine: no RealSense is attached in CI
    if len(ContextDevices().context.query_devices()) > 0:
        pytest.skip("a RealSense device is attached")
    with pytest.raises(SourceError, match=r"no RealSense device found \(serial '123456789'\)"):
        RealSenseSource(RealSenseConfig(serial="123456789")).start()
    with pytest.raises(SourceError, match=r"no RealSense device found \(serial: any\)"):
        RealSenseSource(RealSenseConfig()).start()


@needs_rs
def test_factory_failure_is_a_source_error():
    def broken():
        raise OSError("usb exploded")

    with pytest.raises(SourceError, match="usb exploded"):
        RealSenseSource(RealSenseConfig(serial="42"), device_factory=broken).start()
    with pytest.raises(SourceError, match=r"no RealSense device found \(serial '42'\)"):
        RealSenseSource(RealSenseConfig(serial="42"), device_factory=lambda: None).start()


@needs_rs
def test_missing_stream_mode_is_named():
    cam = SoftCamera(SMALL)
    src = RealSenseSource(RealSenseConfig(), device_factory=lambda: cam.dev)  # wants 848x480
    with pytest.raises(SourceError, match=r"no color rgb8 848x480@30 stream \(it offers: 424x240@30\)"):
        src.start()


@needs_rs
def test_options_applied_and_checked():
    cam = SoftCamera(options=True)
    src = source_for(cam, emitter_enabled=False, exposure_us=8500, color_exposure_us=10_000)
    src.start()
    src.stop()
    assert cam.depth.get_option(rs.option.emitter_enabled) == 0
    assert cam.depth.get_option(rs.option.enable_auto_exposure) == 0
    assert cam.depth.get_option(rs.option.exposure) == 8500
    assert cam.color.get_option(rs.option.enable_auto_exposure) == 0
    assert cam.color.get_option(rs.option.exposure) == 100  # 100 us units
    src = source_for(cam, laser_power=90.0)
    src.start()
    src.stop()
    assert cam.depth.get_option(rs.option.emitter_enabled) == 1
    assert cam.depth.get_option(rs.option.laser_power) == 90
    assert cam.depth.get_option(rs.option.enable_auto_exposure) == 1
    with pytest.raises(
        SourceError, match=r"SW0455 Stereo Module: Laser Power = 400 outside the device's range 0\.\.360$"
    ):
        source_for(cam, laser_power=400.0).start()


@needs_rs
def test_unsupported_requested_option_warns(caplog):
    cam = SoftCamera()  # no options at all
    src = source_for(cam, exposure_us=5000)
    with caplog.at_level(logging.WARNING, logger="minebl_ros.sources.realsense"):
        src.start()
    src.stop()
    assert "no writable Exposure; left as it is" in caplog.text


class FlakyFactory:
    """Hands out software cameras; `fail` makes the next calls raise as if nothing were plugged in."""

    def __init__(self, serial="SW0455"):
        self.serial = serial
        self.cams: list[SoftCamera] = []
        self.calls: list[float] = []
        self.fail = 0

    def __call__(self):
        self.calls.append(time.monotonic())
        if self.fail > 0:
            self.fail -= 1
            raise SourceError(f"no RealSense device found (serial {self.serial!r})")
        self.cams.append(SoftCamera(serial=self.serial))
        return self.cams[-1].dev


def read_until(src, cond, limit=5.0):
    t_end = time.monotonic() + limit
    while time.monotonic() < t_end:
        f = src.read(0.02)
        if cond(f):
            return f
    raise AssertionError("condition not reached")


@needs_rs
def test_frames_stop_then_device_comes_back_with_backoff(caplog):
    fac = FlakyFactory()
    src = RealSenseSource(config(timeout_s=0.3, reconnect_initial_s=0.05, reconnect_max_s=0.2), device_factory=fac)
    color, depth = pattern(*SMALL)
    src.start()
    try:
        f1 = read_pushed(src, fac.cams[0], depth, color)
        fac.fail = 4  # the camera vanishes: frames stop, reopening fails four times
        with caplog.at_level(logging.INFO, logger="minebl_ros.sources.realsense"):
            t0 = time.monotonic()
            assert src.read(0.1) is None  # nothing arrives, not yet declared lost
            read_until(src, lambda _f: len(fac.cams) == 2, limit=5.0)
        assert time.monotonic() - t0 >= 0.3
        assert src.losses == 1 and src.reconnects == 1 and src.reconnect_attempts == 5
        gaps = np.diff(fac.calls[1:])  # between reopen attempts: 0.1, 0.2, 0.2, 0.2 (doubling, capped)
        assert gaps == pytest.approx([0.1, 0.2, 0.2, 0.2], abs=0.06)
        assert "lost: no frames for 0.3 s" in caplog.text
        assert caplog.text.count("reconnect attempt") == 4 and "reconnected after 5 attempt" in caplog.text
        f2 = read_pushed(src, fac.cams[1], depth, color)
        assert np.array_equal(f2.color, color) and f2.stamp_ns > f1.stamp_ns
    finally:
        src.stop()


@needs_rs
def test_device_removed_event_triggers_reconnect():
    fac = FlakyFactory()
    src = RealSenseSource(config(reconnect_initial_s=0.05, reconnect_max_s=0.1), device_factory=fac)
    color, depth = pattern(*SMALL)
    src.start()
    try:
        read_pushed(src, fac.cams[0], depth, color)

        class Removed:  # what rs.context's devices-changed callback passes (event_information)
            def __init__(self, dev):
                self.dev = dev

            def was_removed(self, dev):
                return dev is self.dev

            def get_new_devices(self):
                return []

        src._on_devices_changed(Removed(object()))  # another device: ignored
        assert src.connected
        src._on_devices_changed(Removed(src._device))
        t0 = time.monotonic()
        assert src.read(0.01) is None and not src.connected and src.losses == 1
        read_until(src, lambda _f: src.connected, limit=2.0)
        assert time.monotonic() - t0 >= 0.04 and len(fac.cams) == 2
        read_pushed(src, fac.cams[1], depth, color)
        src.device_removed()  # the public way, from any thread
        assert src.read(0.01) is None and src.losses == 2
    finally:
        src.stop()


@needs_rs
def test_wait_for_device_at_start():
    fac = FlakyFactory()
    fac.fail = 2
    src = RealSenseSource(
        config(wait_for_device=True, reconnect_initial_s=0.05, reconnect_max_s=0.1), device_factory=fac
    )
    src.start()  # no device: does not raise
    try:
        assert not src.connected and src.read(0.01) is None
        read_until(src, lambda _f: src.connected, limit=2.0)
        assert len(fac.calls) == 3 and src.reconnect_attempts == 2
        color, depth = pattern(*SMALL)
        assert np.array_equal(read_pushed(src, fac.cams[0], depth, color).color, color)
    finally:
        src.stop()


@needs_rs
def test_stop_wakes_a_blocked_reader_and_read_after_stop_fails():
    cam = SoftCamera()
    src = source_for(cam)
    src.start()
    out = []
    t = threading.Thread(target=lambda: out.append(src.read(5.0)))
    t.start()
    time.sleep(0.1)
    src.stop()
    t.join(2.0)
    assert not t.is_alive() and out == [None]
    with pytest.raises(SourceError, match="before start"):
        src.read(0.01)
    # a stopped source's sensors are closed: the device can be opened again
    src2 = source_for(cam)
    src2.start()
    try:
        color, depth = pattern(*SMALL)
        assert read_pushed(src2, cam, depth, color) is not None
    finally:
        src2.stop()
