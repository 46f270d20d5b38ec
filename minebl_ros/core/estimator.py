"""Continuous localization: an error-state EKF of base_link in the map, between and across anchor fixes.

The state is base_link's pose in ``map`` (R, p), its body-frame velocity (v, w), the gyro bias
(base axes), and two odometry corrections: a scale factor on the odometry's translation and a
yaw-rate bias (rad/s about base z). Wheel odometry drifts by both (a few per cent and about half a
degree per second are typical), and both are observable while anchors are in view, so the
estimator carries the robot through an anchor-free stretch better than the odometry alone.

Error state (17): [dp(3), dtheta(3), dv(3), dw(3), dbg(3), ds, dc], with R = Exp(dtheta) R_hat and
p = p_hat + dp: the left perturbation about the fixed map axes of :mod:`minebl_ros.core.pose`, so
the 6x6 pose block is the covariance a PoseWithCovarianceStamped carries.

Prediction over an interval, from what covers it:

- wheel odometry (odom->base_link samples, interpolated at the interval's ends): translation
  (1 + s) times the odometry's; rotation from the gyro when the IMU covers the interval, else the
  odometry's rotation corrected by the yaw-rate bias. Process noise from the odometry's reported
  twist covariance, with floors proportional to the motion and to time;
- the gyro alone: rotation from the gyro, translation at constant velocity;
- neither: constant velocity (white-noise acceleration).

Correction by every identified anchor on its own: its measured centre in the camera frame with the
3x3 covariance the ranging computes, through the camera mount, gated by chi-square (3 dof). Frames
whose stamp is older than the latest state are applied in stamp order: the state is kept as
checkpoints over a short window and the later frames are replayed. Sustained gate failures or an
uncertainty beyond use mark the estimate diverged; the caller falls back to global identification.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from minebl_ros.core.arrays import skew
from minebl_ros.core.errors import MineblError
from minebl_ros.core.motion import camera_prior_from_base
from minebl_ros.core.pose import matrix_to_rotvec, rotvec_to_matrix
from minebl_ros.core.stats import chi2_ppf
from minebl_ros.core.transforms import Transform
from minebl_ros.core.types import PosePrior

N = 17
P_, TH, V_, W_, BG, S_, C_ = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15), 15, 16
_EZ = np.array([0.0, 0.0, 1.0])
MAX_INPUT_AGE = 30.0
"""Odometry and IMU samples older than this (s) behind the newest are dropped whatever the estimate needs."""


class EstimatorError(MineblError, ValueError):
    """Input the estimator cannot use; the message names the fault."""


@dataclass(frozen=True)
class EstimatorConfig:
    """Noise model and limits of :class:`Estimator`.

    Floors of the odometry's process noise (added to what its twist covariance gives):
    ``odom_translation_noise`` (fraction of the distance, white per increment), ``odom_position_density``
    (m/sqrt(s)), ``odom_rotation_noise`` (fraction of the turned angle), ``odom_rotation_density``
    (rad/sqrt(s)); ``odom_vertical_density`` (m/sqrt(s), along base z) and ``odom_tilt_density``
    (rad/sqrt(s), roll and pitch) for what a planar odometry does not see of an uneven floor. The floor's
    grade is carried by the pitch (the gyro), so the vertical density only covers bumps of a centimetre
    or so over an anchor-free stretch: a looser one lets the first distant anchor after the stretch pull
    the height by its along-ray error.
    ``gyro_noise_density`` (rad/s/sqrt(Hz)) floor of the gyro's; ``gyro_bias_walk`` (rad/s/sqrt(s)).
    Constant-velocity model: ``accel_sigma`` (m/s^2/sqrt(Hz)), ``angular_accel_sigma``.
    Initial uncertainty of the velocity, gyro bias, odometry scale and yaw-rate bias:
    ``speed_sigma``, ``rate_sigma``, ``gyro_bias_sigma``, ``odom_scale_sigma``, ``odom_yaw_rate_sigma``;
    their random walks ``odom_scale_walk`` (1/sqrt(s)), ``odom_yaw_rate_walk`` (rad/s/sqrt(s)).

    ``gate_probability``: an anchor's innovation falls inside its gate with this probability
    (chi-square, 3 dof). ``anchor_sigma``: survey uncertainty of the anchors (m, isotropic).
    ``window``: seconds of checkpoints kept for applying late frames; older frames are refused.
    ``divergence_time``: every anchor of every frame failing its gate for this long is divergence;
    ``max_position_sigma``: position uncertainty (m, largest axis) beyond which the estimate is lost.
    ``input_timeout``: odometry or IMU silent for this long is not used to predict.
    ``range_correlation_time`` (s) and ``lateral_correlated_fraction``: how an anchor's measurement
    error carries over to its next frames (see :func:`_correlated`); 0 (the default) treats frames as
    independent. On the rendered `sparse` scenario the along-ray error correlates 0.87 over 0.1 s and
    0.42 over 1 s, the lateral about 0.3 at any lag: at camera rates of 10 Hz and more the independent
    model is overconfident (BENCHMARKS.md); the inflation, though, also discards the frame-to-frame
    information a correlated error still carries, and is underconfident on white noise.
    ``max_step``: longest prediction step (s). ``max_coast``: without odometry, this long (s) with no
    anchor accepted is a lost estimate too (the gyro and constant velocity do not carry a robot far).
    """

    odom_translation_noise: float = 0.003
    odom_position_density: float = 0.0005
    odom_rotation_noise: float = 0.003
    odom_rotation_density: float = 0.0005
    odom_vertical_density: float = 0.005
    odom_tilt_density: float = 0.005
    gyro_noise_density: float = 0.0003
    gyro_bias_walk: float = 1e-5
    accel_sigma: float = 0.3
    angular_accel_sigma: float = 0.3
    speed_sigma: float = 1.0
    rate_sigma: float = 0.5
    gyro_bias_sigma: float = 0.02
    odom_scale_sigma: float = 0.05
    odom_yaw_rate_sigma: float = math.radians(2.0)
    odom_scale_walk: float = 1e-4
    odom_yaw_rate_walk: float = 1e-4
    gate_probability: float = 0.9999
    anchor_sigma: float = 0.0
    window: float = 1.0
    divergence_time: float = 1.0
    max_position_sigma: float = 3.0
    input_timeout: float = 0.5
    max_step: float = 0.05
    max_coast: float = 1.0
    range_correlation_time: float = 0.0
    lateral_correlated_fraction: float = 0.3

    def __post_init__(self) -> None:
        for name, v in self.__dict__.items():
            if not (isinstance(v, float | int) and math.isfinite(v) and v >= 0.0):
                raise EstimatorError(f"{name} must be finite and >= 0, got {v}")
        if not 0.0 < self.gate_probability < 1.0:
            raise EstimatorError(f"gate_probability must lie in (0, 1), got {self.gate_probability}")
        for name in ("window", "divergence_time", "max_position_sigma", "input_timeout", "max_step"):
            if getattr(self, name) <= 0.0:
                raise EstimatorError(f"{name} must be positive, got {getattr(self, name)}")

    @property
    def gate(self) -> float:
        return chi2_ppf(self.gate_probability, 3)


class AnchorObservation(NamedTuple):
    """One identified anchor: its map position, its measured centre in the camera frame and that's 3x3 covariance."""

    anchor_id: str
    anchor_in_map: np.ndarray
    position: np.ndarray
    covariance: np.ndarray


