"""The estimator's ROS wiring, as a helper object a node composes (the pose solver does).

Subscribes wheel odometry (nav_msgs/Odometry on ``odom``), the camera IMU (sensor_msgs/Imu on
``camera/camera/imu``) and ``/initialpose`` (RViz, Foxglove); the node hands it each camera
frame's identified anchors (:meth:`Localization.on_frame`). Publishes ``minebl/odometry``
(nav_msgs/Odometry of base_link in map, at the odometry's rate) and, with ``publish_tf``,
map->odom on /tf as nav2_amcl does: map->odom = (map->base_link) (odom->base_link)^-1 at the
frame's stamp, stamped ``transform_tolerance`` ahead and republished at ``tf_rate`` between fixes.
The camera mount comes from /tf_static (base frame -> the frame's ``header.frame_id``) when the
robot publishes it; ``camera_in_base`` is the fallback, with a warning naming both when they differ.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.estimator import (
    AnchorObservation,
    EstimateState,
    Estimator,
    EstimatorConfig,
    EstimatorError,
    step_frame,
)
from minebl_ros.core.frame_solver import PoseSolution
from minebl_ros.core.labelling import LabelledNode
from minebl_ros.core.pose import matrix_to_rotvec
from minebl_ros.core.tf_buffer import TFError
from minebl_ros.core.transforms import Transform, TransformError
from minebl_ros.ros import qos
from minebl_ros.ros.convert import pose_to_transform, sec_to_stamp, stamp_to_sec, transform_to_pose
from minebl_ros.ros.params import ParamSpec
from minebl_ros.ros.tf import TFBroadcaster, TFListener, make_stamped

LOCALIZATION_SPECS = [
    ParamSpec("odom_frame", "odom", "Frame of the wheel odometry; map->odom is published on /tf."),
    ParamSpec("base_frame", "base_link", "Robot base frame (base_link or base_footprint)."),
    ParamSpec("publish_tf", True, "Publish map->odom on /tf (false: robot_localization owns it)."),
    ParamSpec("transform_tolerance", 0.1, "map->odom is stamped this far ahead (s), as nav2_amcl.", (0.0, 10.0)),
    ParamSpec("tf_rate", 20.0, "Rate (Hz) at which map->odom is republished between fixes.", (1.0, 200.0)),
]
"""The pose solver's ``map_frame`` names the map frame; these are the rest."""

ODOM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE)
"""Deep enough for a second of 100 Hz odometry while the node solves a frame."""
IMU_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=400, reliability=ReliabilityPolicy.BEST_EFFORT)
"""Best effort matches realsense-ros' sensor-data publisher; two seconds of 200 Hz samples."""
MOUNT_POSITION_TOLERANCE = 0.01
MOUNT_ROTATION_TOLERANCE = math.radians(0.5)
INITIALPOSE_FLOOR = (0.05, 0.02)
"""Position (m) and rotation (rad) sigma floors of /initialpose (RViz leaves z, roll, pitch at zero)."""


@dataclass(frozen=True)
class LocalizationConfig:
    map_frame: str
    odom_frame: str
    base_frame: str
    publish_tf: bool
    transform_tolerance: float
    tf_rate: float

    @classmethod
    def build(cls, v: dict[str, Any]) -> LocalizationConfig:
        frames = {k: str(v[k]) for k in ("map_frame", "odom_frame", "base_frame")}
        for k, name in frames.items():
            if not name or name.startswith("/"):
                raise ValueError(f"{k} '{name}' must be a non-empty frame id without a leading '/'")
        if len(set(frames.values())) != 3:
            raise ValueError(f"map_frame, odom_frame and base_frame must differ, got {list(frames.values())}")
        return cls(
            publish_tf=bool(v["publish_tf"]),
            transform_tolerance=float(v["transform_tolerance"]),
            tf_rate=float(v["tf_rate"]),
            **frames,
        )


