"""/odom, /tf, /tf_static and the camera IMU in bags, without rclpy: write simulated ones, read any.

Writing (``minebl sim-bag`` for scenarios with ``odometry`` / ``imu``): :func:`robot_messages`
turns :class:`~minebl_ros.sim.odometry.SimRobotData` into rosbags messages stamped on the
bag's clock. Reading (a simulated bag or one recorded on a robot): :func:`transforms_from_msg`,
:func:`odometry_from_msg`, :func:`imu_from_msg` and :func:`tf_buffer_from_bag` give the core's
types, so an offline estimator sees what the live TFListener would have fed it.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from minebl_ros.bag import topics as T
from minebl_ros.bag.convert import BagConversionError, stamp_ns
from minebl_ros.core.tf_buffer import StampedTransform, TFBuffer, TFError
from minebl_ros.core.transforms import Transform, TransformError
from minebl_ros.sim.odometry import ImuSample, OdomSample, SimRobotData, mount_transforms


class StampedOdometry(NamedTuple):
    """A nav_msgs/Odometry: pose of ``child`` in ``frame`` at ``stamp_ns``, twist in ``child``, 6x6 covariances."""

    stamp_ns: int
    frame: str
    child: str
    pose: Transform
    pose_covariance: np.ndarray
    twist_linear: np.ndarray
    twist_angular: np.ndarray
    twist_covariance: np.ndarray


class StampedImu(NamedTuple):
    """A sensor_msgs/Imu: rad/s and m/s^2 in ``frame`` at ``stamp_ns``, with 3x3 covariances."""

    stamp_ns: int
    frame: str
    angular_velocity: np.ndarray
    linear_acceleration: np.ndarray
    angular_velocity_covariance: np.ndarray
    linear_acceleration_covariance: np.ndarray


# ---------------------------------------------------------------------------------------------
# Writing


class _Builder:
    def __init__(self, store: Any) -> None:
        self.t = store.types

    def header(self, ns: int, frame_id: str) -> Any:
        time = self.t["builtin_interfaces/msg/Time"](sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))
        return self.t["std_msgs/msg/Header"](stamp=time, frame_id=frame_id)

    def vec(self, v: Iterable[float]) -> Any:
        x, y, z = (float(a) for a in v)
        return self.t["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)

    def quat(self, tr: Transform) -> Any:
        x, y, z, w = (float(a) for a in tr.quaternion())
        return self.t["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)

    def transform_stamped(self, ns: int, parent: str, child: str, tr: Transform) -> Any:
        return self.t["geometry_msgs/msg/TransformStamped"](
            header=self.header(ns, parent),
            child_frame_id=child,
            transform=self.t["geometry_msgs/msg/Transform"](
                translation=self.vec(tr.translation), rotation=self.quat(tr)
            ),
        )

    def tf_message(self, items: list[Any]) -> Any:
        return self.t[T.TF_MESSAGE](transforms=items)

    def odometry(self, ns: int, s: OdomSample) -> Any:
        x, y, z = (float(a) for a in s.pose.translation)
        pose = self.t["geometry_msgs/msg/Pose"](
            position=self.t["geometry_msgs/msg/Point"](x=x, y=y, z=z), orientation=self.quat(s.pose)
        )
        twist = self.t["geometry_msgs/msg/Twist"](linear=self.vec(s.twist_linear), angular=self.vec(s.twist_angular))
        return self.t[T.ODOMETRY](
            header=self.header(ns, T.ODOM_FRAME),
            child_frame_id=T.BASE_FRAME,
            pose=self.t["geometry_msgs/msg/PoseWithCovariance"](
                pose=pose, covariance=np.asarray(s.pose_covariance, dtype=np.float64).reshape(36)
            ),
            twist=self.t["geometry_msgs/msg/TwistWithCovariance"](
                twist=twist, covariance=np.asarray(s.twist_covariance, dtype=np.float64).reshape(36)
            ),
        )

    def imu(self, ns: int, s: ImuSample) -> Any:
        no_orientation = np.zeros(9)
        no_orientation[0] = -1.0  # sensor_msgs/Imu: orientation not provided
        return self.t[T.IMU_MSG](
            header=self.header(ns, T.IMU_FRAME),
            orientation=self.t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=no_orientation,
            angular_velocity=self.vec(s.angular_velocity),
            angular_velocity_covariance=np.asarray(s.angular_velocity_covariance, dtype=np.float64).reshape(9),
            linear_acceleration=self.vec(s.linear_acceleration),
            linear_acceleration_covariance=np.asarray(s.linear_acceleration_covariance, dtype=np.float64).reshape(9),
        )


def robot_messages(
    store: Any,
    data: SimRobotData,
    first_s: float,
    last_s: float,
    first_ns: int,
    color_frame: str = T.COLOR_FRAME,
) -> list[tuple[int, str, Any]]:
    """(stamp ns, topic, message) of the robot topics between scenario times first_s and last_s.

    Scenario time s is stamped ``first_ns + round((s - first_s) * 1e9)``, the bag's frame clock.
    One odometry and one IMU sample before first_s and after last_s are included (when the
    scenario has them), so every camera frame lies between two samples and a TF lookup at its stamp
    interpolates. /tf_static (the mount, base_link -> ``color_frame`` and the IMU frame) comes
    first, stamped ``first_ns``. Sorted by stamp; at equal stamps /odom before /tf before the IMU.
    """
    b = _Builder(store)
    out: list[tuple[int, int, str, Any]] = []

    def ns_of(s: float) -> int:
        return int(first_ns) + int(round((s - first_s) * 1e9))

    mount = mount_transforms(data.camera_in_base, T.BASE_FRAME, color_frame)
    static = [b.transform_stamped(int(first_ns), e.parent, e.child, e.transform) for e in mount]
    out.append((int(first_ns), 0, T.TF_STATIC, b.tf_message(static)))
    if data.odometry_spec is not None:
        dt = 1.0 / data.odometry_spec.rate_hz
        for s in data.odometry_between(first_s - dt, last_s + dt):
            ns = ns_of(s.t)
            if ns < 0:
                continue
            out.append((ns, 1, T.ODOM, b.odometry(ns, s)))
            tf = b.transform_stamped(ns, T.ODOM_FRAME, T.BASE_FRAME, s.pose)
            out.append((ns, 2, T.TF, b.tf_message([tf])))
    if data.imu_spec is not None:
        dt = 1.0 / data.imu_spec.rate_hz
        for s in data.imu_between(first_s - dt, last_s + dt):
            ns = ns_of(s.t)
            if ns >= 0:
                out.append((ns, 3, T.IMU, b.imu(ns, s)))
    out.sort(key=lambda m: (m[0], m[1]))
    return [(ns, topic, msg) for ns, _, topic, msg in out]


# ---------------------------------------------------------------------------------------------
# Reading


def _transform(tr: Any, what: str) -> Transform:
    t, q = tr.translation, tr.rotation
    try:
        return Transform.from_xyzquat([t.x, t.y, t.z, q.x, q.y, q.z, q.w])
    except TransformError as exc:
        raise BagConversionError(f"{what}: {exc}") from exc


def transforms_from_msg(msg: Any) -> list[StampedTransform]:
    """The transforms of a tf2_msgs/TFMessage (rosbags or rclpy object); BagConversionError for a bad one."""
    out = []
    for ts in msg.transforms:
        what = f"transform {ts.header.frame_id!r} -> {ts.child_frame_id!r}"
        out.append(
            StampedTransform(
                ts.header.frame_id, ts.child_frame_id, stamp_ns(ts.header) * 1e-9, _transform(ts.transform, what)
            )
        )
    return out


def _cov(values: Any, n: int, what: str) -> np.ndarray:
    a = np.asarray(values, dtype=float).reshape(-1)
    if a.size != n * n:
        raise BagConversionError(f"{what} has {a.size} values, expected {n * n}")
    return a.reshape(n, n)


def odometry_from_msg(msg: Any) -> StampedOdometry:
    """A nav_msgs/Odometry as :class:`StampedOdometry`; BagConversionError for NaN or a zero quaternion."""
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    try:
        pose = Transform.from_xyzquat([p.x, p.y, p.z, o.x, o.y, o.z, o.w])
    except TransformError as exc:
        raise BagConversionError(f"odometry pose: {exc}") from exc
    tw = msg.twist.twist
    lin = np.array([tw.linear.x, tw.linear.y, tw.linear.z], dtype=float)
    ang = np.array([tw.angular.x, tw.angular.y, tw.angular.z], dtype=float)
    pc = _cov(msg.pose.covariance, 6, "odometry pose covariance")
    tc = _cov(msg.twist.covariance, 6, "odometry twist covariance")
    if not all(np.all(np.isfinite(a)) for a in (lin, ang, pc, tc)):
        raise BagConversionError("odometry twist or covariance contains NaN or inf")
    return StampedOdometry(stamp_ns(msg.header), msg.header.frame_id, msg.child_frame_id, pose, pc, lin, ang, tc)


def imu_from_msg(msg: Any) -> StampedImu:
    """A sensor_msgs/Imu as :class:`StampedImu`; BagConversionError for NaN."""
    w, a = msg.angular_velocity, msg.linear_acceleration
    gyro = np.array([w.x, w.y, w.z], dtype=float)
    acc = np.array([a.x, a.y, a.z], dtype=float)
    if not (np.all(np.isfinite(gyro)) and np.all(np.isfinite(acc))):
        raise BagConversionError("IMU sample contains NaN or inf")
    return StampedImu(
        stamp_ns(msg.header),
        msg.header.frame_id,
        gyro,
        acc,
        _cov(msg.angular_velocity_covariance, 3, "IMU angular velocity covariance"),
        _cov(msg.linear_acceleration_covariance, 3, "IMU linear acceleration covariance"),
    )


def tf_buffer_from_bag(path: Path | str, cache_time: float | None = None) -> TFBuffer:
    """Every /tf and /tf_static transform of a bag in one TFBuffer (cache: the bag's length + 1 s).

    Raises BagConversionError naming the first transform the buffer refuses.
    """
    from minebl_ros.bag.reader import bag_info, read_bag

    info = bag_info(path)
    span = cache_time if cache_time is not None else max(1.0, info.duration_ns * 1e-9 + 1.0)
    buf = TFBuffer(cache_time=span)
    topics = [t for t in (T.TF_STATIC, T.TF) if t in info.topics]
    for m in read_bag(path, topics):
        for st in transforms_from_msg(m.msg):
            try:
                buf.set(st, static=m.topic == T.TF_STATIC)
            except TFError as exc:
                raise BagConversionError(f"{path}: {m.topic} at t={m.timestamp_ns} ns: {exc}") from exc
    return buf


__all__ = [
    "StampedImu",
    "StampedOdometry",
    "imu_from_msg",
    "odometry_from_msg",
    "robot_messages",
    "tf_buffer_from_bag",
    "transforms_from_msg",
]
