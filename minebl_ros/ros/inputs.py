"""Validation of the nodes' camera inputs: what realsense-ros can publish is accepted, the rest refused by name.

Every refusal is an ``InputError`` carrying a short fault key (``encoding``, ``empty_image``,
``oversized_image``, ``size_mismatch``, ``camera_info``, ``no_depth``, ...) for diagnostics and
throttled logging, and a message naming the bad value. Nothing computed from a refused message is
published; the next good message is processed as usual.

Accepted: colour ``rgb8``, ``bgr8``, ``rgba8``, ``bgra8`` and ``mono8`` (realsense-ros's colour and
infrared formats); depth ``16UC1``/``mono16`` in millimetres (0 = no reading) and ``32FC1`` in
metres (NaN, inf, zero and negative = no reading, REP 117).
"""

from __future__ import annotations

from collections import deque
from typing import Any, NamedTuple

import cv2
import numpy as np

from minebl_ros.bag.convert import IMAGE_ENCODINGS, BagConversionError, image_to_numpy, image_to_rgb
from minebl_ros.bag.convert import camera_info_to_intrinsics as _camera_info_to_intrinsics
from minebl_ros.core.camera_model import CameraIntrinsics
from minebl_ros.core.errors import MineblError

COLOR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8")
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")
MAX_PIXELS = 4096 * 3072
"""Images above 12.6 Mpx are refused (a D4xx streams at most 1280x720 depth and 1920x1080 colour)."""


class InputError(MineblError, ValueError):
    """An input message refused: ``fault`` is a short key, the message names the bad value."""

    def __init__(self, fault: str, message: str) -> None:
        super().__init__(message)
        self.fault = fault


def check_image(msg: Any, what: str, accepted: tuple[str, ...], max_pixels: int = MAX_PIXELS) -> None:
    """Encoding, size and data length of an Image, before any decoding."""
    if msg.encoding not in accepted:
        raise InputError(
            "encoding", f"{what} encoding '{msg.encoding}' is not accepted (accepted: {', '.join(accepted)})"
        )
    w, h = int(msg.width), int(msg.height)
    if w == 0 or h == 0:
        raise InputError("empty_image", f"{what} is empty ({w}x{h})")
    if w * h > max_pixels:
        raise InputError("oversized_image", f"{what} is {w}x{h}, above the {max_pixels / 1e6:.1f} Mpx limit")
    dtype, channels = IMAGE_ENCODINGS[msg.encoding]
    row = w * channels * np.dtype(dtype).itemsize
    if int(msg.step) < row:
        raise InputError("size_mismatch", f"{what} step {msg.step} is shorter than a {w}-pixel {msg.encoding} row")
    if len(msg.data) != int(msg.step) * h:
        raise InputError(
            "size_mismatch",
            f"{what} has {len(msg.data)} bytes of data, expected step*height = {int(msg.step) * h} for {w}x{h}",
        )


def color_to_rgb(msg: Any, max_pixels: int = MAX_PIXELS) -> np.ndarray:
    """A colour (or infrared) Image as RGB uint8 (H, W, 3)."""
    check_image(msg, "colour image", COLOR_ENCODINGS, max_pixels)
    try:
        return image_to_rgb(msg)
    except BagConversionError as exc:
        raise InputError("encoding", f"colour image: {exc}") from exc


def depth_to_m(msg: Any, max_pixels: int = MAX_PIXELS) -> np.ndarray:
    """Depth in metres, float32 (H, W), NaN where there is no reading; refused when no pixel has one."""
    check_image(msg, "depth image", DEPTH_ENCODINGS, max_pixels)
    arr = image_to_numpy(msg)
    if msg.encoding == "32FC1":
        depth = arr.astype(np.float32, copy=True)
        depth[~(np.isfinite(depth) & (depth > 0))] = np.nan
        valid = bool(np.isfinite(depth).any())
    else:
        # millimetres * 0.001 in float32 as before; the holes set through OpenCV's masked copy from a
        # NaN image (numpy's boolean assignment cost 1.2 ms of the 1.5 at 848x480, this 0.3 in all).
        depth = arr.astype(np.float32)
        depth *= np.float32(0.001)
        cv2.copyTo(_nan_image(depth.shape), (arr == 0).view(np.uint8), depth)
        valid = cv2.countNonZero(arr) > 0
    if not valid:
        raise InputError("no_depth", f"depth image ({msg.encoding}) has no valid reading: all zero, NaN or inf")
    return depth


_NAN_IMAGES: dict[tuple[int, ...], np.ndarray] = {}