class AnchorUpdate(NamedTuple):
    """How one anchor fared: its innovation's chi-square (3 dof) and whether it passed the gate."""

    anchor_id: str
    chi2: float
    accepted: bool


@dataclass(frozen=True, eq=False)
class EstimateState:
    """The estimate at ``stamp``: base_link in map with 6x6 covariance (map-axes convention), body velocities.

    ``twist_covariance``: 6x6 of [v, w] (base axes). ``source``: what predicted the last step
    ("odometry", "odometry+gyro", "gyro", "constant velocity" or "fix").
    """

    stamp: float
    base_in_map: Transform
    covariance: np.ndarray
    linear_velocity: np.ndarray
    angular_velocity: np.ndarray
    twist_covariance: np.ndarray
    source: str


class FrameOutcome(NamedTuple):
    """Result of :meth:`Estimator.add_frame`: the per-anchor updates, the state at the frame, and why if refused."""

    updates: list[AnchorUpdate]
    state: EstimateState | None
    reason: str = ""


@dataclass(eq=False)
class _State:
    t: float
    R: np.ndarray
    p: np.ndarray
    v: np.ndarray
    w: np.ndarray
    bg: np.ndarray
    s: float
    c: float
    P: np.ndarray
    source: str = "fix"
    fail_since: float | None = None  # first frame of the current run whose anchors all failed their gates
    failures: int = 0  # anchor measurements failed in that run
    corrected: float = 0.0  # stamp of the last accepted anchor (or the fix)
    seen: dict[str, float] = field(default_factory=dict)  # anchor id -> stamp it last corrected the state

    def copy(self) -> _State:
        return _State(
            self.t,
            self.R.copy(),
            self.p.copy(),
            self.v.copy(),
            self.w.copy(),
            self.bg.copy(),
            self.s,
            self.c,
            self.P.copy(),
            self.source,
            self.fail_since,
            self.failures,
            self.corrected,
            dict(self.seen),
        )


@dataclass(eq=False)
class _Frame:
    stamp: float
    observations: list[AnchorObservation]
    mount: Transform


class _OdomSample(NamedTuple):
    t: float
    pose: Transform
    twist_cov: np.ndarray | None


class _ImuSample(NamedTuple):
    t: float
    gyro: np.ndarray
    var: float | None


