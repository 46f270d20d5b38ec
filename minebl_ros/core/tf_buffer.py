"""A small tf2-like transform buffer without ROS: static and dynamic transforms in a tree of frames.

/tf and /tf_static carry the robot's frames (odom->base_link from the wheel odometry, the camera
mount base_link->camera_link->camera_color_optical_frame from a URDF or realsense-ros). tf2 itself
has no PyPI wheel, so this buffer does what the pipeline needs of it, with tf2's conventions:

* ``lookup(target, source, stamp)`` returns the pose of ``source`` in ``target`` (it maps points
  given in ``source`` into ``target``), composed through the frames' common ancestor;
* each dynamic edge keeps ``cache_time`` seconds of samples and is interpolated in time (linear in
  translation, slerp in rotation); there is no extrapolation, except that a request up to
  ``tolerance`` seconds outside an edge's samples takes the nearest sample;
* static edges hold at every time; ``stamp=None`` means the latest time every dynamic edge of the
  chain can give (tf2's "time zero");
* time going back (a bag played again, a simulator restarted) clears the dynamic data, as tf2's
  listener does on a ROS time jump, instead of refusing everything as "old data".

Times are float seconds (ROS stamps as ``sec + nanosec * 1e-9``).
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from minebl_ros.core.errors import MineblError
from minebl_ros.core.transforms import Transform


class TFError(MineblError, LookupError):
    """A transform cannot be stored or looked up; the message names the frames and times."""


class FrameNotFoundError(TFError):
    """A frame the lookup needs has never been given."""


class ConnectivityError(TFError):
    """Both frames are known but lie in different trees."""


class ExtrapolationError(TFError):
    """An edge of the chain has no data at (or within the tolerance of) the requested time."""


class StampedTransform(NamedTuple):
    """A transform with the frames and the time it holds for."""

    parent: str
    child: str
    stamp: float
    transform: Transform


def _check_frame(name: str, what: str) -> str:
    if not isinstance(name, str) or not name.strip():
        raise TFError(f"{what} frame id must be a non-empty string, got {name!r}")
    if name != name.strip() or name.startswith("/"):
        raise TFError(f"{what} frame id {name!r} must have no leading '/' or surrounding spaces (tf2 rule)")
    return name


def _quat_of(transform: Transform) -> np.ndarray:
    q = transform.quaternion()
    return q / np.linalg.norm(q)


def _slerp(q0: np.ndarray, q1: np.ndarray, s: float) -> np.ndarray:
    """Shortest-arc spherical interpolation between unit quaternions (x, y, z, w)."""
    dot = float(np.dot(q0, q1))
    if dot < 0.0:
        q1, dot = -q1, -dot
    if dot > 0.9995:
        q = q0 + s * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(min(dot, 1.0))
    sin = np.sin(theta)
    return (np.sin((1.0 - s) * theta) * q0 + np.sin(s * theta) * q1) / sin


def _from_quat(q: np.ndarray, t: np.ndarray) -> Transform:
    return Transform.from_xyzquat(np.concatenate([t, q]))


@dataclass
class _Edge:
    """Samples of one parent->child edge, sorted by stamp (one sample, time-free, when static)."""

    parent: str
    static: bool
    stamps: list[float] = field(default_factory=list)
    quats: list[np.ndarray] = field(default_factory=list)
    trans: list[np.ndarray] = field(default_factory=list)

    def insert(self, stamp: float, q: np.ndarray, t: np.ndarray, cache_time: float) -> None:
        if self.static:
            self.stamps, self.quats, self.trans = [stamp], [q], [t]
            return
        i = bisect.bisect_left(self.stamps, stamp)
        if i < len(self.stamps) and self.stamps[i] == stamp:
            self.quats[i], self.trans[i] = q, t
        else:
            self.stamps.insert(i, stamp)
            self.quats.insert(i, q)
            self.trans.insert(i, t)
        cut = bisect.bisect_left(self.stamps, self.stamps[-1] - cache_time)
        if cut:
            del self.stamps[:cut], self.quats[:cut], self.trans[:cut]

    def at(self, stamp: float, tolerance: float, child: str) -> Transform:
        if self.static:
            return _from_quat(self.quats[0], self.trans[0])
        first, last = self.stamps[0], self.stamps[-1]
        if stamp <= first or stamp >= last:
            end = 0 if stamp <= first else -1
            if abs(stamp - self.stamps[end]) <= tolerance:
                return _from_quat(self.quats[end], self.trans[end])
            side = "before the first" if stamp < first else "after the last"
            raise ExtrapolationError(
                f"{self.parent} -> {child} at t={stamp:.6f} s is {side} sample (data from {first:.6f} to"
                f" {last:.6f} s, tolerance {tolerance:g} s)"
            )
        i = bisect.bisect_right(self.stamps, stamp)
        t0, t1 = self.stamps[i - 1], self.stamps[i]
        s = (stamp - t0) / (t1 - t0)
        q = _slerp(self.quats[i - 1], self.quats[i], s)
        t = (1.0 - s) * self.trans[i - 1] + s * self.trans[i]
        return _from_quat(q, t)


class TFBuffer:
    """Frames and their transforms over time, fed from /tf and /tf_static (or directly, in tests).

    ``cache_time`` seconds of each dynamic edge are kept (tf2's default is 10 s); ``tolerance`` is
    the default of :meth:`lookup`'s; a dynamic sample older than its own edge's newest by more than
    ``reset_jump`` seconds is taken as time going back and clears every dynamic edge first
    (``resets`` counts those); older samples within ``reset_jump`` are inserted in stamp order.
    """

    def __init__(self, cache_time: float = 10.0, tolerance: float = 0.0, reset_jump: float = 1.0) -> None:
        for name, v in (("cache_time", cache_time), ("tolerance", tolerance), ("reset_jump", reset_jump)):
            if not np.isfinite(v) or v < 0.0:
                raise TFError(f"{name} must be a finite number >= 0, got {v!r}")
        if cache_time <= 0.0:
            raise TFError(f"cache_time must be > 0 s, got {cache_time!r}")
        self.cache_time = float(cache_time)
        self.tolerance = float(tolerance)
        self.reset_jump = float(reset_jump)
        self._edges: dict[str, _Edge] = {}
        self.resets = 0
        self._latest_time: float | None = None

    # -- feeding ---------------------------------------------------------------------------------

    def set_transform(self, parent: str, child: str, stamp: float, transform: Transform, static: bool = False) -> None:
        """Store the pose of ``child`` in ``parent`` at ``stamp`` (static: at every time).

        Raises :class:`TFError` for an empty or self-referencing frame, a non-finite stamp or
        transform, or an edge that would close a loop in the tree.
        """
        parent = _check_frame(parent, "parent")
        child = _check_frame(child, "child")
        if parent == child:
            raise TFError(f"transform from {parent!r} to itself")
        stamp = float(stamp)
        if not np.isfinite(stamp):
            raise TFError(f"{parent} -> {child}: stamp is not finite ({stamp!r})")
        q, t = _quat_of(transform), np.asarray(transform.translation, dtype=float).copy()
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(t))):
            raise TFError(f"{parent} -> {child}: transform contains NaN or inf")
        if self._ancestors(parent).count(child):
            raise TFError(f"{parent} -> {child} would close a loop: {child} is already an ancestor of {parent}")
        edge = self._edges.get(child)
        if not static and edge is not None and not edge.static and stamp < edge.stamps[-1] - self.reset_jump:
            self.clear(static=False)
            self.resets += 1
            edge = None
        if edge is None or edge.parent != parent or edge.static != static:
            edge = _Edge(parent=parent, static=static)
            self._edges[child] = edge
        edge.insert(stamp, q, t, self.cache_time)

    def set(self, stamped: StampedTransform, static: bool = False) -> None:
        """:meth:`set_transform` of a :class:`StampedTransform`."""
        self.set_transform(stamped.parent, stamped.child, stamped.stamp, stamped.transform, static)

    def notice_time(self, now: float) -> bool:
        """Tell the buffer the clock's time; True (and the dynamic data cleared) when it went back.

        For a ROS clock jump (``use_sim_time`` with a bag played again); samples going back on one
        edge by more than ``reset_jump`` clear the dynamic data by themselves.
        """
        now = float(now)
        if self._latest_time is not None and now < self._latest_time - self.reset_jump:
            self.clear(static=False)
            self.resets += 1
            self._latest_time = now
            return True
        if self._latest_time is None or now > self._latest_time:
            self._latest_time = now
        return False

    def clear(self, static: bool = True) -> None:
        """Forget every dynamic edge, and the static ones too unless ``static`` is False."""
        self._edges = {c: e for c, e in self._edges.items() if e.static and not static}
        self._latest_time = None

    # -- querying --------------------------------------------------------------------------------

    def frames(self) -> set[str]:
        """Every frame named as a parent or a child."""
        return set(self._edges) | {e.parent for e in self._edges.values()}

    def parent(self, frame: str) -> str | None:
        """The frame's parent, or None for a root or an unknown frame."""
        e = self._edges.get(frame)
        return None if e is None else e.parent

    def _ancestors(self, frame: str) -> list[str]:
        chain = [frame]
        while chain[-1] in self._edges and len(chain) <= len(self._edges) + 1:
            chain.append(self._edges[chain[-1]].parent)
        return chain

    def _chain(self, target: str, source: str) -> tuple[list[str], list[str]]:
        """Frames from source up to the common ancestor and from target up to it (both excluded)."""
        known = self.frames()
        for name, frame in (("target", target), ("source", source)):
            if frame not in known:
                raise FrameNotFoundError(
                    f"{name} frame {frame!r} is unknown (known frames: {', '.join(sorted(known)) or 'none'})"
                )
        up_s, up_t = self._ancestors(source), self._ancestors(target)
        common = next((f for f in up_s if f in up_t), None)
        if common is None:
            raise ConnectivityError(
                f"{source!r} (tree of {up_s[-1]!r}) and {target!r} (tree of {up_t[-1]!r}) are not connected"
            )
        return up_s[: up_s.index(common)], up_t[: up_t.index(common)]

    def latest_common_time(self, target: str, source: str) -> float | None:
        """Newest time every dynamic edge between the frames has data for; None when all are static."""
        side_s, side_t = self._chain(target, source)
        stamps = [self._edges[f].stamps[-1] for f in side_s + side_t if not self._edges[f].static]
        return min(stamps) if stamps else None

    def lookup(self, target: str, source: str, stamp: float | None = None, tolerance: float | None = None) -> Transform:
        """Pose of ``source`` in ``target`` at ``stamp`` (None: the latest common time).

        Raises :class:`FrameNotFoundError`, :class:`ConnectivityError` or
        :class:`ExtrapolationError` (each a :class:`TFError`) saying which edge and times failed.
        """
        return self.lookup_stamped(target, source, stamp, tolerance).transform

    def lookup_stamped(
        self, target: str, source: str, stamp: float | None = None, tolerance: float | None = None
    ) -> StampedTransform:
        """:meth:`lookup` with the time it was evaluated at (the latest common time for None)."""
        tol = self.tolerance if tolerance is None else float(tolerance)
        if target == source:
            if target not in self.frames():
                raise FrameNotFoundError(f"frame {target!r} is unknown")
            return StampedTransform(target, source, 0.0 if stamp is None else float(stamp), Transform.identity())
        side_s, side_t = self._chain(target, source)
        if stamp is None:
            stamps = [self._edges[f].stamps[-1] for f in side_s + side_t if not self._edges[f].static]
            at = min(stamps) if stamps else 0.0
        else:
            at = float(stamp)
        up = Transform.identity()  # source in the common ancestor
        for f in side_s:
            up = self._edges[f].at(at, tol, f) @ up
        down = Transform.identity()  # target in the common ancestor
        for f in side_t:
            down = self._edges[f].at(at, tol, f) @ down
        return StampedTransform(target, source, at, down.inverse() @ up)

    def can_transform(
        self, target: str, source: str, stamp: float | None = None, tolerance: float | None = None
    ) -> bool:
        """Whether :meth:`lookup` would succeed."""
        try:
            self.lookup_stamped(target, source, stamp, tolerance)
        except TFError:
            return False
        return True

    def motion(self, fixed: str, moving: str, t0: float, t1: float, tolerance: float | None = None) -> Transform:
        """Motion of ``moving`` from ``t0`` to ``t1`` expressed in its own frame at ``t0``.

        ``T(t0)^-1 @ T(t1)`` with T the pose of ``moving`` in ``fixed``: for odom->base_link, the
        wheel odometry's increment between two stamps, which a filter applies as its prediction.
        """
        a = self.lookup(fixed, moving, t0, tolerance)
        b = self.lookup(fixed, moving, t1, tolerance)
        return a.inverse() @ b