def _nan_image(shape: tuple[int, ...]) -> np.ndarray:
    """A read-only float32 NaN image of this shape (one cached per shape; a camera has one or two)."""
    img = _NAN_IMAGES.get(shape)
    if img is None:
        if len(_NAN_IMAGES) > 4:
            _NAN_IMAGES.clear()
        img = np.full(shape, np.nan, np.float32)
        img.flags.writeable = False
        _NAN_IMAGES[shape] = img
    return img


def camera_info(msg: Any) -> CameraIntrinsics:
    """Intrinsics of a CameraInfo; an all-zero, zero-size or non-finite one is refused."""
    k = np.asarray(msg.k, dtype=float)
    if not np.all(np.isfinite(k)):
        raise InputError("camera_info", f"camera_info K has NaN or inf: {k.tolist()}")
    try:
        return _camera_info_to_intrinsics(msg)
    except BagConversionError as exc:
        raise InputError("camera_info", str(exc)) from exc


class Detections(NamedTuple):
    """Detections inside the image as (N, 3) u, v, radius, and how many were left out and why."""

    uvr: np.ndarray
    dropped: int
    reason: str


def detections_in_image(uvrs: np.ndarray, width: int, height: int) -> Detections:
    """Keep detections with a finite centre inside the image and a finite positive radius."""
    a = np.asarray(uvrs, dtype=float)
    uvrs = np.zeros((0, 3)) if a.size == 0 else a.reshape(len(a), -1)[:, :3]
    finite = np.all(np.isfinite(uvrs), axis=1)
    inside = np.zeros(len(uvrs), dtype=bool)
    u, v, r = uvrs[finite, 0], uvrs[finite, 1], uvrs[finite, 2]
    inside[finite] = (u >= 0) & (u < width) & (v >= 0) & (v < height) & (r > 0)
    dropped = int(np.count_nonzero(~inside))
    reason = ""
    if dropped:
        bad = uvrs[~inside][0]
        reason = (
            f"{dropped} detection(s) outside the {width}x{height} image or with a bad radius, "
            f"e.g. u={bad[0]:.1f} v={bad[1]:.1f} r={bad[2]:.1f}"
        )
    return Detections(uvrs[inside], dropped, reason)


def check_sizes(depth: np.ndarray, intr: CameraIntrinsics, color_size: tuple[int, int] | None) -> None:
    """Depth, its camera_info and (when known) the colour stream must have one size (depth aligned to colour)."""
    h, w = depth.shape[:2]
    if (w, h) != (intr.width, intr.height):
        raise InputError(
            "size_mismatch", f"depth image {w}x{h} does not match its camera_info {intr.width}x{intr.height}"
        )
    if color_size is not None and tuple(color_size) != (w, h):
        raise InputError(
            "size_mismatch",
            f"colour {color_size[0]}x{color_size[1]} and depth {w}x{h} differ in size "
            "(depth must be aligned to colour: realsense-ros align_depth.enable:=true)",
        )


class GateVerdict(NamedTuple):
    """A message the LagGate let through: its lag beyond the baseline (ns), and ``event`` when the
    stamps show a new timeline (``time_backwards``: a bag loop or a clock reset; ``time_jump``: a
    pause or a skip ahead), after which a node drops every state predicted over time."""

    excess_ns: int
    event: str | None = None
    message: str = ""