class Estimator:
    """Error-state EKF of base_link in map (see the module docstring).

    Feed :meth:`add_odometry` (odom->base_link samples), :meth:`add_imu` (gyro, base axes) and
    :meth:`add_frame` (identified anchors of one camera frame); start it with :meth:`initialize`
    (a global fix or /initialpose). :meth:`state_at` gives the estimate at any stamp within the
    inputs; :meth:`camera_prior` the camera pose prior for anchor identification.
    """

    def __init__(self, camera_in_base: Transform, config: EstimatorConfig = EstimatorConfig()) -> None:
        self.config = config
        self.camera_in_base = camera_in_base
        self._odom: list[_OdomSample] = []
        self._imu: list[_ImuSample] = []
        self.reset()

    # ------------------------------------------------------------------------------------------
    # Lifecycle

    def reset(self, reason: str = "") -> None:
        """Forget the estimate (inputs are kept): the next fix starts it again."""
        self._checkpoints: list[_State] = []
        self._frames: list[_Frame] = []
        self._head: _State | None = None
        self.diverged_reason = reason

    @property
    def initialized(self) -> bool:
        return bool(self._checkpoints)

    @property
    def stamp(self) -> float | None:
        """Stamp of the newest checkpoint (fix, frame or prediction), or None before the first fix."""
        return self._checkpoints[-1].t if self._checkpoints else None

    def initialize(self, stamp: float, base_in_map: Transform, covariance: np.ndarray) -> None:
        """Start (or restart) from a pose with its 6x6 covariance: a global fix or an initial pose."""
        cov = np.asarray(covariance, dtype=float)
        if cov.shape != (6, 6) or not np.all(np.isfinite(cov)):
            raise EstimatorError(f"initial covariance must be a finite 6x6 matrix, got shape {cov.shape}")
        cov = 0.5 * (cov + cov.T)
        if np.linalg.eigvalsh(cov)[0] <= 0.0:
            raise EstimatorError("initial covariance is not positive definite")
        if not (math.isfinite(stamp) and np.all(np.isfinite(base_in_map.translation))):
            raise EstimatorError("initial pose or stamp is not finite")
        cfg = self.config
        P = np.zeros((N, N))
        P[:6, :6] = cov
        P[V_, V_] = cfg.speed_sigma**2 * np.eye(3)
        P[W_, W_] = cfg.rate_sigma**2 * np.eye(3)
        P[BG, BG] = cfg.gyro_bias_sigma**2 * np.eye(3)
        P[S_, S_] = cfg.odom_scale_sigma**2
        P[C_, C_] = cfg.odom_yaw_rate_sigma**2
        keep = self._checkpoints[-1] if self._checkpoints else None
        self.reset()
        st = _State(float(stamp), base_in_map.rotation.copy(), base_in_map.translation.copy(), *_zeros(3), 0.0, 0.0, P)
        st.corrected = float(stamp)
        if keep is not None:  # calibration learnt so far survives a re-initialisation
            st.bg, st.s, st.c = keep.bg.copy(), keep.s, keep.c
            st.P[12:, 12:] = keep.P[12:, 12:]
        self._checkpoints = [st]

    # ------------------------------------------------------------------------------------------
    # Inputs

    def add_odometry(self, stamp: float, odom_to_base: Transform, twist_covariance: np.ndarray | None = None) -> None:
        """One odom->base_link sample; ``twist_covariance``: the 6x6 body twist covariance it reports."""
        if not (math.isfinite(stamp) and np.all(np.isfinite(odom_to_base.translation))):
            raise EstimatorError("odometry stamp or pose is not finite")
        if not np.all(np.isfinite(odom_to_base.rotation)):
            raise EstimatorError("odometry rotation is not finite")
        cov = None
        if twist_covariance is not None:
            cov = np.asarray(twist_covariance, dtype=float).reshape(6, 6)
            cov = None if not np.all(np.isfinite(cov)) or np.all(cov == 0.0) else cov
        if self._odom and stamp <= self._odom[-1].t:
            if stamp < self._odom[-1].t - self.config.window:
                self._odom.clear()  # time went back (a bag looping): start the odometry over
            else:
                return  # a duplicate or out-of-order sample: the stream is monotonic
        self._odom.append(_OdomSample(float(stamp), odom_to_base, cov))
        self._prune(stamp)

    def add_imu(self, stamp: float, gyro_in_base: np.ndarray, variance: float | None = None) -> None:
        """One gyro sample (rad/s) in base axes; ``variance``: its per-axis variance (rad/s)^2 if reported."""
        g = np.asarray(gyro_in_base, dtype=float).reshape(3)
        if not (math.isfinite(stamp) and np.all(np.isfinite(g))):
            raise EstimatorError("IMU stamp or angular velocity is not finite")
        if self._imu and stamp <= self._imu[-1].t:
            if stamp < self._imu[-1].t - self.config.window:
                self._imu.clear()
            else:
                return
        var = float(variance) if variance is not None and math.isfinite(variance) and variance > 0 else None
        self._imu.append(_ImuSample(float(stamp), g, var))
        self._prune(stamp)

    def _prune(self, now: float) -> None:
        # Keep what the oldest checkpoint still needs to predict from (at most MAX_INPUT_AGE s).
        horizon = now - self.config.window - 2.0 * self.config.input_timeout
        if self._checkpoints:
            horizon = max(min(horizon, self._checkpoints[0].t - self.config.input_timeout), now - MAX_INPUT_AGE)
        for buf in (self._odom, self._imu):
            k = _first_at_or_after(buf, horizon) if buf and buf[0].t < horizon else 0
            if k > 1:
                del buf[: k - 1]  # keep one sample before the horizon to interpolate from

    # ------------------------------------------------------------------------------------------
    # Measurements

    def add_frame(
        self, stamp: float, observations: Sequence[AnchorObservation], camera_in_base: Transform | None = None
    ) -> FrameOutcome:
        """Correct by each identified anchor of the frame at ``stamp``, in stamp order with the frames kept."""
        if not self._checkpoints:
            return FrameOutcome([], None, "not initialised: needs a global fix or /initialpose")
        obs = [_checked(o) for o in observations]
        newest = self._checkpoints[-1].t
        if stamp < newest - self.config.window:
            return FrameOutcome(
                [], None, f"frame {newest - stamp:.3f} s older than the estimate (window {self.config.window} s)"
            )
        if stamp < self._checkpoints[0].t:
            return FrameOutcome([], None, "frame older than the fix the estimate started from")
        frame = _Frame(float(stamp), obs, camera_in_base or self.camera_in_base)
        # Roll back to the last checkpoint at or before the frame; replay the later frames after it.
        k = _last_at_or_before(self._checkpoints, stamp)
        start = self._checkpoints[k].t
        replay = [f for f in self._frames if f.stamp > start]
        del self._checkpoints[k + 1 :]
        self._frames = [f for f in self._frames if f.stamp <= start]
        self._head = None
        out: FrameOutcome | None = None
        for f in sorted([*replay, frame], key=lambda f: f.stamp):
            res = self._apply(f)
            if f is frame:
                out = res
            if not self._checkpoints:  # diverged during the replay
                break
        self._trim()
        assert out is not None or not self._checkpoints
        return out if out is not None else FrameOutcome([], None, self.diverged_reason)

    def _apply(self, frame: _Frame) -> FrameOutcome:
        st = self._predict_from(self._checkpoints[-1], frame.stamp)
        cfg = self.config
        updates = []
        Rc, tc = frame.mount.rotation, frame.mount.translation
        for o in frame.observations:
            Rt = st.R.T
            d = o.anchor_in_map - st.p
            h = Rc.T @ (Rt @ d - tc)
            H = np.zeros((3, N))
            A = Rc.T @ Rt
            H[:, P_] = -A
            H[:, TH] = A @ skew(d)
            Rz = o.covariance + cfg.anchor_sigma**2 * np.eye(3)
            last = st.seen.get(o.anchor_id)
            if cfg.range_correlation_time > 0.0 and last is not None and frame.stamp > last:
                Rz = Rz + _correlated(o, frame.stamp - last, cfg)
            y = o.position - h
            S = H @ st.P @ H.T + Rz
            try:
                Si_y = np.linalg.solve(S, y)
            except np.linalg.LinAlgError:
                updates.append(AnchorUpdate(o.anchor_id, float("inf"), False))
                continue
            d2 = float(y @ Si_y)
            if d2 > cfg.gate:
                updates.append(AnchorUpdate(o.anchor_id, d2, False))
                continue
            K = np.linalg.solve(S, H @ st.P).T
            _inject(st, K @ y)
            IKH = np.eye(N) - K @ H
            st.P = _sym(IKH @ st.P @ IKH.T + K @ Rz @ K.T)
            st.seen[o.anchor_id] = frame.stamp
            updates.append(AnchorUpdate(o.anchor_id, d2, True))
        self._frames.append(frame)
        self._checkpoints.append(st)
        reason = self._check_divergence(frame.stamp, updates, st)
        if reason:
            self.reset(reason)
            return FrameOutcome(updates, None, reason)
        return FrameOutcome(updates, _public(st), "")

    def _check_divergence(self, stamp: float, updates: list[AnchorUpdate], st: _State) -> str:
        """Why the estimate is no longer usable, or "": too uncertain, or every anchor of every frame
        failing its gate for divergence_time (at least three measurements)."""
        cfg = self.config
        sig = math.sqrt(float(np.linalg.eigvalsh(st.P[P_, P_])[-1]))
        if sig > cfg.max_position_sigma:
            return f"lost: position uncertainty {sig:.2f} m exceeds max_position_sigma {cfg.max_position_sigma} m"
        if any(u.accepted for u in updates):
            st.corrected = stamp
        elif not self._odometry_active(stamp) and stamp - st.corrected > cfg.max_coast:
            return f"lost: no anchor for {stamp - st.corrected:.2f} s without odometry (max_coast {cfg.max_coast} s)"
        if not updates:
            return ""
        if any(u.accepted for u in updates):
            st.fail_since, st.failures = None, 0
            return ""
        if st.fail_since is None:
            st.fail_since = stamp
        st.failures += len(updates)
        span = stamp - st.fail_since
        if span >= cfg.divergence_time and st.failures >= 3:
            worst = max(u.chi2 for u in updates)
            return (
                f"diverged: all {st.failures} anchor measurements over {span:.2f} s failed their gates "
                f"(latest chi2 up to {worst:.0f}, gate {cfg.gate:.1f})"
            )
        return ""

    def _odometry_active(self, stamp: float) -> bool:
        """Odometry carries the estimate at ``stamp``: a sample within input_timeout before it (or later).

        Not the model of the last prediction step: a frame a few ms newer than the newest odometry
        sample ends on a constant-velocity step (at the odometry's last velocity) and is still carried.
        """
        od = self._odom
        return bool(od) and od[0].t <= stamp + 1e-9 and od[-1].t >= stamp - self.config.input_timeout

    def _trim(self) -> None:
        if not self._checkpoints:
            return
        horizon = self._checkpoints[-1].t - self.config.window
        k = _last_at_or_before(self._checkpoints, horizon)
        if k > 0:
            del self._checkpoints[:k]
        self._frames = [f for f in self._frames if f.stamp > self._checkpoints[0].t]

    # ------------------------------------------------------------------------------------------
    # Queries

    def state_at(self, stamp: float) -> EstimateState | None:
        """The estimate at ``stamp`` (predicted from the last checkpoint before it); None if uninitialised."""
        if not self._checkpoints:
            return None
        k = _last_at_or_before(self._checkpoints, stamp)
        base = self._checkpoints[k]
        if k == len(self._checkpoints) - 1 and self._head is not None and base.t <= self._head.t <= stamp:
            base = self._head
        st = self._predict_from(base, max(stamp, base.t))
        if k == len(self._checkpoints) - 1:
            self._head = st
            self._checkpoint_prediction(st)
        return _public(st)

    def _checkpoint_prediction(self, st: _State) -> None:
        """Keep a predicted state as a checkpoint once it is covered by the inputs, so queries far from the
        last frame do not integrate the whole stretch again (and a late frame replays from close by)."""
        last = self._checkpoints[-1]
        if st.t - last.t < 0.1 or st.t > self._input_horizon():
            return
        self._checkpoints.append(st.copy())
        self._trim()
        self._check_lost(st)

    def _check_lost(self, st: _State) -> None:
        sig = math.sqrt(float(np.linalg.eigvalsh(st.P[P_, P_])[-1]))
        if sig > self.config.max_position_sigma:
            self.reset(
                f"lost: position uncertainty {sig:.2f} m exceeds max_position_sigma {self.config.max_position_sigma} m"
            )

    def _input_horizon(self) -> float:
        """Newest stamp the active inputs cover (inf with none active: constant velocity needs no input)."""
        ends = []
        latest = max([b[-1].t for b in (self._odom, self._imu) if b], default=None)
        for buf in (self._odom, self._imu):
            if buf and latest is not None and latest - buf[-1].t <= self.config.input_timeout:
                ends.append(buf[-1].t)
        return min(ends) if ends else math.inf

    def odometry_at(self, stamp: float) -> Transform | None:
        """odom->base_link at ``stamp`` interpolated from the odometry received, or None outside it."""
        od = self._odom
        if not od or stamp < od[0].t - 1e-9 or stamp > od[-1].t + 1e-9:
            return None
        pose, cov = _interpolate(od, stamp)
        return pose if cov is not None else None

    @property
    def latest_input(self) -> float | None:
        """Stamp of the newest odometry or IMU sample."""
        return max([b[-1].t for b in (self._odom, self._imu) if b], default=None)

    def camera_prior(self, stamp: float) -> PosePrior | None:
        """The camera pose predicted at ``stamp`` with its 6x6 covariance, for anchor identification."""
        st = self.state_at(stamp)
        if st is None:
            return None
        age = max(0.0, stamp - (self._frames[-1].stamp if self._frames else self._checkpoints[0].t))
        return camera_prior_from_base(st.base_in_map, st.covariance, self.camera_in_base, age)

    # ------------------------------------------------------------------------------------------
    # Prediction

    def _predict_from(self, st0: _State, t1: float) -> _State:
        st = st0.copy()
        while st.t < t1:
            t_next = min(t1, st.t + self.config.max_step)
            if t1 - t_next < 1e-6:
                t_next = t1  # end exactly at t1: checkpoints carry their frame's stamp
            # Break steps at the odometry's ends so each step has one model.
            for edge in self._odom_edges():
                if st.t < edge < t_next:
                    t_next = edge
            self._step(st, t_next)
        return st

    def _odom_edges(self) -> list[float]:
        return [self._odom[0].t, self._odom[-1].t] if self._odom else []

    def _odom_interval(self, t0: float, t1: float) -> tuple[Transform, np.ndarray | None] | None:
        """The odometry's motion from t0 to t1 (body frame at t0) and its twist covariance, or None."""
        od = self._odom
        if not od or t0 < od[0].t - 1e-9 or t1 > od[-1].t + 1e-9:
            return None
        a, ca = _interpolate(od, t0)
        b, cb = _interpolate(od, t1)
        if ca is None or cb is None:
            return None  # a gap in the odometry longer than input_timeout
        return a.inverse() @ b, cb

    def _gyro_mean(self, t0: float, t1: float) -> tuple[np.ndarray, float | None] | None:
        imu = self._imu
        if not imu or t1 > imu[-1].t + 1e-3 or t0 < imu[0].t - 1e-3:
            return None
        i = _first_at_or_after(imu, t0)
        j = _first_after(imu, t1)
        sel = imu[i:j] if j > i else imu[max(0, i - 1) : i + 1]
        if not sel or sel[0].t - t0 > self.config.input_timeout:
            return None
        g = np.mean([s.gyro for s in sel], axis=0)
        vs = [s.var for s in sel if s.var is not None]
        # The mean of n samples over dt: the angle's variance is sigma^2 dt^2 / n.
        var = float(np.mean(vs)) * (t1 - t0) ** 2 / len(sel) if vs else None
        return g, var

    def _step(self, st: _State, t1: float) -> None:
        cfg = self.config
        dt = t1 - st.t
        if dt < 1e-6:
            st.t = t1
            return
        R0, p0 = st.R, st.p
        F = np.eye(N)
        Q = np.zeros((N, N))
        odo = self._odom_interval(st.t, t1)
        gyro = self._gyro_mean(st.t, t1)
        if odo is not None:
            D, tw = odo
            dtrans = (1.0 + st.s) * D.translation
            F[P_, TH] = -skew(R0 @ dtrans)
            F[P_, S_] = R0 @ D.translation
            dist = float(np.linalg.norm(D.translation))
            var_t = (cfg.odom_translation_noise * dist) ** 2 + cfg.odom_position_density**2 * dt
            Qt = np.diag([var_t, var_t, var_t + cfg.odom_vertical_density**2 * dt])
            tau = min(dt, self._odom_period())
            if tw is not None:
                Qt = Qt + tw[:3, :3] * dt * tau
            Q[P_, P_] = R0 @ Qt @ R0.T
            if gyro is not None:
                dR, var_r = self._gyro_rotation(st, gyro, dt, F)
                tilt = 0.0
                source = "odometry+gyro"
            else:
                dR = D.rotation @ rotvec_to_matrix(st.c * dt * _EZ)
                ang = float(np.linalg.norm(matrix_to_rotvec(D.rotation)))
                var_r = (cfg.odom_rotation_noise * ang) ** 2 + cfg.odom_rotation_density**2 * dt
                if tw is not None:
                    var_r = var_r + float(np.max(np.diag(tw)[3:])) * dt * tau
                F[TH, C_] = R0 @ dR @ _EZ * dt
                tilt = cfg.odom_tilt_density**2 * dt
                source = "odometry"
            R1 = R0 @ dR
            st.p = p0 + R0 @ dtrans
            st.v = dtrans / dt
            st.w = matrix_to_rotvec(dR) / dt
            # The velocity is observed by the increment: keep it decoupled with a modest uncertainty.
            F[V_, V_] = 0.0
            F[W_, W_] = 0.0
            Q[V_, V_] = (cfg.odom_position_density**2 / dt + (cfg.odom_translation_noise * dist / dt) ** 2) * np.eye(3)
            Q[W_, W_] = max(var_r / (dt * dt), 1e-6) * np.eye(3)
        elif gyro is not None:
            dR, var_r = self._gyro_rotation(st, gyro, dt, F)
            R1 = R0 @ dR
            dtrans = st.v * dt
            st.p = p0 + R0 @ dtrans
            F[P_, TH] = -skew(R0 @ dtrans)
            F[P_, V_] = R0 * dt
            q = cfg.accel_sigma**2
            Q[P_, P_] = q * dt**3 / 3.0 * np.eye(3)
            Q[V_, V_] = q * dt * np.eye(3)
            st.w = gyro[0] - st.bg
            F[W_, W_] = 0.0
            Q[W_, W_] = max(var_r / (dt * dt), 1e-6) * np.eye(3)
            source = "gyro"
        else:
            dR = rotvec_to_matrix(st.w * dt)
            R1 = R0 @ dR
            dtrans = st.v * dt
            st.p = p0 + R0 @ dtrans
            F[P_, TH] = -skew(R0 @ dtrans)
            F[P_, V_] = R0 * dt
            F[TH, W_] = R0 * dt
            q, qa = cfg.accel_sigma**2, cfg.angular_accel_sigma**2
            Q[P_, P_] = q * dt**3 / 3.0 * np.eye(3)
            Q[V_, V_] = q * dt * np.eye(3)
            Q[TH, TH] = qa * dt**3 / 3.0 * np.eye(3)
            Q[W_, W_] = qa * dt * np.eye(3)
            var_r = 0.0
            source = "constant velocity"
        if source.startswith("odometry"):
            Q[TH, TH] = R1 @ np.diag([var_r + tilt, var_r + tilt, var_r]) @ R1.T
        elif source == "gyro":
            Q[TH, TH] = var_r * np.eye(3)
        Q[BG, BG] = cfg.gyro_bias_walk**2 * dt * np.eye(3)
        Q[S_, S_] = cfg.odom_scale_walk**2 * dt
        Q[C_, C_] = cfg.odom_yaw_rate_walk**2 * dt
        st.R = _orthonormal(R1)
        st.P = _sym(F @ st.P @ F.T + Q)
        st.t = t1
        st.source = source

    def _odom_period(self) -> float:
        """Median spacing of the recent odometry samples: white velocity noise per sample over dt adds
        variance sigma^2 dt period, not sigma^2 dt^2."""
        od = self._odom[-9:]
        if len(od) < 2:
            return self.config.max_step
        return float(np.median(np.diff([s.t for s in od])))

    def _gyro_rotation(
        self, st: _State, gyro: tuple[np.ndarray, float | None], dt: float, F: np.ndarray
    ) -> tuple[np.ndarray, float]:
        g, var = gyro
        dR = rotvec_to_matrix((g - st.bg) * dt)
        F[TH, BG] = -(st.R @ dR) * dt
        v = self.config.gyro_noise_density**2 * dt
        return dR, max(v, var or 0.0)


