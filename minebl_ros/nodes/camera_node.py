"""camera_node: publishes what realsense-ros 4.x publishes, from the simulator or a RealSense.

Topics: colour (rgb8) and aligned depth (16UC1, mm, 0 = no reading) with their camera_info,
optionally the left infrared image (mono8); with the simulator also the ground truth on
/minebl/ground_truth/{pose,targets,detections}. Frames come from a FrameSource read on a thread
of its own, so a slow renderer or a blocking device never stalls the executor; /diagnostics says
whether the configured rate is met.

With the simulator and a scenario that has ``odometry`` / ``imu`` (or ``robot_data: on``), a
second thread publishes what the robot records, on the frames' clock: /odom (nav_msgs/Odometry)
and odom->base_link on /tf at the odometry's rate, the camera IMU on /camera/camera/imu
(sensor_msgs/Imu, 200 Hz), and the mount on /tf_static once (latched), base_link ->
camera_link -> camera_color_frame -> ``frame_id`` as realsense-ros and a URDF would. A loop of
the scenario starts the odometry over (odom->base_link back to the identity).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image, Imu
from std_msgs.msg import Header

from minebl_msgs.msg import NodeDetectionArray, TargetArray
from minebl_ros.core.anchors import AnchorMap as CoreAnchorMap
from minebl_ros.core.tf_buffer import StampedTransform
from minebl_ros.core.transforms import Transform
from minebl_ros.resources import scenario_path
from minebl_ros.ros import diagnostics as diag
from minebl_ros.ros import qos
from minebl_ros.ros.convert import (
    intrinsics_to_camera_info,
    ns_to_stamp,
    numpy_to_image,
    pose_stamped,
    target_array,
    target_msg,
    transform_to_pose,
    truth_detections_msg,
)
from minebl_ros.ros.params import CAMERA_IN_BASE_SPEC, ParamBinding, ParamSpec, TypedEmpty
from minebl_ros.ros.runtime import spin_node
from minebl_ros.ros.tf import StaticTFBroadcaster, TFBroadcaster
from minebl_ros.sim.odometry import (
    BASE_FRAME,
    IMU_OPTICAL_FRAME,
    ODOM_FRAME,
    ImuSample,
    OdomSample,
    SimRobotData,
    mount_transforms,
)
from minebl_ros.sim.render import TunnelSimulator
from minebl_ros.sim.scenario import ImuSpec, OdometrySpec, Scenario
from minebl_ros.sources.base import CameraFrame, FrameSource, SourceError
from minebl_ros.sources.sim import SimSource

COLOR_NS = "/camera/camera/color"
DEPTH_NS = "/camera/camera/aligned_depth_to_color"
INFRA_TOPIC = "/camera/camera/infra1/image_rect_raw"
IMU_TOPIC = "/camera/camera/imu"
ODOM_TOPIC = "/odom"
SOURCES = ("sim", "realsense")
ROBOT_DATA = ("auto", "on", "off")
ROBOT_PERIOD_S = 0.01
IMU_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
"""The camera IMU: best effort as the camera streams, deep enough for 200 Hz."""

SPECS = [
    ParamSpec("source", "sim", f"Frame source: {', '.join(SOURCES)}."),
    ParamSpec("scenario", "default", "Scenario name in params/scenarios or a path to a scenario YAML file."),
    ParamSpec("seed", -1, "Random seed; -1 keeps the scenario's.", (-1, 2**31 - 1)),
    ParamSpec("rate_hz", 0.0, "Frame rate; 0 keeps the scenario's.", (0.0, 90.0)),
    ParamSpec("loop", True, "Start the scenario again when it ends."),
    ParamSpec("publish_infra", False, "Also publish the left infrared image (mono8) when the source has one."),
    ParamSpec("anchor_ids", TypedEmpty(Parameter.Type.STRING_ARRAY), "Ids of the anchor balls placed in the scene."),
    ParamSpec("anchor_positions", TypedEmpty(Parameter.Type.DOUBLE_ARRAY), "Flat x, y, z per anchor, map frame (m)."),
    ParamSpec("anchor_radius", 0.035, "Radius of the anchor balls (m).", (0.005, 0.2)),
    CAMERA_IN_BASE_SPEC,
    ParamSpec("realsense.serial", "", "RealSense serial number; empty: the first device found."),
    ParamSpec("realsense.width", 848, "RealSense colour and depth width (px).", (424, 1280)),
    ParamSpec("realsense.height", 480, "RealSense colour and depth height (px).", (240, 720)),
    ParamSpec("realsense.fps", 30, "RealSense frame rate (5, 15, 30 or 60).", (5, 60)),
    ParamSpec("realsense.emitter_enabled", True, "IR dot projector on."),
    ParamSpec("realsense.laser_power", -1.0, "Projector power (mW); -1 keeps the device's.", (-1.0, 360.0)),
    ParamSpec("realsense.exposure_us", 0, "Depth/IR exposure (us); 0 = auto.", (0, 200000)),
    ParamSpec("realsense.color_exposure_us", 0, "Colour exposure (us); 0 = auto.", (0, 1000000)),
    ParamSpec("realsense.wait_for_device", True, "Keep trying when no device is attached instead of failing."),
    ParamSpec("frame_id", "camera_color_optical_frame", "Frame of the images and camera_info."),
    ParamSpec("map_frame", "map", "Frame of the ground truth."),
    ParamSpec(
        "robot_data",
        "auto",
        "Simulator only: publish /odom, odom->base_link on /tf, the mount on /tf_static and the camera IMU:"
        " auto (when the scenario has odometry/imu sections), on (their defaults otherwise), off.",
    ),
]


@dataclass(frozen=True)
class CameraConfig:
    source: str
    simulator: TunnelSimulator | None
    realsense: Any
    loop: bool
    publish_infra: bool
    frame_id: str
    map_frame: str
    robot: SimRobotData | None = None

    @classmethod
    def build(cls, v: dict[str, Any]) -> CameraConfig:
        if v["source"] not in SOURCES:
            raise ValueError(f"source '{v['source']}' is unknown (known: {', '.join(SOURCES)})")
        if v["robot_data"] not in ROBOT_DATA:
            raise ValueError(f"robot_data '{v['robot_data']}' is unknown (known: {', '.join(ROBOT_DATA)})")
        if not v["frame_id"] or v["frame_id"] in (BASE_FRAME, ODOM_FRAME):
            raise ValueError(f"frame_id '{v['frame_id']}' must be the camera's frame, not empty, base or odom")
        Transform.from_xyzquat(v["camera_in_base"])
        sim = _simulator(v) if v["source"] == "sim" else None
        rs = _realsense_config(v) if v["source"] == "realsense" else None
        robot = _robot_data(sim, v["robot_data"]) if sim is not None else None
        return cls(
            v["source"], sim, rs, bool(v["loop"]), bool(v["publish_infra"]), v["frame_id"], v["map_frame"], robot
        )


def _robot_data(sim: TunnelSimulator, mode: str) -> SimRobotData | None:
    sc = sim.scenario
    if mode == "off" or (mode == "auto" and sc.odometry is None and sc.imu is None):
        return None
    if mode == "on":
        return SimRobotData(sc, sc.odometry or OdometrySpec(), sc.imu or ImuSpec(), camera_in_base=sim.camera_in_base)
    return SimRobotData(sc, camera_in_base=sim.camera_in_base)


def _realsense_config(v: dict[str, Any]):
    from minebl_ros.sources.realsense import RealSenseConfig  # pyrealsense2 only when asked for

    power = float(v["realsense.laser_power"])
    return RealSenseConfig(
        serial=v["realsense.serial"],
        width=int(v["realsense.width"]),
        height=int(v["realsense.height"]),
        fps=int(v["realsense.fps"]),
        enable_infra=bool(v["publish_infra"]),
        emitter_enabled=bool(v["realsense.emitter_enabled"]),
        laser_power=None if power < 0 else power,
        exposure_us=int(v["realsense.exposure_us"]),
        color_exposure_us=int(v["realsense.color_exposure_us"]),
        wait_for_device=bool(v["realsense.wait_for_device"]),
    )


def _simulator(v: dict[str, Any]) -> TunnelSimulator:
    anchors = CoreAnchorMap.from_flat(v["anchor_ids"], v["anchor_positions"], radius=float(v["anchor_radius"]))
    path = scenario_path(v["scenario"])
    try:
        raw = dict(yaml.safe_load(Path(path).read_text()) or {})
    except yaml.YAMLError as exc:
        raise ValueError(f"scenario file '{path}' is not valid YAML: {exc}") from exc
    raw["camera_in_base"] = list(v["camera_in_base"])
    raw["ball_radius"] = float(v["anchor_radius"])
    if int(v["seed"]) >= 0:
        raw["seed"] = int(v["seed"])
    if float(v["rate_hz"]) > 0:
        raw["rate_hz"] = float(v["rate_hz"])
    return TunnelSimulator(Scenario.from_dict(raw), list(anchors.ids), anchors.positions)


class CameraNode(Node):
    """A camera as realsense-ros publishes it, fed by the simulator or a RealSense.

    Consumes nothing (frames come from a FrameSource on a thread of its own). Publishes
    camera/camera/color/{image_raw,camera_info}, camera/camera/aligned_depth_to_color/{image_raw,
    camera_info} and the left infrared image; with the simulator also minebl/ground_truth/{pose,targets,
    detections} and, when the scenario records them, /odom, odom->base_link on /tf, the camera IMU and the
    mount on /tf_static; /diagnostics (rate met or not)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("camera_node", **kwargs)
        # Relative names (the constants are what they resolve to in namespace "/"), so __ns moves them.
        color, depth = COLOR_NS.lstrip("/"), DEPTH_NS.lstrip("/")
        self._color_pub = self.create_publisher(Image, f"{color}/image_raw", qos.SENSOR)
        self._color_info_pub = self.create_publisher(CameraInfo, f"{color}/camera_info", qos.SENSOR)
        self._depth_pub = self.create_publisher(Image, f"{depth}/image_raw", qos.SENSOR)
        self._depth_info_pub = self.create_publisher(CameraInfo, f"{depth}/camera_info", qos.SENSOR)
        self._infra_pub = self.create_publisher(Image, INFRA_TOPIC.lstrip("/"), qos.SENSOR)
        self._gt_pose_pub = self.create_publisher(PoseStamped, "minebl/ground_truth/pose", qos.RELIABLE)
        self._gt_targets_pub = self.create_publisher(TargetArray, "minebl/ground_truth/targets", qos.RELIABLE)
        self._gt_det_pub = self.create_publisher(NodeDetectionArray, "minebl/ground_truth/detections", qos.RELIABLE)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", qos.RELIABLE)
        self._odom_pub = self.create_publisher(Odometry, ODOM_TOPIC, qos.RELIABLE)
        self._imu_pub = self.create_publisher(Imu, IMU_TOPIC, IMU_QOS)
        self._tf = TFBroadcaster(self)
        self._tf_static = StaticTFBroadcaster(self)
        self._robot_thread: threading.Thread | None = None
        self.robot_published = {"odom": 0, "imu": 0}
        self._rate = diag.RateMeter()
        self._read_times: list[float] = []
        self._error = ""
        self._lock = threading.Lock()
        self._source: FrameSource | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._params = ParamBinding(self, SPECS, CameraConfig.build, self._restart)
        self._restart(self._params.snapshot)
        self.create_timer(1.0, self._publish_diagnostics)

    def _make_source(self, cfg: CameraConfig) -> FrameSource:
        if cfg.source == "realsense":
            from minebl_ros.sources.realsense import RealSenseSource

            return RealSenseSource(cfg.realsense)
        return SimSource(cfg.simulator, loop=cfg.loop)

    def _restart(self, cfg: CameraConfig) -> None:
        self._stop_worker()
        self._source = self._make_source(cfg)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, args=(self._source, cfg), daemon=True)
        self._thread.start()
        if cfg.robot is not None and isinstance(self._source, SimSource):
            self._robot_thread = threading.Thread(
                target=self._run_robot, args=(self._source, cfg.robot, cfg), daemon=True
            )
            self._robot_thread.start()

    def _stop_worker(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self._robot_thread is not None:
            self._robot_thread.join(timeout=5.0)
            self._robot_thread = None
        if self._source is not None:
            self._source.stop()

    def _run(self, source: FrameSource, cfg: CameraConfig) -> None:
        try:
            source.start()
        except SourceError as exc:
            self._error = str(exc)
            self.get_logger().error(f"camera source failed to start: {exc}")
            return
        while not self._stop.is_set():
            t0 = time.perf_counter()
            try:
                frame = source.read(timeout=0.5)
            except SourceError as exc:
                self._error = str(exc)
                self.get_logger().warning(f"camera source: {exc}", throttle_duration_sec=5.0)
                continue
            if frame is None:
                continue
            self._error = ""
            with self._lock:
                self._read_times.append(time.perf_counter() - t0)
            if not self.context.ok():
                return
            try:
                self._publish(frame, cfg)
            except Exception:  # noqa: BLE001 - publishers fail once SIGINT has shut the context
                if not self.context.ok():
                    return
                raise
            self._rate.tick()

    def _publish(self, frame: CameraFrame, cfg: CameraConfig) -> None:
        stamp = ns_to_stamp(frame.stamp_ns)
        header = Header(frame_id=cfg.frame_id, stamp=stamp)
        info = intrinsics_to_camera_info(frame.intrinsics, header)
        self._color_pub.publish(numpy_to_image(frame.color, "rgb8", header))
        self._color_info_pub.publish(info)
        self._depth_pub.publish(numpy_to_image(frame.depth_mm, "16UC1", header))
        self._depth_info_pub.publish(info)
        if cfg.publish_infra and frame.infra is not None:
            self._infra_pub.publish(numpy_to_image(frame.infra, "mono8", header))
        truth = frame.truth
        if truth is None:
            return
        gt_header = Header(frame_id=cfg.map_frame, stamp=stamp)
        self._gt_pose_pub.publish(pose_stamped(truth.base_in_map, gt_header))
        targets = [target_msg(str(t.id), t.position, [0.0] * 9, 0.0, 0) for t in truth.targets]
        self._gt_targets_pub.publish(target_array(targets, gt_header))
        self._gt_det_pub.publish(truth_detections_msg(truth.visible, header))

    def _run_robot(self, source: SimSource, data: SimRobotData, cfg: CameraConfig) -> None:
        """Publish the simulated odometry and IMU when their stamps come due on the source's clock."""
        mount = mount_transforms(data.camera_in_base, BASE_FRAME, cfg.frame_id)
        static_sent = False
        epoch: int | None = None
        done = -1.0  # scenario time published up to, in this pass
        rates = [s.rate_hz for s in (data.odometry_spec, data.imu_spec) if s is not None]
        # Wake at most every 10 ms and send what came due (IMU samples in pairs, as a USB IMU
        # delivers them): each wake-up takes the GIL from the renderer.
        period = max(1.0 / max(rates), ROBOT_PERIOD_S)
        while not self._stop.is_set():
            now_epoch = source.epoch_ns
            if now_epoch is None:
                self._stop.wait(period)
                continue
            if not self.context.ok():
                return
            if not static_sent:
                stamp = now_epoch * 1e-9
                self._tf_static.send([StampedTransform(e.parent, e.child, stamp, e.transform) for e in mount])
                static_sent = True
            if now_epoch != epoch:  # the first pass, or the scenario looped: start over
                epoch, done = now_epoch, -1.0
            s_now = min((source.now_ns() - epoch) * 1e-9, data.duration_s)
            try:
                for o in data.odometry_between(done + 1e-9, s_now):
                    self._publish_odom(epoch, o)
                for m in data.imu_between(done + 1e-9, s_now):
                    self._publish_imu(epoch, m)
            except Exception:  # noqa: BLE001 - publishers fail once SIGINT has shut the context
                if not self.context.ok():
                    return
                raise
            done = max(done, s_now)
            self._stop.wait(period)

    def _publish_odom(self, epoch_ns: int, o: OdomSample) -> None:
        stamp = ns_to_stamp(epoch_ns + int(round(o.t * 1e9)))
        msg = Odometry()
        msg.header = Header(frame_id=ODOM_FRAME, stamp=stamp)
        msg.child_frame_id = BASE_FRAME
        msg.pose.pose = transform_to_pose(o.pose)
        msg.pose.covariance = [float(x) for x in o.pose_covariance.reshape(36)]
        lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
        lin.x, lin.y, lin.z = (float(x) for x in o.twist_linear)
        ang.x, ang.y, ang.z = (float(x) for x in o.twist_angular)
        msg.twist.covariance = [float(x) for x in o.twist_covariance.reshape(36)]
        self._odom_pub.publish(msg)
        self._tf.send(StampedTransform(ODOM_FRAME, BASE_FRAME, epoch_ns * 1e-9 + o.t, o.pose))
        self.robot_published["odom"] += 1

    def _publish_imu(self, epoch_ns: int, m: ImuSample) -> None:
        msg = Imu()
        msg.header = Header(frame_id=IMU_OPTICAL_FRAME, stamp=ns_to_stamp(epoch_ns + int(round(m.t * 1e9))))
        msg.orientation.w = 1.0
        msg.orientation_covariance[0] = -1.0  # no orientation, as realsense-ros
        w, a = msg.angular_velocity, msg.linear_acceleration
        w.x, w.y, w.z = (float(x) for x in m.angular_velocity)
        a.x, a.y, a.z = (float(x) for x in m.linear_acceleration)
        msg.angular_velocity_covariance = [float(x) for x in m.angular_velocity_covariance.reshape(9)]
        msg.linear_acceleration_covariance = [float(x) for x in m.linear_acceleration_covariance.reshape(9)]
        self._imu_pub.publish(msg)
        self.robot_published["imu"] += 1

    def _publish_diagnostics(self) -> None:
        src = self._source
        if src is None:
            return
        with self._lock:
            times, self._read_times = self._read_times, []
        rate, target = self._rate.rate(), src.rate_hz
        name = f"{self.get_name()}: camera"
        values = {"source": self._params.snapshot.source, "configured_rate_hz": target, "rate_hz": rate}
        if times:
            values["read_ms_median"] = 1000.0 * float(np.median(times))
        for counter in ("skipped", "dropped", "losses", "reconnect_attempts", "reconnects"):
            if hasattr(src, counter):
                values[f"frames_{counter}" if counter in ("skipped", "dropped") else counter] = getattr(src, counter)
        if self._error:
            level, msg = diag.ERROR, self._error
        elif rate == 0.0:
            level, msg = diag.STALE, "no frames yet"
        elif rate < 0.9 * target:
            level, msg = diag.WARN, f"cannot keep {target:.0f} Hz: publishing {rate:.1f} Hz"
        else:
            level, msg = diag.OK, f"publishing {rate:.1f} Hz"
        self._diag_pub.publish(diag.array(self.get_clock().now().to_msg(), diag.status(name, level, msg, **values)))

    def destroy_node(self) -> None:
        self._stop_worker()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return spin_node(CameraNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
