"""What a robot records besides the camera, simulated: wheel odometry, the camera IMU and the TF tree.

From the scenario's trajectory (the same ``robot.pose_at`` / ``attitude_at`` the renderer draws
the images from) this module computes, on fixed time grids from scenario time 0:

* wheel odometry (:class:`OdomSample`, nav_msgs/Odometry on /odom and odom->base_link on /tf):
  the true planar increments between samples with a scale error, a yaw-rate bias and noise
  (``OdometrySpec``), integrated from the identity, so the odom frame is the robot's true start
  pose and drifts from map from then on. Its covariance propagates the errors it actually has
  (scale and bias as random constants of known variance, white noise), so it is honest;
* the camera IMU (:class:`ImuSample`, sensor_msgs/Imu on /camera/camera/imu, realsense-ros'
  ``unite_imu_method``): the mean angular velocity and specific force of camera_imu_optical_frame
  over each sample period, with a constant bias per axis and white noise (``ImuSpec``);
* the camera mount as realsense-ros and a URDF publish it on /tf_static
  (:func:`mount_transforms`): base_link -> camera_link -> camera_color_frame ->
  camera_color_optical_frame, and camera_link -> camera_gyro_frame -> camera_imu_optical_frame,
  composed so that base_link -> camera_color_optical_frame is exactly the scenario's
  ``camera_in_base``.

Randomness comes from ``np.random.default_rng([seed, 0x0D0E7, 0x5EED, stream])``, streams of
their own: the renderer's (``[seed, frame, stream]`` and two-word seeds) are untouched, so adding
this data changes no image, depth or ground truth.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.spatial.transform import Rotation

from minebl_ros.core.transforms import OPTICAL_IN_BODY, Transform
from minebl_ros.sim.scenario import ImuSpec, OdometrySpec, Scenario

GRAVITY = 9.80665  # m/s^2, down along map -z

ODOM_FRAME = "odom"
BASE_FRAME = "base_link"
CAMERA_LINK = "camera_link"
COLOR_BODY_FRAME = "camera_color_frame"
COLOR_OPTICAL_FRAME = "camera_color_optical_frame"
GYRO_FRAME = "camera_gyro_frame"
IMU_OPTICAL_FRAME = "camera_imu_optical_frame"

# Inside the camera (camera_link: x forward, y left, z up, at the depth origin), D455-like offsets.
COLOR_IN_LINK = Transform(np.eye(3), np.array([0.0, -0.059, 0.0]))
GYRO_IN_LINK = Transform(np.eye(3), np.array([-0.01602, -0.03022, 0.0074]))
OPTICAL_IN_FRAME = Transform(OPTICAL_IN_BODY.copy(), np.zeros(3))

_STREAM = (0x0D0E7, 0x5EED)
_ODOM_STREAM, _IMU_STREAM = 1, 2
_SMALL_VAR = 1e-6  # variance floor of the axes planar odometry does not measure (z, roll, pitch, vy)


class MountEdge(NamedTuple):
    """One static transform of the camera mount: pose of child in parent."""

    parent: str
    child: str
    transform: Transform


def mount_transforms(
    camera_in_base: Transform, base_frame: str = BASE_FRAME, color_optical_frame: str = COLOR_OPTICAL_FRAME
) -> list[MountEdge]:
    """The mount's static transforms (realsense-ros frame names), base -> the image's frame exactly.

    ``camera_in_base`` is the colour optical frame in the base frame; camera_link is placed so
    that the chain base -> camera_link -> camera_color_frame -> ``color_optical_frame`` composes to it.
    """
    link_to_optical = COLOR_IN_LINK @ OPTICAL_IN_FRAME
    base_to_link = camera_in_base @ link_to_optical.inverse()
    return [
        MountEdge(base_frame, CAMERA_LINK, base_to_link),
        MountEdge(CAMERA_LINK, COLOR_BODY_FRAME, COLOR_IN_LINK),
        MountEdge(COLOR_BODY_FRAME, color_optical_frame, OPTICAL_IN_FRAME),
        MountEdge(CAMERA_LINK, GYRO_FRAME, GYRO_IN_LINK),
        MountEdge(GYRO_FRAME, IMU_OPTICAL_FRAME, OPTICAL_IN_FRAME),
    ]


def imu_in_base(camera_in_base: Transform) -> Transform:
    """camera_imu_optical_frame in base_link, through the mount."""
    edges = {e.child: e for e in mount_transforms(camera_in_base)}
    return edges[CAMERA_LINK].transform @ edges[GYRO_FRAME].transform @ edges[IMU_OPTICAL_FRAME].transform


class OdomSample(NamedTuple):
    """One wheel-odometry message: base_link in odom at ``t`` (scenario seconds) and its twist.

    twist_linear / twist_angular are in base_link (nav_msgs/Odometry's child frame), measured over
    the period that ends at ``t``; covariances are 6x6 over (x, y, z, roll, pitch, yaw).
    """

    t: float
    pose: Transform
    twist_linear: np.ndarray
    twist_angular: np.ndarray
    pose_covariance: np.ndarray
    twist_covariance: np.ndarray


class ImuSample(NamedTuple):
    """One camera IMU message at ``t``: rad/s and m/s^2 in camera_imu_optical_frame, 3x3 covariances."""

    t: float
    angular_velocity: np.ndarray
    linear_acceleration: np.ndarray
    angular_velocity_covariance: np.ndarray
    linear_acceleration_covariance: np.ndarray


class OdometryErrors(NamedTuple):
    """The constant errors drawn for one seed: scale (fraction), yaw-rate bias (rad/s), IMU biases."""

    scale: float
    yaw_rate_bias: float
    gyro_bias: np.ndarray
    accel_bias: np.ndarray


class Drift(NamedTuple):
    """Odometry error over every window of ``distance`` metres of travel (m and degrees)."""

    distance: float
    windows: int
    median_m: float
    p95_m: float
    max_m: float
    median_yaw_deg: float
    max_yaw_deg: float


def _rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _wrap(a: np.ndarray | float) -> np.ndarray | float:
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


class SimRobotData:
    """Odometry and IMU samples of one scenario run, precomputed on their grids.

    ``odometry`` / ``imu`` default to the scenario's sections (None: that stream is absent);
    pass specs to have them for a scenario that has none. ``duration_s`` defaults to the
    scenario's. ``camera_in_base`` defaults to the scenario's.
    """

    def __init__(
        self,
        scenario: Scenario,
        odometry: OdometrySpec | None = None,
        imu: ImuSpec | None = None,
        duration_s: float | None = None,
        camera_in_base: Transform | None = None,
    ) -> None:
        self.scenario = scenario
        self.odometry_spec = odometry if odometry is not None else scenario.odometry
        self.imu_spec = imu if imu is not None else scenario.imu
        self.duration_s = float(scenario.duration_s if duration_s is None else duration_s)
        self.camera_in_base = (
            camera_in_base if camera_in_base is not None else Transform.from_xyzquat(scenario.camera_in_base)
        )
        self.imu_in_base = imu_in_base(self.camera_in_base)
        rng_o = np.random.default_rng([scenario.seed, *_STREAM, _ODOM_STREAM])
        rng_i = np.random.default_rng([scenario.seed, *_STREAM, _IMU_STREAM])
        o = self.odometry_spec or OdometrySpec()
        i = self.imu_spec or ImuSpec()
        # Constant errors first (fixed draws per stream), then the noise sequences.
        scale = o.scale_error * (1.0 if rng_o.random() < 0.5 else -1.0)
        bias = math.radians(o.yaw_rate_bias_deg_s) * (1.0 if rng_o.random() < 0.5 else -1.0)
        gyro_bias = rng_i.normal(0.0, math.radians(i.gyro_bias_deg_s), 3)
        accel_bias = rng_i.normal(0.0, i.accel_bias, 3)
        self.errors = OdometryErrors(scale, bias, gyro_bias, accel_bias)
        p0 = scenario.robot.pose_at(0.0)
        self.odom_in_map = Transform(_rot_z(p0[2]), np.array([p0[0], p0[1], 0.0]))
        """True pose of the odom frame in map: the robot's (planar) start pose."""
        self._odom: list[OdomSample] = self._make_odometry(o, rng_o) if self.odometry_spec is not None else []
        self._imu: list[ImuSample] = self._make_imu(i, rng_i) if self.imu_spec is not None else []
        self._odom_t = np.array([s.t for s in self._odom])
        self._imu_t = np.array([s.t for s in self._imu])

    # -- truth -----------------------------------------------------------------------------------

    def base_pose(self, t: float) -> Transform:
        """base_link in map at t, as the renderer's TunnelSimulator.base_pose."""
        x, y, yaw = self.scenario.robot.pose_at(t)
        roll, pitch = self.scenario.robot.attitude_at(t)
        return Transform(Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix(), np.array([x, y, 0.0]))

    def true_base_in_odom(self, t: float) -> Transform:
        """Where base_link truly is in the odom frame at t (what a perfect odometry would report)."""
        return self.odom_in_map.inverse() @ self.base_pose(t)

    # -- samples ---------------------------------------------------------------------------------

    @property
    def odometry(self) -> list[OdomSample]:
        return list(self._odom)

    @property
    def imu(self) -> list[ImuSample]:
        return list(self._imu)

    def odometry_between(self, t0: float, t1: float) -> list[OdomSample]:
        """Odometry samples with t0 <= t <= t1 (scenario seconds)."""
        a, b = np.searchsorted(self._odom_t, [t0 - 1e-9, t1 + 1e-9])
        return self._odom[a:b]

    def imu_between(self, t0: float, t1: float) -> list[ImuSample]:
        """IMU samples with t0 <= t <= t1 (scenario seconds)."""
        a, b = np.searchsorted(self._imu_t, [t0 - 1e-9, t1 + 1e-9])
        return self._imu[a:b]

    def _make_odometry(self, spec: OdometrySpec, rng: np.random.Generator) -> list[OdomSample]:
        dt = 1.0 / spec.rate_hz
        n = int(math.floor(self.duration_s * spec.rate_hz + 1e-9)) + 1
        t = np.arange(n) * dt
        truth = np.array([self.scenario.robot.pose_at(float(tk)) for tk in t])
        noise_v = rng.standard_normal(n)
        noise_w = rng.standard_normal(n)
        s, b = self.errors.scale, self.errors.yaw_rate_bias
        sig_s, sig_b = spec.scale_error, math.radians(spec.yaw_rate_bias_deg_s)
        sig_w = math.radians(spec.yaw_rate_noise_deg_s)
        c2 = spec.covariance_scale
        roll_var = 0.26 * math.radians(self.scenario.robot.bump_deg) ** 2 + _SMALL_VAR
        x = np.zeros(3)  # odometry's own planar pose in odom
        P = np.diag([0.0, 0.0, 0.0, sig_s**2, sig_b**2])  # error (x, y, yaw) with scale and bias
        out: list[OdomSample] = []
        lin, ang = np.zeros(3), np.zeros(3)
        twist_cov = np.diag([_SMALL_VAR] * 6)
        for k in range(n):
            if k:
                (x0, y0, th0), (x1, y1, th1) = truth[k - 1], truth[k]
                c, sn = math.cos(th0), math.sin(th0)
                dx = c * (x1 - x0) + sn * (y1 - y0)
                dy = -sn * (x1 - x0) + c * (y1 - y0)
                dth = float(_wrap(th1 - th0))
                sig_d = spec.speed_noise * abs(dx)
                dx_m = dx * (1.0 + s) + sig_d * noise_v[k]
                dy_m = dy * (1.0 + s)
                dth_m = dth + b * dt + sig_w * dt * noise_w[k]
                co, so = math.cos(x[2]), math.sin(x[2])
                rx, ry = co * dx - so * dy, so * dx + co * dy  # true increment in odom axes
                F = np.eye(5)
                F[0, 2], F[1, 2] = -ry, rx
                F[0, 3], F[1, 3] = rx, ry
                F[2, 4] = dt
                Q = np.zeros((5, 5))
                u = np.array([co, so])
                Q[:2, :2] = sig_d**2 * np.outer(u, u)
                Q[2, 2] = (sig_w * dt) ** 2
                P = F @ P @ F.T + Q
                x = np.array([x[0] + co * dx_m - so * dy_m, x[1] + so * dx_m + co * dy_m, float(_wrap(x[2] + dth_m))])
                lin = np.array([dx_m / dt, dy_m / dt, 0.0])
                ang = np.array([0.0, 0.0, dth_m / dt])
                v, vy = dx / dt, dy / dt
                twist_cov = np.diag(
                    [
                        (sig_s * v) ** 2 + (spec.speed_noise * v) ** 2 + _SMALL_VAR,
                        (sig_s * vy) ** 2 + _SMALL_VAR,
                        _SMALL_VAR,
                        _SMALL_VAR,
                        _SMALL_VAR,
                        sig_b**2 + sig_w**2 + _SMALL_VAR,
                    ]
                )
            pose_cov = np.diag([0.0, 0.0, _SMALL_VAR, roll_var, roll_var, 0.0])
            idx = (0, 1, 5)
            for a in range(3):
                for bb in range(3):
                    pose_cov[idx[a], idx[bb]] = P[a, bb]
            pose_cov[0, 0] += _SMALL_VAR
            pose_cov[1, 1] += _SMALL_VAR
            pose_cov[5, 5] += _SMALL_VAR
            pose = Transform(_rot_z(x[2]), np.array([x[0], x[1], 0.0]))
            out.append(OdomSample(float(t[k]), pose, lin.copy(), ang.copy(), c2 * pose_cov, c2 * twist_cov))
        return out

    def _imu_poses(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rotations (N, 3, 3) and positions (N, 3) of camera_imu_optical_frame in map."""
        robot = self.scenario.robot
        eul = np.empty((len(times), 3))
        pos = np.zeros((len(times), 3))
        for k, tk in enumerate(times):
            x, y, yaw = robot.pose_at(float(tk))
            roll, pitch = robot.attitude_at(float(tk))
            eul[k] = (yaw, pitch, roll)
            pos[k, :2] = (x, y)
        R_base = Rotation.from_euler("ZYX", eul).as_matrix()
        R = R_base @ self.imu_in_base.rotation
        p = pos + R_base @ self.imu_in_base.translation
        return R, p

    def _make_imu(self, spec: ImuSpec, rng: np.random.Generator) -> list[ImuSample]:
        dt = 1.0 / spec.rate_hz
        n = int(math.floor(self.duration_s * spec.rate_hz + 1e-9)) + 1
        t = np.arange(n) * dt
        # Poses on the half-step grid from t0 - dt to t_end + dt: index 2k + 2 is sample k.
        half = (np.arange(2 * n + 3) - 2) * (dt / 2.0)
        R, p = self._imu_poses(half)
        k = np.arange(n)
        c = 2 * k + 2
        rel = np.einsum("nji,njk->nik", R[c - 1], R[c + 1])  # R(t - dt/2)^T R(t + dt/2)
        omega = Rotation.from_matrix(rel).as_rotvec() / dt  # mean rate over the period, IMU frame
        acc_map = (p[c + 2] - 2.0 * p[c] + p[c - 2]) / dt**2  # mean acceleration over the period
        f_map = acc_map + np.array([0.0, 0.0, GRAVITY])
        f = np.einsum("nji,nj->ni", R[c], f_map)
        sig_g, sig_a = math.radians(spec.gyro_noise_deg_s), spec.accel_noise
        omega_m = omega + self.errors.gyro_bias + sig_g * rng.standard_normal((n, 3))
        f_m = f + self.errors.accel_bias + sig_a * rng.standard_normal((n, 3))
        gyro_cov = np.eye(3) * (sig_g**2 + math.radians(spec.gyro_bias_deg_s) ** 2)
        acc_cov = np.eye(3) * (sig_a**2 + spec.accel_bias**2)
        return [ImuSample(float(t[j]), omega_m[j], f_m[j], gyro_cov, acc_cov) for j in range(n)]

    def true_imu(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Noise- and bias-free (angular velocity, specific force) at t, for tests."""
        spec = self.imu_spec or ImuSpec()
        dt = 1.0 / spec.rate_hz
        R, p = self._imu_poses(np.array([t - dt, t - dt / 2.0, t, t + dt / 2.0, t + dt]))
        omega = Rotation.from_matrix(R[1].T @ R[3]).as_rotvec() / dt
        acc = (p[4] - 2.0 * p[2] + p[0]) / dt**2
        return omega, R[2].T @ (acc + np.array([0.0, 0.0, GRAVITY]))


def relative_drift(data: SimRobotData, distance: float = 10.0) -> Drift:
    """Odometry error over every ``distance`` m of true travel (relative pose error, as in RPE).

    For each start sample, the end sample where the true path length first reaches ``distance``:
    the position error of the odometry's increment against the true one, and its yaw error.
    """
    samples = data.odometry
    if len(samples) < 2:
        raise ValueError("no odometry samples")
    true = [data.true_base_in_odom(s.t) for s in samples]
    xy = np.array([tr.translation[:2] for tr in true])
    path = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    errs, yaws = [], []
    for i in range(len(samples)):
        j = int(np.searchsorted(path, path[i] + distance))
        if j >= len(samples):
            break
        d_true = true[i].inverse() @ true[j]
        d_odom = samples[i].pose.inverse() @ samples[j].pose
        errs.append(float(np.linalg.norm(d_odom.translation[:2] - d_true.translation[:2])))
        yaws.append(abs(math.degrees(float(_wrap(d_odom.yaw() - d_true.yaw())))))
    if not errs:
        raise ValueError(f"the robot travels less than {distance} m")
    e = np.array(errs)
    return Drift(
        distance,
        len(errs),
        float(np.median(e)),
        float(np.percentile(e, 95)),
        float(e.max()),
        float(np.median(yaws)),
        float(np.max(yaws)),
    )