# ----------------------------------------------------------------------------------------------
# Helpers


def _zeros(n: int) -> tuple[np.ndarray, ...]:
    return tuple(np.zeros(3) for _ in range(n))


def _sym(P: np.ndarray) -> np.ndarray:
    return 0.5 * (P + P.T)


def _orthonormal(R: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(R)
    return u @ vt


def _inject(st: _State, dx: np.ndarray) -> None:
    st.p = st.p + dx[P_]
    st.R = _orthonormal(rotvec_to_matrix(dx[TH]) @ st.R)
    st.v = st.v + dx[V_]
    st.w = st.w + dx[W_]
    st.bg = st.bg + dx[BG]
    st.s = st.s + float(dx[S_])
    st.c = st.c + float(dx[C_])


def _public(st: _State) -> EstimateState:
    return EstimateState(
        st.t,
        Transform(st.R.copy(), st.p.copy()),
        st.P[:6, :6].copy(),
        st.v.copy(),
        st.w.copy(),
        st.P[6:12, 6:12].copy(),
        st.source,
    )


def _correlated(o: AnchorObservation, dt: float, cfg: EstimatorConfig) -> np.ndarray:
    """What to add to the covariance of an anchor re-observed dt after it last corrected the state.

    A ball's measurement error is much the same a moment later (stereo matching on the same texture,
    the ranging's temporal filter): along the ray all of it, across the ray a fraction
    (``lateral_correlated_fraction``). As an AR(1) sequence with correlation rho = exp(-dt / tau), a
    re-observation carries (1 - rho) / (1 + rho) of the information of an independent one, so the
    correlated part's variance is scaled by (1 + rho) / (1 - rho), whatever the frame rate.
    """
    rho = math.exp(-dt / cfg.range_correlation_time)
    u = o.position / max(float(np.linalg.norm(o.position)), 1e-9)
    along = float(u @ o.covariance @ u) * np.outer(u, u)
    correlated = along + cfg.lateral_correlated_fraction * (o.covariance - along)
    return (2.0 * rho / (1.0 - rho)) * _sym(correlated)


def _checked(o: AnchorObservation) -> AnchorObservation:
    a = np.asarray(o.anchor_in_map, dtype=float).reshape(3)
    z = np.asarray(o.position, dtype=float).reshape(3)
    C = np.asarray(o.covariance, dtype=float).reshape(3, 3)
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(z)) and np.all(np.isfinite(C))):
        raise EstimatorError(f"anchor '{o.anchor_id}': position or covariance contains NaN or inf")
    C = _sym(C)
    if np.linalg.eigvalsh(C)[0] <= 0.0:
        raise EstimatorError(f"anchor '{o.anchor_id}': covariance is not positive definite")
    return AnchorObservation(o.anchor_id, a, z, C)


