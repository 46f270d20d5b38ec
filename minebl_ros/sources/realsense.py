"""RealSense D455 frame source through pyrealsense2 (ROS-free).

Colour (rgb8) and depth (z16, optionally the left infrared imager, y8) are started on the device's
sensors with a frame callback; colour and depth are paired here by device timestamp, put into one
composite frameset and aligned with ``rs.align(rs.stream.color)``, so depth comes out in the colour
camera's geometry, as realsense-ros's ``aligned_depth_to_color`` topics. The same code runs for a
real camera and for a ``pyrealsense2.software_device`` fed by tests: only the device factory differs.

Why not ``rs.pipeline`` or ``rs.syncer``: a pipeline cannot take a software device, and a syncer
fed by a software device drops or fails to pair depth frames depending on the timestamps' values
(measured with pyrealsense2 2.59: pairs stop after the first set when device time starts at 1000 ms
in the hardware_clock domain; its default queue of one frameset also drops a partial set). Pairing in
Python costs nothing at 30 Hz and records each frame's host arrival time, which the clock mapping needs.

Time: every frame carries a device timestamp (ms) and its domain. ``global_time`` (librealsense's
own host-mapped device clock, the default on D400) and ``system_time`` are already in the host
clock's epoch and are used as they are when they lie within a second of the host clock; otherwise
(``hardware_clock``, or host-domain stamps that are far off) the stamp is device time plus an offset
estimate: the minimum of (host arrival - device time) over a sliding window, since transport delay
is positive and its minimum is the least-delayed frame. Stamps are strictly increasing and never
later than the frame's host arrival. A device clock that goes back (wrap, reset, reconnect) resets
the estimate. Host time is ``time.time_ns()``, the ROS clock's epoch without simulated time.

Connection: ``start()`` opens the device or raises ``SourceError("no RealSense device found (serial
...)")``; with ``wait_for_device=True`` it returns and ``read()`` keeps trying instead. When the
device goes away (no frame for ``timeout_s``, a librealsense error, or the context's devices-changed
callback reporting it removed) ``read()`` returns None, the sensors are closed and the device is
opened again with exponential back-off from ``reconnect_initial_s`` up to ``reconnect_max_s``; a
matching device being plugged in cuts the wait short. Configuration faults found on the device (no
such stream mode, an option value out of the device's range) are SourceErrors too.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from minebl_ros.core.camera_model import CameraIntrinsics, CameraModelError
from minebl_ros.sources.base import CameraFrame, SourceError

log = logging.getLogger(__name__)

# Stream modes the D455 offers for both colour and depth (so aligned depth keeps the colour size).
D455_MODES = ((1280, 720), (848, 480), (640, 480), (640, 360), (424, 240))
D455_FPS = (5, 15, 30, 60)
# Stereo-module exposure is in microseconds (1..165000 on the D455); the RGB camera's in 100 us units.
MAX_EXPOSURE_US = 165_000
COLOR_EXPOSURE_UNIT_US = 100.0

DeviceFactory = Callable[[], Any]
"""Returns an opened-for-use ``rs.device`` (a real one or a ``software_device``); raises SourceError if none."""


class RealSenseConfigError(SourceError, ValueError):
    """A RealSenseConfig value out of range."""


def _rs():
    try:
        import pyrealsense2 as rs
    except ImportError as exc:  # the wheel needs libusb-1.0 at load time
        raise SourceError(
            f"pyrealsense2 cannot be imported ({exc}); install it (requirements.txt) and libusb-1.0-0"
        ) from exc
    return rs


@dataclass(frozen=True)
class RealSenseConfig:
    """What to open and how.

    serial: device serial number, '' for the first device found. width, height, fps: colour and
    depth mode (one of D455_MODES / D455_FPS). enable_infra: also stream the left infrared imager
    (y8, depth-camera geometry, not aligned). emitter_enabled: the IR dot projector. laser_power:
    projector power in mW (None keeps the device's). exposure_us: stereo-module (depth and IR)
    exposure in microseconds, 0 = auto. color_exposure_us: RGB exposure in microseconds (the
    device's unit is 100 us), 0 = auto. timeout_s: no frame for this long means the device is lost.
    reconnect_initial_s, reconnect_max_s: back-off between attempts to open it again.
    wait_for_device: start() without a device keeps trying instead of raising.
    """

    serial: str = ""
    width: int = 848
    height: int = 480
    fps: int = 30
    enable_infra: bool = False
    emitter_enabled: bool = True
    laser_power: float | None = None
    exposure_us: int = 0
    color_exposure_us: int = 0
    timeout_s: float = 2.0
    reconnect_initial_s: float = 0.5
    reconnect_max_s: float = 10.0
    wait_for_device: bool = False

    def __post_init__(self) -> None:
        def bad(msg: str) -> RealSenseConfigError:
            return RealSenseConfigError(f"RealSenseConfig: {msg}")

        if not isinstance(self.serial, str):
            raise bad(f"serial must be a string, got {self.serial!r}")
        object.__setattr__(self, "serial", self.serial.strip())
        if (self.width, self.height) not in D455_MODES:
            modes = ", ".join(f"{w}x{h}" for w, h in D455_MODES)
            raise bad(f"{self.width}x{self.height} is not a D455 colour+depth mode ({modes})")
        if self.fps not in D455_FPS:
            raise bad(f"fps must be one of {D455_FPS}, got {self.fps}")
        if self.width == 1280 and self.fps > 30:
            raise bad(f"1280x720 runs at most at 30 fps on the D455, got {self.fps}")
        if not 0 <= self.exposure_us <= MAX_EXPOSURE_US:
            raise bad(f"exposure_us must be 0 (auto) to {MAX_EXPOSURE_US}, got {self.exposure_us}")
        if not 0 <= self.color_exposure_us <= 10_000 * COLOR_EXPOSURE_UNIT_US:
            raise bad(f"color_exposure_us must be 0 (auto) to 1000000, got {self.color_exposure_us}")
        if self.laser_power is not None:
            if not np.isfinite(self.laser_power) or self.laser_power < 0:
                raise bad(f"laser_power must be a non-negative number of mW or None, got {self.laser_power}")
            if not self.emitter_enabled and self.laser_power > 0:
                raise bad("laser_power > 0 contradicts emitter_enabled=False")
        for name in ("timeout_s", "reconnect_initial_s", "reconnect_max_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise bad(f"{name} must be positive, got {v}")
        if self.reconnect_max_s < self.reconnect_initial_s:
            raise bad(
                f"reconnect_max_s ({self.reconnect_max_s}) is below reconnect_initial_s ({self.reconnect_initial_s})"
            )

    @property
    def wanted(self) -> str:
        """The device looked for, for messages."""
        return f"serial {self.serial!r}" if self.serial else "serial: any"


class DeviceClock:
    """Maps device timestamps (ms, with their domain) to host-epoch nanoseconds.

    Host domains (global_time, system_time) within host_tolerance_s of the arrival time are taken
    as they are; anything else goes through offset = min over window_s of (arrival - device time).
    Output stamps strictly increase, also across reset() (a new device or a device clock jump).
    """

    HOST_DOMAINS = ("global_time", "system_time")

    def __init__(self, window_s: float = 10.0, host_tolerance_s: float = 1.0) -> None:
        self._window_ns = int(window_s * 1e9)
        self._tol_ns = int(host_tolerance_s * 1e9)
        self._mins: deque[tuple[int, int]] = deque()  # (arrival_ns, offset_ns), offsets increasing
        self._last_device_ns: int | None = None
        self._last_stamp = -1
        self._warned_domain: set[str] = set()

    def reset(self) -> None:
        self._mins.clear()
        self._last_device_ns = None

    @property
    def offset_ns(self) -> int | None:
        return self._mins[0][1] if self._mins else None

    def map(self, device_ms: float, domain: str, arrival_ns: int) -> int:
        device_ns = int(round(device_ms * 1e6))
        stamp = None
        if domain in self.HOST_DOMAINS:
            if abs(arrival_ns - device_ns) <= self._tol_ns:
                stamp = device_ns
            elif domain not in self._warned_domain:
                self._warned_domain.add(domain)
                log.warning(
                    "RealSense %s timestamps are %.3f s from host time; mapping them by offset",
                    domain,
                    (arrival_ns - device_ns) / 1e9,
                )
        if stamp is None:
            if self._last_device_ns is not None and device_ns < self._last_device_ns - 1_000_000:
                log.info(
                    "RealSense device clock went back by %.3f s; offset estimate reset",
                    (self._last_device_ns - device_ns) / 1e9,
                )
                self._mins.clear()
            self._last_device_ns = device_ns
            offset = arrival_ns - device_ns
            while self._mins and self._mins[-1][1] >= offset:
                self._mins.pop()
            self._mins.append((arrival_ns, offset))
            while self._mins[0][0] < arrival_ns - self._window_ns:
                self._mins.popleft()
            stamp = device_ns + self._mins[0][1]
        stamp = max(stamp, self._last_stamp + 1)
        self._last_stamp = stamp
        return stamp


class ContextDevices:
    """The default device factory: a device of an ``rs.context`` chosen by serial ('' = first)."""

    def __init__(self, serial: str = "") -> None:
        self.serial = serial
        self.context = _rs().context()

    def __call__(self):
        rs = _rs()
        found = []
        for dev in self.context.query_devices():
            sn = dev.get_info(rs.camera_info.serial_number) if dev.supports(rs.camera_info.serial_number) else ""
            if not self.serial or sn == self.serial:
                return dev
            found.append(sn)
        wanted = f"serial {self.serial!r}" if self.serial else "serial: any"
        others = f"; attached: {', '.join(found)}" if found else ""
        raise SourceError(f"no RealSense device found ({wanted}){others}")

    def matches(self, dev) -> bool:
        rs = _rs()
        if not self.serial:
            return True
        return dev.supports(rs.camera_info.serial_number) and dev.get_info(rs.camera_info.serial_number) == self.serial


@dataclass
class _Arrived:
    frame: Any
    device_ms: float
    arrival_ns: int


class RealSenseSource:
    """A FrameSource on a RealSense device; see the module docstring for timing and reconnection.

    device_factory: returns the device to open (default: ContextDevices(config.serial), which also
    watches for removal); tests pass one returning a pyrealsense2.software_device. clock: host time in
    ns (default time.time_ns), read when each frame arrives.
    """

    QUEUE = 4  # frames kept per stream while waiting for their partner

    def __init__(
        self,
        config: RealSenseConfig | None = None,
        device_factory: DeviceFactory | None = None,
        clock: Callable[[], int] = time.time_ns,
    ) -> None:
        self.config = config or RealSenseConfig()
        self._factory = device_factory
        self._clock_fn = clock
        self.clock = DeviceClock()
        self._cond = threading.Condition()
        self._started = False
        self._device = None
        self._sensors: list[Any] = []
        self._streams: dict[tuple[int, int], deque[_Arrived]] = {}
        self._removed = False
        self._last_frame = 0.0  # time.monotonic() of the last complete frameset (or of opening)
        self._next_attempt = 0.0
        self._backoff = self.config.reconnect_initial_s
        self._align = None
        self._composer = None
        self._composite_q = None
        self._pending: list[Any] = []
        self.intrinsics: CameraIntrinsics | None = None
        self.depth_scale = 0.001
        self.device_name = ""
        self.device_serial = ""
        # Counters for diagnostics and tests.
        self.frames = 0
        self.dropped = 0
        self.losses = 0
        self.reconnect_attempts = 0
        self.reconnects = 0

    # -- FrameSource -------------------------------------------------------------------------
    @property
    def rate_hz(self) -> float:
        return float(self.config.fps)

    @property
    def connected(self) -> bool:
        return self._device is not None

    def start(self) -> None:
        if self._started:
            return
        if self._factory is None:
            self._factory = ContextDevices(self.config.serial)
        if isinstance(self._factory, ContextDevices):
            self._factory.context.set_devices_changed_callback(self._on_devices_changed)
        self._started = True
        try:
            self._open()
        except SourceError as exc:
            if not self.config.wait_for_device:
                self._started = False
                raise
            log.warning("%s; waiting for it (retry every %.1f s at most)", exc, self.config.reconnect_max_s)
            self._schedule_retry()

    def read(self, timeout: float) -> CameraFrame | None:
        if not self._started:
            raise SourceError("RealSenseSource.read() before start()")
        deadline = time.monotonic() + max(0.0, timeout)
        while self._started:
            now = time.monotonic()
            if self._device is None:
                if now >= self._next_attempt:
                    self._reconnect()
                    continue
                wait = min(deadline, self._next_attempt) - now
                if now >= deadline:
                    return None
                with self._cond:
                    self._cond.wait(wait)
                continue
            with self._cond:
                matched = self._match()
                if matched is None and not self._removed:
                    stale_at = self._last_frame + self.config.timeout_s
                    wait = min(deadline, stale_at) - time.monotonic()
                    if wait > 0:
                        self._cond.wait(wait)
                        matched = self._match()
                removed = self._removed
            if matched is not None:
                try:
                    return self._convert(*matched)
                except RuntimeError as exc:  # librealsense errors are RuntimeErrors
                    self._lose(f"processing a frame failed: {exc}")
                    continue
            if removed:
                self._lose("device removed")
            elif time.monotonic() - self._last_frame >= self.config.timeout_s:
                self._lose(f"no frames for {self.config.timeout_s:g} s")
            elif time.monotonic() >= deadline:
                return None
        return None

    def stop(self) -> None:
        self._started = False
        self._close()
        if isinstance(self._factory, ContextDevices):
            try:
                self._factory.context.set_devices_changed_callback(lambda _info: None)
            except RuntimeError:
                pass
        with self._cond:
            self._cond.notify_all()

    # -- device events -----------------------------------------------------------------------
    def device_removed(self) -> None:
        """Tell the source its device is gone (the context callback does; anyone else may)."""
        with self._cond:
            self._removed = True
            self._cond.notify_all()

    def _on_devices_changed(self, info) -> None:
        dev = self._device
        try:
            if dev is not None and info.was_removed(dev):
                self.device_removed()
            elif dev is None and isinstance(self._factory, ContextDevices):
                if any(self._factory.matches(d) for d in info.get_new_devices()):
                    with self._cond:
                        self._next_attempt = 0.0  # plugged in: try now, not after the back-off
                        self._cond.notify_all()
        except RuntimeError as exc:
            log.debug("devices-changed callback: %s", exc)

    def _on_frame(self, frame) -> None:
        arrival = self._clock_fn()
        try:
            prof = frame.get_profile()
            key = (int(prof.stream_type()), prof.stream_index())
            item = _Arrived(frame, frame.get_timestamp(), arrival)
        except RuntimeError:
            return
        with self._cond:
            q = self._streams.get(key)
            if q is None:  # a stream we did not ask for, or a frame after close
                return
            if len(q) == q.maxlen:
                self.dropped += 1
            q.append(item)
            self._cond.notify_all()

    # -- opening and closing -----------------------------------------------------------------
    def _stream_keys(self):
        rs = _rs()
        keys = [(rs.stream.color, 0, rs.format.rgb8), (rs.stream.depth, 0, rs.format.z16)]
        if self.config.enable_infra:
            keys.append((rs.stream.infrared, 1, rs.format.y8))
        return keys

    def _open(self) -> None:
        rs = _rs()
        cfg = self.config
        try:
            dev = self._factory()
        except SourceError:
            raise
        except Exception as exc:  # a factory or librealsense failing in its own way
            raise SourceError(f"opening RealSense ({cfg.wanted}) failed: {exc}") from exc
        if dev is None:
            raise SourceError(f"no RealSense device found ({cfg.wanted})")
        name = dev.get_info(rs.camera_info.name) if dev.supports(rs.camera_info.name) else "RealSense"
        serial = dev.get_info(rs.camera_info.serial_number) if dev.supports(rs.camera_info.serial_number) else ""
        label = f"{name} {serial}".strip()
        try:
            chosen, roles = self._choose_profiles(dev, label)
            color_sensor, color_prof = roles[rs.stream.color]
            depth_sensor, _ = roles[rs.stream.depth]
            scale = self._depth_scale(depth_sensor, label)
            intr = self._intrinsics(color_prof.as_video_stream_profile().get_intrinsics(), label)
            self._apply_options(depth_sensor, color_sensor, label)
        except SourceError:
            raise
        except RuntimeError as exc:
            raise SourceError(f"{label}: {exc}") from exc
        with self._cond:
            self._streams = {(int(st), idx): deque(maxlen=self.QUEUE) for st, idx, _f in self._stream_keys()}
            self._removed = False
            # The first frameset may take up to two timeouts (a real device starting its streams).
            self._last_frame = time.monotonic() + cfg.timeout_s
        self._pending = []
        self._composite_q = rs.frame_queue(2)
        self._composer = rs.processing_block(self._compose)
        self._composer.start(self._composite_q)
        self._align = rs.align(rs.stream.color)
        started = []
        try:
            for sensor, profiles in chosen:
                sensor.open(profiles)
                started.append(sensor)
                sensor.start(self._on_frame)
        except RuntimeError as exc:
            self._sensors = started
            self._close()
            raise SourceError(f"{label}: starting streams failed: {exc}") from exc
        self._sensors = started
        self._device = dev
        self.device_name, self.device_serial = name, serial
        self.depth_scale = scale
        self.intrinsics = intr
        self.clock.reset()
        self._backoff = cfg.reconnect_initial_s
        log.info(
            "RealSense %s streaming colour+depth %dx%d@%d%s, depth scale %.6g m",
            label,
            cfg.width,
            cfg.height,
            cfg.fps,
            " + infra1" if cfg.enable_infra else "",
            scale,
        )

    def _choose_profiles(self, dev, label: str):
        """The profiles to open, grouped by sensor, and (sensor, profile) per stream type."""
        cfg = self.config
        mode = (cfg.width, cfg.height, cfg.fps)
        sensors = list(dev.query_sensors())
        by_sensor: dict[int, tuple[Any, list[Any]]] = {}
        roles = {}
        for stream, index, fmt in self._stream_keys():
            seen = set()
            hit = None
            for si, sensor in enumerate(sensors):
                for p in sensor.get_stream_profiles():
                    if p.stream_type() != stream or p.format() != fmt:
                        continue
                    vp = p.as_video_stream_profile()
                    seen.add(f"{vp.width()}x{vp.height()}@{p.fps()}")
                    if p.stream_index() == index and (vp.width(), vp.height(), p.fps()) == mode:
                        hit = (si, sensor, p)
                        break
                if hit:
                    break
            want = f"{str(stream).split('.')[-1]} {str(fmt).split('.')[-1]} {cfg.width}x{cfg.height}@{cfg.fps}"
            if hit is None:
                offers = ", ".join(sorted(seen)) or "none"
                raise SourceError(f"{label} has no {want} stream (it offers: {offers})")
            si, sensor, p = hit
            by_sensor.setdefault(si, (sensor, []))[1].append(p)
            roles[stream] = (sensor, p)
        return list(by_sensor.values()), roles

    def _depth_scale(self, sensor, label: str) -> float:
        rs = _rs()
        if sensor.is_depth_sensor():
            scale = sensor.as_depth_sensor().get_depth_scale()
        elif sensor.supports(rs.option.depth_units):
            scale = sensor.get_option(rs.option.depth_units)
        else:
            scale = 0.001
        if not (np.isfinite(scale) and scale > 0):
            raise SourceError(f"{label}: depth scale {scale} is not positive")
        return float(scale)

    @staticmethod
    def _intrinsics(ri, label: str) -> CameraIntrinsics:
        rs = _rs()
        plumb_bob = (
            rs.distortion.none,
            rs.distortion.brown_conrady,
            rs.distortion.inverse_brown_conrady,
            rs.distortion.modified_brown_conrady,
        )
        if ri.model not in plumb_bob:
            raise SourceError(f"{label}: colour distortion model {ri.model} is not plumb-bob (Brown-Conrady)")
        coeffs = tuple(float(c) for c in (list(ri.coeffs) + [0.0] * 5)[:5])
        if ri.model == rs.distortion.none:
            coeffs = (0.0,) * 5
        try:
            return CameraIntrinsics(ri.width, ri.height, ri.fx, ri.fy, ri.ppx, ri.ppy, coeffs)
        except CameraModelError as exc:
            raise SourceError(f"{label}: colour intrinsics unusable: {exc}") from exc

    def _apply_options(self, depth_sensor, color_sensor, label: str) -> None:
        rs = _rs()
        cfg = self.config
        todo = [(depth_sensor, rs.option.emitter_enabled, 1.0 if cfg.emitter_enabled else 0.0, not cfg.emitter_enabled)]
        if cfg.laser_power is not None:
            todo.append((depth_sensor, rs.option.laser_power, float(cfg.laser_power), True))
        for sensor, us, scale in ((depth_sensor, cfg.exposure_us, 1.0), (color_sensor, cfg.color_exposure_us, None)):
            if us == 0:
                todo.append((sensor, rs.option.enable_auto_exposure, 1.0, False))
            else:
                value = float(us) if scale else max(1.0, round(us / COLOR_EXPOSURE_UNIT_US))
                todo.append((sensor, rs.option.enable_auto_exposure, 0.0, True))
                todo.append((sensor, rs.option.exposure, value, True))
        for sensor, opt, value, asked in todo:
            sname = sensor.get_info(rs.camera_info.name) if sensor.supports(rs.camera_info.name) else "sensor"
            if not sensor.supports(opt) or sensor.is_option_read_only(opt):
                (log.warning if asked else log.debug)("%s %s has no writable %s; left as it is", label, sname, opt)
                continue
            r = sensor.get_option_range(opt)
            if not r.min <= value <= r.max:
                raise SourceError(f"{label} {sname}: {opt} = {value:g} outside the device's range {r.min:g}..{r.max:g}")
            sensor.set_option(opt, value)

    def _close(self) -> None:
        sensors, self._sensors = self._sensors, []
        for s in sensors:
            for op in (s.stop, s.close):
                try:
                    op()
                except RuntimeError as exc:  # already stopped, or the device is gone
                    log.debug("closing RealSense sensor: %s", exc)
        with self._cond:
            self._streams = {}
            self._device = None
        self._pending = []
        self._align = self._composer = self._composite_q = None

    def _lose(self, why: str) -> None:
        self.losses += 1
        log.warning("RealSense %s lost: %s; reconnecting", self.device_serial or self.config.wanted, why)
        self._close()
        self._backoff = self.config.reconnect_initial_s
        self._schedule_retry()

    def _schedule_retry(self) -> None:
        self._next_attempt = time.monotonic() + self._backoff
        self._backoff = min(self._backoff * 2.0, self.config.reconnect_max_s)

    def _reconnect(self) -> None:
        self.reconnect_attempts += 1
        try:
            self._open()
        except SourceError as exc:
            delay = self._backoff
            self._schedule_retry()
            log.warning(
                "RealSense reconnect attempt %d failed: %s; next in %.2f s", self.reconnect_attempts, exc, delay
            )
            return
        self.reconnects += 1
        log.info("RealSense %s reconnected after %d attempt(s)", self.device_serial, self.reconnect_attempts)

    # -- pairing and conversion --------------------------------------------------------------
    def _match(self):
        """Newest colour frame with a depth (and infra) frame within half a frame period; under lock."""
        if not self._streams:
            return None
        rs = _rs()
        tol = 500.0 / self.config.fps
        colour = self._streams[(int(rs.stream.color), 0)]
        others = [q for k, q in self._streams.items() if k != (int(rs.stream.color), 0)]
        found = None
        for ci in range(len(colour) - 1, -1, -1):
            c = colour[ci]
            parts = []
            for q in others:
                best = min(q, key=lambda a, c=c: abs(a.device_ms - c.device_ms), default=None)
                if best is None or abs(best.device_ms - c.device_ms) >= tol:
                    break
                parts.append(best)
            else:
                found = (c, parts)
                break
        if found is None:
            return None
        self._last_frame = time.monotonic()
        c, parts = found
        # Everything up to the matched frames is consumed (older sets are stale now).
        while colour and colour[0] is not c:
            colour.popleft()
            self.dropped += 1
        colour.popleft()
        for q, p in zip(others, parts, strict=True):
            while q and q[0] is not p:
                q.popleft()
            q.popleft()
        return c, parts

    def _compose(self, _frame, source) -> None:
        source.frame_ready(source.allocate_composite_frame(self._pending))

    def _convert(self, color: _Arrived, parts: list[_Arrived]) -> CameraFrame:
        self._pending = [color.frame] + [p.frame for p in parts]
        try:
            self._composer.invoke(color.frame)
            composite = self._composite_q.wait_for_frame(1000)
        finally:
            self._pending = []
        aligned = self._align.process(composite.as_frameset())
        cf = aligned.get_color_frame()
        df = aligned.get_depth_frame()
        if not cf or not df:
            raise RuntimeError("alignment returned no colour or depth frame")
        rgb = np.array(np.asanyarray(cf.get_data()), dtype=np.uint8, copy=True)
        z16 = np.asanyarray(df.get_data())
        factor = self.depth_scale * 1000.0
        if abs(factor - 1.0) < 1e-6:
            depth_mm = np.array(z16, dtype=np.uint16, copy=True)
        else:
            depth_mm = np.minimum(np.rint(z16 * factor), 65535).astype(np.uint16)
        infra = None
        if self.config.enable_infra:
            irf = aligned.get_infrared_frame(1)
            if not irf:
                raise RuntimeError("frameset lost its infrared frame")
            infra = np.array(np.asanyarray(irf.get_data()), dtype=np.uint8, copy=True)
        domain = str(cf.get_frame_timestamp_domain()).split(".")[-1]
        stamp = self.clock.map(color.device_ms, domain, color.arrival_ns)
        self.frames += 1
        return CameraFrame(stamp_ns=stamp, color=rgb, depth_mm=depth_mm, intrinsics=self.intrinsics, infra=infra)