class Localization:
    """Estimator inputs and outputs on a node (see the module docstring)."""

    def __init__(
        self,
        node: Node,
        config: LocalizationConfig,
        camera_in_base: Transform,
        estimator_config: EstimatorConfig | None = None,
        on_reinitialise: Callable[[str], None] | None = None,
    ) -> None:
        self.node = node
        self.config = config
        self.camera_in_base = camera_in_base
        self.estimator = Estimator(camera_in_base, estimator_config or EstimatorConfig())
        self.on_reinitialise = on_reinitialise
        self.map_to_odom: Transform | None = None
        self.tf_sent = 0
        self.enabled = True
        """False while a lifecycle node is inactive: map->odom and minebl/odometry are not published."""
        self.status = "waiting for a fix"
        self.refusals: list[str] = []
        """Why each refused /initialpose was refused (also logged)."""
        self._warned: set[str] = set()
        self.tf = TFListener(node)
        self._tf_pub = TFBroadcaster(node)
        self._odom_pub = node.create_publisher(Odometry, "minebl/odometry", qos.RELIABLE)
        node.create_subscription(Odometry, "odom", self._on_odom, ODOM_QOS)
        node.create_subscription(Imu, "camera/camera/imu", self._on_imu, IMU_QOS)
        node.create_subscription(PoseWithCovarianceStamped, "initialpose", self._on_initialpose, qos.RELIABLE)
        self._timer = node.create_timer(1.0 / config.tf_rate, self.publish_tf)

    def new_timeline(self, why: str) -> None:
        """Time went back or jumped (a bag loop, a clock reset): forget the estimate, its buffered
        odometry and IMU, map->odom and the dynamic transforms; the next fix starts it again."""
        self.estimator = Estimator(self.camera_in_base, self.estimator.config)
        self.map_to_odom = None
        self.tf.buffer.clear(static=False)
        self.status = f"waiting for a fix ({why})"

    def set_config(self, config: LocalizationConfig, camera_in_base: Transform) -> None:
        if config.tf_rate != self.config.tf_rate:
            self.node.destroy_timer(self._timer)
            self._timer = self.node.create_timer(1.0 / config.tf_rate, self.publish_tf)
        self.config = config
        self.camera_in_base = camera_in_base
        self.estimator.camera_in_base = camera_in_base

    def _warn_once(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.node.get_logger().warning(text)

    # ------------------------------------------------------------------------------------------
    # Inputs

    def _on_odom(self, msg: Odometry) -> None:
        cfg = self.config
        if msg.header.frame_id and msg.header.frame_id != cfg.odom_frame:
            self._warn_once(
                "odom_frame", f"odometry in frame '{msg.header.frame_id}' ignored: odom_frame is '{cfg.odom_frame}'"
            )
            return
        if msg.child_frame_id and msg.child_frame_id != cfg.base_frame:
            self._warn_once(
                "odom_child", f"odometry of '{msg.child_frame_id}' ignored: base_frame is '{cfg.base_frame}'"
            )
            return
        stamp = stamp_to_sec(msg.header.stamp)
        try:
            pose = pose_to_transform(msg.pose.pose)
            self.estimator.add_odometry(stamp, pose, np.asarray(msg.twist.covariance, dtype=float).reshape(6, 6))
        except (TransformError, EstimatorError) as exc:
            self._warn_once("bad_odom", f"odometry dropped: {exc}")
            return
        st = self.estimator.state_at(stamp)
        if st is not None and self.enabled:
            self._odom_pub.publish(self.odometry_msg(st))

    def _on_imu(self, msg: Imu) -> None:
        if msg.angular_velocity_covariance[0] == -1.0:
            return  # no angular velocity in this message (REP 145)
        g = np.array([msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z])
        R = self._imu_rotation(msg.header.frame_id)
        var = float(np.mean(np.asarray(msg.angular_velocity_covariance, dtype=float).reshape(3, 3).diagonal()))
        try:
            self.estimator.add_imu(stamp_to_sec(msg.header.stamp), R @ g, var if var > 0 else None)
        except EstimatorError as exc:
            self._warn_once("bad_imu", f"IMU sample dropped: {exc}")

    def _imu_rotation(self, frame: str) -> np.ndarray:
        """Rotation of the IMU's axes into base axes: from TF, else the camera mount's (the IMU of a
        D435i/D455 shares the depth camera's optical axes up to a small rotation)."""
        if frame:
            try:
                return self.tf.buffer.lookup(self.config.base_frame, frame).rotation
            except TFError:
                pass
        self._warn_once(
            "imu_tf", f"no TF {self.config.base_frame} -> '{frame}': IMU axes taken as the camera's (camera_in_base)"
        )
        return self.camera_in_base.rotation

    def _refuse(self, why: str) -> None:
        self.refusals.append(why)
        self.node.get_logger().error(f"/initialpose refused: {why}")

    def _on_initialpose(self, msg: PoseWithCovarianceStamped) -> None:
        cfg = self.config
        if msg.header.frame_id != cfg.map_frame:
            self._refuse(f"it is in frame '{msg.header.frame_id}', the map frame is '{cfg.map_frame}'")
            return
        try:
            pose = pose_to_transform(msg.pose.pose)
        except TransformError as exc:
            self._refuse(str(exc))
            return
        cov = np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6)
        if not np.all(np.isfinite(cov)):
            self._refuse("covariance contains NaN or inf")
            return
        cov = 0.5 * (cov + cov.T)
        floor = np.diag([INITIALPOSE_FLOOR[0] ** 2] * 3 + [INITIALPOSE_FLOOR[1] ** 2] * 3)
        cov = cov + floor if np.linalg.eigvalsh(cov)[0] >= 0.0 else floor + np.diag(np.abs(np.diag(cov)))
        stamp = stamp_to_sec(msg.header.stamp)
        latest = self.estimator.latest_input
        if stamp == 0.0 or (latest is not None and abs(stamp - latest) > 1.0):
            stamp = latest if latest is not None else self.node.get_clock().now().nanoseconds * 1e-9
        self.estimator.initialize(stamp, pose, cov)
        self.status = "initialised from /initialpose"
        self.node.get_logger().info(
            f"/initialpose: estimator re-initialised at {np.round(pose.translation, 2).tolist()}"
        )
        self._update_map_to_odom(stamp)
        if self.on_reinitialise is not None:
            self.on_reinitialise("/initialpose")

    # ------------------------------------------------------------------------------------------
    # Camera frames

    def mount(self, camera_frame: str) -> Transform:
        """The camera mount: base frame -> ``camera_frame`` from TF when published, else camera_in_base."""
        if not camera_frame:
            return self.camera_in_base
        try:
            tf_mount = self.tf.buffer.lookup(self.config.base_frame, camera_frame)
        except TFError:
            return self.camera_in_base
        dp = float(np.linalg.norm(tf_mount.translation - self.camera_in_base.translation))
        da = float(np.linalg.norm(matrix_to_rotvec(tf_mount.rotation @ self.camera_in_base.rotation.T)))
        if dp > MOUNT_POSITION_TOLERANCE or da > MOUNT_ROTATION_TOLERANCE:
            self._warn_once(
                "mount",
                f"camera mount from TF ({self.config.base_frame} -> {camera_frame}: "
                f"{np.round(tf_mount.to_xyzquat(), 4).tolist()}) differs from camera_in_base "
                f"({np.round(self.camera_in_base.to_xyzquat(), 4).tolist()}) by {100 * dp:.1f} cm and "
                f"{math.degrees(da):.2f} deg: using TF",
            )
        return tf_mount

    def on_frame(
        self,
        stamp: float,
        nodes: Sequence[LabelledNode],
        anchors: AnchorMap,
        fix: PoseSolution | None,
        camera_frame: str = "",
    ) -> EstimateState | None:
        """One camera frame's identified anchors; the estimate at its stamp (None before the first fix).

        Before the first fix (and after divergence) a geometric fix (``fix``) starts the estimator;
        otherwise every identified anchor corrects it on its own.
        """
        mount = self.mount(camera_frame)
        was = self.estimator.initialized
        ids = set(anchors.ids)
        obs = [
            AnchorObservation(n.id, anchors.position(n.id), n.measurement.position, n.measurement.covariance)
            for n in nodes
            if n.id in ids
        ]
        step = step_frame(self.estimator, stamp, obs, None if fix is None else (fix.base_in_map, fix.covariance), mount)
        if step.state is None:
            self.status = step.reason
            if was and not self.estimator.initialized and self.on_reinitialise is not None:
                self.on_reinitialise(step.reason)  # diverged: back to global identification
            return None
        self.status = "tracking"
        self._update_map_to_odom(stamp)
        return step.state

    # ------------------------------------------------------------------------------------------
    # Outputs

    def _update_map_to_odom(self, stamp: float) -> None:
        st = self.estimator.state_at(stamp)
        odom = self.estimator.odometry_at(stamp)
        if st is None or odom is None:
            return
        self.map_to_odom = st.base_in_map @ odom.inverse()
        self.publish_tf()

    def publish_tf(self) -> None:
        """map->odom, stamped transform_tolerance ahead of the newest input (or now); nothing before a fix."""
        cfg = self.config
        if not (self.enabled and cfg.publish_tf) or self.map_to_odom is None or not self.estimator.initialized:
            return
        latest = self.estimator.latest_input
        now = self.node.get_clock().now().nanoseconds * 1e-9
        # Data time far from the node's clock (a bag played without /clock): stamp from the data instead.
        base = latest if latest is not None and abs(now - latest) > 1.0 else now
        self._tf_pub.send(make_stamped(cfg.map_frame, cfg.odom_frame, base + cfg.transform_tolerance, self.map_to_odom))
        self.tf_sent += 1

    def odometry_msg(self, st: EstimateState) -> Odometry:
        msg = Odometry()
        msg.header.stamp = sec_to_stamp(st.stamp)
        msg.header.frame_id = self.config.map_frame
        msg.child_frame_id = self.config.base_frame
        msg.pose.pose = transform_to_pose(st.base_in_map)
        msg.pose.covariance = [float(x) for x in st.covariance.reshape(36)]
        v, w = st.linear_velocity, st.angular_velocity
        msg.twist.twist.linear.x, msg.twist.twist.linear.y, msg.twist.twist.linear.z = (float(x) for x in v)
        msg.twist.twist.angular.x, msg.twist.twist.angular.y, msg.twist.twist.angular.z = (float(x) for x in w)
        msg.twist.covariance = [float(x) for x in st.twist_covariance.reshape(36)]
        return msg