def _first_at_or_after(buf: Sequence, t: float) -> int:
    lo, hi = 0, len(buf)
    while lo < hi:
        mid = (lo + hi) // 2
        if buf[mid].t < t:
            lo = mid + 1
        else:
            hi = mid
    return lo


def _first_after(buf: Sequence, t: float) -> int:
    lo, hi = 0, len(buf)
    while lo < hi:
        mid = (lo + hi) // 2
        if buf[mid].t <= t:
            lo = mid + 1
        else:
            hi = mid
    return lo


def _last_at_or_before(states: Sequence, t: float) -> int:
    """Index of the last element with .t <= t (0 when none is). Exact comparisons: stamps are
    seconds since 1970, where an epsilon of 1e-12 s would vanish in the rounding."""
    return max(0, _first_after(states, t) - 1)


_GAP = 0.5  # odometry samples further apart than this (s) do not interpolate


def _interpolate(od: Sequence[_OdomSample], t: float) -> tuple[Transform, np.ndarray | None]:
    """odom->base_link at t between the samples around it; covariance None across a gap."""
    j = _first_at_or_after(od, t)
    if j < len(od) and abs(od[j].t - t) < 1e-9:
        s = od[j]
        return s.pose, s.twist_cov if s.twist_cov is not None else np.zeros((6, 6))
    if j == 0 or j >= len(od):
        s = od[min(j, len(od) - 1)]
        return s.pose, None
    a, b = od[j - 1], od[j]
    if b.t - a.t > _GAP:
        return a.pose, None
    f = (t - a.t) / (b.t - a.t)
    dR = a.pose.rotation.T @ b.pose.rotation
    R = a.pose.rotation @ rotvec_to_matrix(f * matrix_to_rotvec(dR))
    p = a.pose.translation + f * (b.pose.translation - a.pose.translation)
    cov = b.twist_cov if b.twist_cov is not None else np.zeros((6, 6))
    return Transform(R, p), cov