class LagGate:
    """Refuses messages that arrive late, or stamped ahead of the usual, judged from stamps and receive times alone.

    Lag is receive time - stamp. The baseline is the median lag of the last ``window`` messages let
    through, so a bag replayed with its recorded stamps (a constant, large lag) passes, a message held
    up on the way (a stalled node, a burst) is refused as ``stale_input``, and one outlier in either
    direction (a frame stamped an hour ahead, a clock glitch) is refused without moving the baseline
    for the frames after it. The baseline follows a real change of timing in both directions:

    - time going back (a stamp ``back_s`` before the last one let through, e.g. a bag loop or a
      second ``minebl play``) starts a new timeline as soon as the next frame confirms it (at once
      when its lag matches the baseline, as under a replayed /clock);
    - a frame arriving sooner than usual is used unless it is stamped ahead of this node's clock
      (by more than max_age_s) or more than ``future_s`` (max(5 s, 10 max_age_s)) ahead of the
      usual: those are ``future_stamp``, like a frame an hour ahead in a replay of old stamps;
    - any other lag change beyond ``max_age_s`` is adopted after ``confirm`` consecutive frames
      agree on it (within max_age_s), and, for a longer lag, only when they span max_age_s of
      receive time (a burst of held-up frames arrives at once and is refused whole);
    - before 3 lags are known the baseline is their minimum and a shorter lag replaces it at once
      (the first frames of a pipeline arrive slowest).

    Refused frames never enter the window and never advance the last stamp.
    """

    def __init__(
        self, max_age_s: float, window: int = 15, confirm: int = 3, back_s: float = 1.0, jump_s: float = 2.0
    ) -> None:
        if not (max_age_s > 0 and window >= 3 and confirm >= 2 and back_s > 0 and jump_s > 0):
            raise ValueError(
                f"LagGate needs max_age_s > 0, window >= 3, confirm >= 2, back_s, jump_s > 0; got "
                f"{max_age_s}, {window}, {confirm}, {back_s}, {jump_s}"
            )
        self.max_age_ns = int(max_age_s * 1e9)
        self.confirm = int(confirm)
        self.back_ns = int(back_s * 1e9)
        self.jump_ns = int(jump_s * 1e9)
        self.future_ns = max(int(5e9), 10 * self.max_age_ns)
        self._lags: deque[int] = deque(maxlen=window)
        self._last_stamp: int | None = None
        self._run: list[tuple[int, int, int]] = []  # consecutive refused frames: (stamp, lag, now)
        self._run_back = False
        self.resets = 0

    @property
    def baseline_ns(self) -> int | None:
        """The lag messages are expected to arrive with (ns), or None before the first."""
        if not self._lags:
            return None
        if len(self._lags) < 3:
            return min(self._lags)
        return int(np.median(np.fromiter(self._lags, np.int64, len(self._lags))))

    def reset(self) -> None:
        """Forget the timing: the next message starts a new baseline."""
        self._lags.clear()
        self._last_stamp = None
        self._run.clear()
        self._run_back = False

    def _accept(self, stamp_ns: int, lag: int, excess: int, event: str | None, message: str) -> GateVerdict:
        self._lags.append(lag)
        self._last_stamp = stamp_ns
        self._run.clear()
        self._run_back = False
        if event is not None:
            self.resets += 1
        return GateVerdict(excess, event, message)

    def check(self, stamp_ns: int, now_ns: int) -> GateVerdict:
        """Let a message through (its verdict) or raise InputError ``stale_input`` / ``future_stamp``."""
        lag = now_ns - stamp_ns
        last = self._last_stamp
        back = last is not None and stamp_ns < last - self.back_ns
        event, message = None, ""
        if back:
            event = "time_backwards"
            message = f"stamps went back {(last - stamp_ns) * 1e-9:.3f} s (bag loop or clock reset): timing reset"
        elif last is not None and stamp_ns > last + self.jump_ns:
            event = "time_jump"
            message = f"stamps jumped forward {(stamp_ns - last) * 1e-9:.3f} s: state predicted over time reset"
        base = self.baseline_ns
        if base is None:
            return self._accept(stamp_ns, lag, 0, event, message)
        dev = lag - base
        if abs(dev) <= self.max_age_ns:
            return self._accept(stamp_ns, lag, max(dev, 0), event, message)
        if dev < 0 and lag >= -self.max_age_ns and dev >= -self.future_ns:
            # Sooner than usual but not ahead of our clock (a pipeline past its slow first frames, a queue
            # drained): used, and in the window, whose median follows only if it lasts.
            if len(self._lags) < 3:
                self._lags.clear()  # start-up: the first frames arrive slowest
            return self._accept(stamp_ns, lag, 0, event, message)
        if self._confirms(stamp_ns, lag, now_ns, back):
            self._lags.clear()
            if event is None:
                event = "time_backwards" if self._run_back else "time_jump"
                message = f"input timing changed by {dev * 1e-9:+.3f} s over {len(self._run) + 1} frames: timing reset"
            return self._accept(stamp_ns, lag, 0, event, message)
        limit = f"(limit {self.max_age_ns * 1e-9:.3f} s): not used"
        if dev > 0:
            raise InputError(
                "stale_input", f"input stamped {dev * 1e-9:.3f} s later than it should have arrived {limit}"
            )
        raise InputError(
            "future_stamp",
            f"input stamped {-dev * 1e-9:.3f} s ahead of the usual (a clock glitch?) {limit}, "
            f"until {self.confirm} frames in a row confirm the new timing",
        )

    def _confirms(self, stamp_ns: int, lag: int, now_ns: int, back: bool) -> bool:
        """Whether this refused frame and the ones refused just before it agree on a new timing."""
        run = self._run
        if run and not (stamp_ns > run[-1][0] and abs(lag - run[-1][1]) <= self.max_age_ns):
            run.clear()
            self._run_back = False
        if not run:
            self._run_back = back
        run.append((stamp_ns, lag, now_ns))
        if self._run_back:
            return len(run) >= 2
        if len(run) < self.confirm:
            return False
        longer = lag > (self.baseline_ns or 0)
        return not longer or now_ns - run[0][2] >= self.max_age_ns