def label_by_prediction(
    points: np.ndarray,
    covariances: np.ndarray,
    anchors_in_map: np.ndarray,
    prior: PosePrior,
    gate: float,
) -> list[int]:
    """Per measured point, the index of the only anchor inside its gate under the predicted camera pose, else -1.

    For frames with fewer anchors than the geometric identification needs: a point is labelled only
    when exactly one anchor lies within its chi-square gate (point covariance plus the prediction's)
    and no other point claims that anchor, so an ambiguous gate labels nothing.
    """
    from minebl_ros.core.identification import points_to_map

    p = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(p) == 0 or len(anchors_in_map) == 0:
        return [-1] * len(p)
    m, S = points_to_map(
        p, np.asarray(covariances, dtype=float).reshape(-1, 3, 3), prior.camera_in_map, prior.covariance
    )
    e = m[:, None, :] - np.asarray(anchors_in_map)[None, :, :]
    d2 = np.einsum("nmi,nij,nmj->nm", e, np.linalg.inv(S), e)
    inside = d2 <= gate
    out = [-1] * len(p)
    col = inside.sum(axis=0)
    for i in range(len(p)):
        js = np.flatnonzero(inside[i])
        if len(js) == 1 and col[js[0]] == 1:
            out[i] = int(js[0])
    return out


class EstimatorPrediction:
    """The estimator as :class:`~minebl_ros.core.association.AnchorIdentifier`'s prediction (its
    ``predictor``): the camera pose predicted by odometry, gyro and every anchor so far, instead of
    the constant-velocity model. Identification's own alignments are not fed back (``update``
    accepts and ignores them): the estimator takes in the anchors themselves, once."""

    def __init__(self, estimator: Estimator, max_age: float = 2.0) -> None:
        self.estimator = estimator
        self.max_age = max_age

    @property
    def stamp(self) -> float | None:
        return self.estimator.stamp

    def reset(self) -> None:
        """Identification starting over (time went back) does not drop the estimate."""

    def update(self, camera_in_map: Transform, covariance: np.ndarray, stamp: float) -> bool:
        return True

    def predict(self, stamp: float) -> PosePrior | None:
        """The camera prior at ``stamp``; None uninitialised or beyond ``max_age`` of the newest state
        (the prediction then comes from too far ahead of any input)."""
        last = self.estimator.stamp
        if last is None or stamp > max(last, self.estimator.latest_input or last) + self.max_age:
            return None
        return self.estimator.camera_prior(stamp)


class FrameStep(NamedTuple):
    """What :func:`step_frame` did: the estimate at the frame (None without one), the per-anchor updates,
    whether a fix (re)started the estimator, and the reason when there is no estimate."""

    state: EstimateState | None
    updates: list[AnchorUpdate]
    started: bool
    reason: str


def step_frame(
    estimator: Estimator,
    stamp: float,
    observations: Sequence[AnchorObservation],
    fix: tuple[Transform, np.ndarray] | None,
    camera_in_base: Transform | None = None,
) -> FrameStep:
    """One camera frame: a geometric fix (base_link in map, 6x6 covariance) starts an uninitialised
    estimator (before the first fix, after divergence); otherwise every anchor corrects it on its own.

    The node and the offline pipeline both call this, so they compute the same thing.
    """
    if not estimator.initialized:
        if fix is None:
            return FrameStep(None, [], False, estimator.diverged_reason or "waiting for a fix")
        estimator.initialize(stamp, fix[0], fix[1])
        return FrameStep(estimator.state_at(stamp), [], True, "")
    out = estimator.add_frame(stamp, observations, camera_in_base)
    return FrameStep(out.state, out.updates, False, out.reason)


class FrameCloud(NamedTuple):
    """One frame's measured balls (camera frame) and odom->base_link at its stamp, for :func:`identify_over_frames`."""

    stamp: float
    points: np.ndarray
    covariances: np.ndarray
    odom: Transform


def identify_over_frames(
    frames: Sequence[FrameCloud],
    anchors,
    camera_in_base: Transform,
    config,
    index=None,
    min_anchors: int = 3,
    odom_sigma: float = 0.01,
):
    """Global identification of the balls of several frames at once, carried into the newest frame's
    camera by the wheel odometry: with odometry, three anchors seen over two or more frames are
    enough for a first fix (one frame needs ``global_min_anchors``).

    Every earlier ball is moved into the newest camera frame through odom->base_link and the mount,
    its covariance rotated and widened by ``odom_sigma`` (m) per metre driven; balls of different
    frames within each other's 3-dof gate are the same ball and are merged (information-weighted).
    The merged cloud goes to :func:`~minebl_ros.core.global_search.identify_global` with
    ``min_anchors`` (and no prior), whose chi-square verification and ambiguity test decide.
    Returns (identification of the merged cloud, number of merged points).
    """
    from dataclasses import replace as _replace

    from minebl_ros.core.global_search import identify_global
    from minebl_ros.core.types import NodeMeasurement

    if not frames:
        raise EstimatorError("no frames to identify")
    last = frames[-1]
    cam_last = last.odom @ camera_in_base
    pts: list[np.ndarray] = []
    covs: list[np.ndarray] = []
    gate = chi2_ppf(0.999, 3)
    for f in frames:
        T = cam_last.inverse() @ f.odom @ camera_in_base  # this frame's camera in the newest camera
        driven = float(np.linalg.norm(f.odom.translation - last.odom.translation))
        extra = (odom_sigma * driven) ** 2 * np.eye(3)
        for p, C in zip(np.asarray(f.points).reshape(-1, 3), np.asarray(f.covariances).reshape(-1, 3, 3), strict=True):
            q = T.apply(p)
            S = T.rotation @ C @ T.rotation.T + extra
            for i, (q0, S0) in enumerate(zip(pts, covs, strict=True)):
                d = q - q0
                if d @ np.linalg.solve(S + S0, d) <= gate:
                    W0, W = np.linalg.inv(S0), np.linalg.inv(S)
                    Sm = np.linalg.inv(W0 + W)
                    pts[i], covs[i] = Sm @ (W0 @ q0 + W @ q), _sym(Sm)
                    break
            else:
                pts.append(q)
                covs.append(_sym(S))
    cfg = _replace(config, min_anchors=min_anchors, global_min_anchors=min_anchors)
    merged = [NodeMeasurement(0.0, 0.0, p, C, 0) for p, C in zip(pts, covs, strict=True)]
    return identify_global(merged, anchors, cfg, None, index), len(merged)
