"""minebl_ros.sim.odometry and the trajectory's turns: wheel odometry, the camera IMU, the mount,
and the sparse scenarios of issue 19 (what each one must contain)."""

from __future__ import annotations

import math
from functools import cache
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from minebl_ros.core.anchors import AnchorMap
from minebl_ros.core.tf_buffer import TFBuffer
from minebl_ros.core.transforms import Transform
from minebl_ros.sim import Scenario, TunnelSimulator
from minebl_ros.sim.odometry import (
    GRAVITY,
    SimRobotData,
    imu_in_base,
    mount_transforms,
    relative_drift,
)
from minebl_ros.sim.scenario import ImuSpec, OdometrySpec, ScenarioError, TurnSpec

PARAMS = Path(__file__).resolve().parents[1] / "params"
EXACT = {"scale_error": 0.0, "yaw_rate_bias_deg_s": 0.0, "speed_noise": 0.0, "yaw_rate_noise_deg_s": 0.0}
TURN = {"at_s": 6.0, "yaw_deg": 90.0, "turn_s": 2.0, "hold_s": 1.5, "ramp_s": 1.0}


def _scenario(**extra) -> Scenario:
    d = {"duration_s": 16.0, "robot": {"dwell_s": 1.0, "bump_deg": 0.5}, "odometry": {}, "imu": {}}
    d.update(extra)
    return Scenario.from_dict(d)


def _yaw_err(a: float, b: float) -> float:
    return math.atan2(math.sin(a - b), math.cos(a - b))


# -- trajectory turns ----------------------------------------------------------------------------


def test_without_turns_the_trajectory_is_the_closed_form():
    """Existing scenarios draw the same robot: pose_at is the original formula, bit for bit."""
    sc = Scenario.from_dict(yaml.safe_load((PARAMS / "scenarios" / "tunnel.yaml").read_text()))
    r = sc.robot
    amp, w = math.radians(r.yaw_amplitude_deg), 2.0 * math.pi / r.yaw_period_s
    for t in np.linspace(0.0, 20.0, 57):
        tt = max(0.0, float(t) - r.dwell_s)
        want = (
            r.start_x + r.speed * tt,
            r.start_y + r.speed * math.tan(amp) / w * math.sin(w * tt),
            math.atan(math.tan(amp) * math.cos(w * tt)),
        )
        assert r.pose_at(float(t)) == want
    assert r.drive_time(5.0) == 5.0 - r.dwell_s


def test_turn_stops_turns_holds_and_comes_back_smoothly():
    sc = Scenario.from_dict({"duration_s": 20.0, "robot": {"dwell_s": 1.0, "turns": [TURN]}})
    r = sc.robot
    turn = r.turns[0]
    assert isinstance(turn, TurnSpec) and turn.stopped_s == 5.5 and turn.end_s == 12.5
    hold = r.pose_at(turn.at_s + turn.turn_s + 0.5 * turn.hold_s)
    start = r.pose_at(turn.at_s)
    assert hold[0] == start[0] and hold[1] == start[1]  # standing while it turns
    assert _yaw_err(hold[2], start[2]) == pytest.approx(math.pi / 2, abs=1e-12)
    back = r.pose_at(turn.at_s + turn.stopped_s)
    assert back[:2] == start[:2] and back[2] == pytest.approx(start[2], abs=1e-12)
    # Drive time lost: half of each ramp plus the time standing.
    assert r.drive_time(15.0) == pytest.approx(15.0 - 1.0 - turn.ramp_s - turn.stopped_s)
    # Smooth: speed and yaw rate change continuously (no step bigger than a few per cent of speed).
    dt = 1e-3
    t = np.arange(1.5, 19.5, dt)  # after the dwell (which ends with a step, as it always did)
    xy = np.array([r.pose_at(float(x))[:2] for x in t])
    v = np.linalg.norm(np.diff(xy, axis=0), axis=1) / dt
    assert v.max() == pytest.approx(r.speed, rel=0.05)
    assert np.abs(np.diff(v)).max() < 0.01
    yaw = np.unwrap([r.pose_at(float(x))[2] for x in t])
    rate = np.diff(yaw) / dt
    assert np.abs(np.diff(rate)).max() < 0.01
    assert rate.max() == pytest.approx(math.pi / 2 * math.pi / (2 * turn.turn_s), rel=0.02)


def test_turns_are_validated():
    with pytest.raises(ScenarioError, match=r"robot.turns\[0\].at_s is required"):
        Scenario.from_dict({"robot": {"turns": [{"yaw_deg": 90}]}})
    with pytest.raises(ScenarioError, match=r"turns\[1\]: its slow-down starts"):
        Scenario.from_dict({"robot": {"turns": [TURN, {**TURN, "at_s": 8.0}]}})
    with pytest.raises(ScenarioError, match=r"turns\[0\]: its slow-down starts.*dwell"):
        Scenario.from_dict({"robot": {"dwell_s": 6.0, "turns": [TURN]}})
    with pytest.raises(ScenarioError, match="unknown key"):
        Scenario.from_dict({"robot": {"turns": [{**TURN, "speed": 1}]}})
    with pytest.raises(ScenarioError, match="outside the tunnel"):  # turning in a corridor too narrow for it
        cam = [0.35, *Scenario.from_dict({}).camera_in_base[1:]]
        Scenario.from_dict(
            {"tunnel": {"width": 0.6}, "camera_in_base": cam, "robot": {"yaw_amplitude_deg": 0.0, "turns": [TURN]}}
        )


def test_odometry_and_imu_sections():
    sc = Scenario.from_dict({})
    assert sc.odometry is None and sc.imu is None and sc.held_out is False
    sc = Scenario.from_dict({"odometry": True, "imu": {"rate_hz": 400.0}, "held_out": True})
    assert sc.odometry == OdometrySpec() and sc.imu == ImuSpec(rate_hz=400.0) and sc.held_out
    assert Scenario.from_dict({"odometry": False}).odometry is None
    with pytest.raises(ScenarioError, match="odometry.scale_error must be <= 0.5"):
        Scenario.from_dict({"odometry": {"scale_error": 0.9}})
    with pytest.raises(ScenarioError, match=r"imu: unknown key\(s\) \['gyro'\]"):
        Scenario.from_dict({"imu": {"gyro": 1}})
    with pytest.raises(ScenarioError, match="held_out must be true or false"):
        Scenario.from_dict({"held_out": "yes"})


# -- the mount -------------------------------------------------------------------------------------


def test_mount_chain_composes_to_camera_in_base():
    sc = _scenario()
    cib = Transform.from_xyzquat(sc.camera_in_base)
    buf = TFBuffer()
    edges = mount_transforms(cib)
    for e in edges:
        buf.set_transform(e.parent, e.child, 0.0, e.transform, static=True)
    assert [e.child for e in edges] == [
        "camera_link",
        "camera_color_frame",
        "camera_color_optical_frame",
        "camera_gyro_frame",
        "camera_imu_optical_frame",
    ]
    got = buf.lookup("base_link", "camera_color_optical_frame")
    np.testing.assert_allclose(got.translation, cib.translation, atol=1e-12)
    np.testing.assert_allclose(got.rotation, cib.rotation, atol=1e-12)
    # camera_link is the camera body: x forward, z up, pitched up by the scenario's 5 degrees.
    link = buf.lookup("base_link", "camera_link")
    pitch = Rotation.from_matrix(link.rotation).as_euler("ZYX")[1]
    assert math.degrees(pitch) == pytest.approx(-5.0, abs=1e-6)
    imu = buf.lookup("base_link", "camera_imu_optical_frame")
    np.testing.assert_allclose(imu.rotation, imu_in_base(cib).rotation, atol=1e-12)
    np.testing.assert_allclose(imu.rotation, cib.rotation, atol=1e-12)  # optical axes, like the colour's
    assert mount_transforms(cib, color_optical_frame="cam")[2].child == "cam"


# -- wheel odometry ------------------------------------------------------------------------------


def test_error_free_odometry_is_the_truth_in_odom():
    sc = _scenario(odometry=EXACT, robot={"dwell_s": 1.0, "turns": [TURN]})
    data = SimRobotData(sc)
    samples = data.odometry
    assert len(samples) == 16 * 50 + 1 and samples[0].t == 0.0 and samples[-1].t == pytest.approx(16.0)
    np.testing.assert_allclose(samples[0].pose.translation, 0.0)
    for s in samples[::37]:
        truth = data.true_base_in_odom(s.t)
        np.testing.assert_allclose(s.pose.translation[:2], truth.translation[:2], atol=1e-9)
        assert _yaw_err(s.pose.yaw(), truth.yaw()) == pytest.approx(0.0, abs=1e-9)
    # odom is the robot's planar start pose in map.
    p0 = sc.robot.pose_at(0.0)
    np.testing.assert_allclose(data.odom_in_map.translation, [p0[0], p0[1], 0.0])
    # Twist in base_link: forward speed while driving, zero while standing.
    moving = data.odometry_between(4.0, 4.0)[0]
    assert moving.twist_linear[0] == pytest.approx(sc.robot.speed, rel=0.02)
    standing = data.odometry_between(0.5, 0.5)[0]
    assert np.all(standing.twist_linear == 0.0) and standing.twist_angular[2] == 0.0


def test_odometry_drifts_by_its_scale_error_and_yaw_rate_bias():
    spec = {**EXACT, "scale_error": 0.04, "yaw_rate_bias_deg_s": 0.5}
    data = SimRobotData(_scenario(odometry=spec, duration_s=24.0, robot={"dwell_s": 1.0}))
    s, b = data.errors.scale, data.errors.yaw_rate_bias
    assert abs(s) == pytest.approx(0.04) and abs(b) == pytest.approx(math.radians(0.5))
    o = data.odometry
    travelled = sum(np.linalg.norm(o[k + 1].pose.translation - o[k].pose.translation) for k in range(len(o) - 1))
    truth = [data.true_base_in_odom(x.t).translation for x in o]
    true_len = sum(np.linalg.norm(truth[k + 1] - truth[k]) for k in range(len(o) - 1))
    assert travelled / true_len == pytest.approx(1.0 + s, abs=1e-4)
    yaw_drift = _yaw_err(o[-1].pose.yaw(), data.true_base_in_odom(o[-1].t).yaw())
    assert yaw_drift == pytest.approx(b * 24.0, abs=1e-6)  # the bias acts standing still too


def test_default_odometry_drift_per_10_m():
    """The defaults (3 % scale, 0.5 deg/s yaw-rate bias at 0.5 m/s): about 10 degrees and 1 m per 10 m."""
    data = SimRobotData(_scenario(duration_s=30.0, robot={"dwell_s": 1.0}))
    d = relative_drift(data, 10.0)
    assert d.windows > 100
    # Yaw: 0.5 deg/s over the 20 s the 10 m take; position: the scale's 0.3 m plus the yaw's arc.
    assert d.median_yaw_deg == pytest.approx(10.0, abs=1.0)
    assert 0.5 < d.median_m < 1.5
    with pytest.raises(ValueError, match="less than 100"):
        relative_drift(data, 100.0)


def test_reported_covariance_is_honest_over_seeds():
    """NEES per degree of freedom of (x, y, yaw) over 40 seeds is about 1 at every time."""
    nees = {8.0: [], 15.0: []}
    for seed in range(40):
        sc = _scenario(seed=seed, imu=None, duration_s=15.0, robot={"dwell_s": 1.0, "turns": [TURN]})
        data = SimRobotData(sc)
        for t in nees:
            o = data.odometry_between(t, t)[0]
            tr = data.true_base_in_odom(t)
            e = np.array([*(o.pose.translation[:2] - tr.translation[:2]), _yaw_err(o.pose.yaw(), tr.yaw())])
            cov = o.pose_covariance[np.ix_([0, 1, 5], [0, 1, 5])]
            nees[t].append(float(e @ np.linalg.solve(cov, e)) / 3.0)
    for t, v in nees.items():
        assert 0.6 < np.mean(v) < 1.5, (t, np.mean(v))
    # A dishonest report (covariance_scale) shows as such.
    scaled = SimRobotData(_scenario(seed=3, odometry={"covariance_scale": 4.0}, duration_s=10.0)).odometry[-1]
    honest = SimRobotData(_scenario(seed=3, duration_s=10.0)).odometry[-1]
    np.testing.assert_allclose(scaled.pose_covariance, 4.0 * honest.pose_covariance)
    np.testing.assert_allclose(scaled.pose.translation, honest.pose.translation)


def test_twist_covariance_and_z_roll_pitch_are_positive():
    o = SimRobotData(_scenario(duration_s=6.0)).odometry[-1]
    assert np.all(np.linalg.eigvalsh(o.pose_covariance) > 0)
    assert np.all(np.linalg.eigvalsh(o.twist_covariance) > 0)
    assert o.twist_covariance[5, 5] >= math.radians(0.5) ** 2


# -- the camera IMU --------------------------------------------------------------------------------


def test_imu_standing_measures_gravity_and_its_bias():
    data = SimRobotData(_scenario(robot={"dwell_s": 3.0}))
    imu = data.imu
    assert len(imu) == 16 * 200 + 1
    np.testing.assert_allclose(np.diff([s.t for s in imu]), 0.005, atol=1e-12)
    rest = data.imu_between(0.2, 2.8)
    gyro = np.mean([s.angular_velocity for s in rest], axis=0)
    np.testing.assert_allclose(gyro, data.errors.gyro_bias, atol=3 * math.radians(0.15) / math.sqrt(len(rest)))
    acc = np.mean([s.linear_acceleration for s in rest], axis=0) - data.errors.accel_bias
    assert np.linalg.norm(acc) == pytest.approx(GRAVITY, abs=0.01)
    # Up (map +z) in the camera's optical frame, pitched up 5 degrees: -y, a little +z.
    up = imu_in_base(data.camera_in_base).rotation.T @ np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(acc / GRAVITY, up, atol=2e-3)
    cov = rest[0].angular_velocity_covariance
    assert cov[0, 0] == pytest.approx(math.radians(0.15) ** 2 + math.radians(0.2) ** 2)


def test_imu_gyro_integrates_to_the_turn_and_accel_to_the_speed():
    ideal = {"gyro_bias_deg_s": 0.0, "gyro_noise_deg_s": 0.0, "accel_bias": 0.0, "accel_noise": 0.0}
    sc = _scenario(imu=ideal, robot={"dwell_s": 1.0, "turns": [TURN], "yaw_amplitude_deg": 0.0})
    data = SimRobotData(sc)
    turn = sc.robot.turns[0]
    dt = 1.0 / sc.imu.rate_hz
    during = data.imu_between(turn.at_s, turn.at_s + turn.turn_s + 0.5 * turn.hold_s)
    # The camera's optical -y is up: a left turn is a negative rate about optical y.
    angle = -sum(s.angular_velocity[1] for s in during) * dt
    assert math.degrees(angle) == pytest.approx(90.0, abs=0.5)
    # Integrating the specific force minus gravity, rotated to map, gives the robot's speed.
    R_ib = imu_in_base(data.camera_in_base)
    v = np.zeros(3)
    for s in data.imu_between(0.5, 4.0):
        R = data.base_pose(s.t).rotation @ R_ib.rotation
        v += (R @ s.linear_acceleration - np.array([0.0, 0.0, GRAVITY])) * dt
    assert v[0] == pytest.approx(sc.robot.speed, abs=0.01)
    assert abs(v[1]) < 0.01 and abs(v[2]) < 0.01
    omega, f = data.true_imu(2.0)
    np.testing.assert_allclose(data.imu_between(2.0, 2.0)[0].angular_velocity, omega, atol=1e-12)
    np.testing.assert_allclose(data.imu_between(2.0, 2.0)[0].linear_acceleration, f, atol=1e-9)


def test_base_pose_is_the_renderers():
    sc = _scenario(robot={"dwell_s": 1.0, "bump_deg": 0.8, "turns": [TURN]})
    sim = TunnelSimulator(sc, [], np.zeros((0, 3)))
    data = SimRobotData(sc)
    for t in (0.0, 2.3, 7.7, 13.1):
        a, b = sim.base_pose(t), data.base_pose(t)
        np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-12)
        np.testing.assert_allclose(a.translation, b.translation, atol=1e-12)


def test_robot_data_uses_its_own_random_streams():
    """Adding odometry and IMU changes no image; the same seed gives the same data, another seed other data."""
    base = {"width": 96, "height": 54, "duration_s": 2.0}
    plain = TunnelSimulator(Scenario.from_dict(base), ["a"], np.array([[5.0, 1.0, 1.5]]))
    with_data = TunnelSimulator(
        Scenario.from_dict({**base, "odometry": {}, "imu": {}}), ["a"], np.array([[5.0, 1.0, 1.5]])
    )
    SimRobotData(with_data.scenario)
    for k in (0, 40):
        f0, f1 = plain.frame(k), with_data.frame(k)
        assert np.array_equal(f0.color, f1.color) and np.array_equal(f0.depth_mm, f1.depth_mm)
    a, b = SimRobotData(_scenario(seed=4)), SimRobotData(_scenario(seed=4))
    assert a.errors.scale == b.errors.scale and np.array_equal(a.imu[100].angular_velocity, b.imu[100].angular_velocity)
    others = [SimRobotData(_scenario(seed=s, duration_s=1.0)) for s in range(5, 13)]
    assert len({(o.errors.scale > 0, o.errors.yaw_rate_bias > 0) for o in others}) > 1
    assert not np.array_equal(others[0].imu[10].angular_velocity, others[1].imu[10].angular_velocity)


# -- the sparse scenarios (issue 19) ----------------------------------------------------------------

SPARSE = ("sparse", "sparse_heldout")


@cache
def _visible_counts(name: str) -> tuple[Scenario, np.ndarray, np.ndarray]:
    """Anchors the renderer reports visible, at 2 Hz over the whole run (small images, same optics)."""
    raw = yaml.safe_load((PARAMS / "scenarios" / f"{name}.yaml").read_text())
    sc = Scenario.from_dict({**raw, "rate_hz": 2.0, "width": 212, "height": 120})
    p = yaml.safe_load((PARAMS / sc.anchor_map).read_text())["/**"]["ros__parameters"]
    amap = AnchorMap.from_flat(p["anchor_ids"], p["anchor_positions"], radius=p["anchor_radius"])
    sim = TunnelSimulator(sc, list(amap.ids), amap.positions)
    n = np.array([sum(v.kind == "anchor" for v in sim.frame(k).visible) for k in range(sim.num_frames)])
    return sc, n, amap.positions


def _longest_run(mask: np.ndarray) -> int:
    best = run = 0
    for m in mask:
        run = run + 1 if m else 0
        best = max(best, run)
    return best


@pytest.mark.parametrize("name", SPARSE)
def test_sparse_scenarios_have_what_issue_19_asks(name):
    sc, n, pos = _visible_counts(name)
    t = np.arange(len(n)) / 2.0
    assert sc.odometry is not None and sc.imu is not None and sc.imu.rate_hz == 200.0
    assert sc.held_out is (name == "sparse_heldout")
    # A dock where a cold start without odometry works (5 or more in view) ...
    assert n[0] >= 5
    # ... then anchors every 3..6 m on each wall and the roof, and long stretches seeing 2 or 3 only.
    xs = np.sort(pos[:, 0])
    gaps = np.diff(xs[xs > xs[0] + 6.0])
    assert np.median(gaps) <= 3.5 and np.sum(gaps > 8.0) == 1
    assert _longest_run(np.isin(n, (2, 3))) / 2.0 >= 10.0
    # A stretch of at least 3 s driving with no anchor in view.
    speed = np.array([np.linalg.norm(np.subtract(sc.robot.pose_at(x + 0.25)[:2], sc.robot.pose_at(x)[:2])) for x in t])
    zero_driving = (n == 0) & (speed > 0.05)
    assert _longest_run(zero_driving) / 2.0 >= 3.0
    # A turn to face a wall, with nothing in view while the camera faces it.
    (turn,) = sc.robot.turns
    assert abs(turn.yaw_deg) == 90.0
    hold = (t >= turn.at_s + turn.turn_s) & (t <= turn.at_s + turn.turn_s + turn.hold_s)
    assert hold.any() and np.all(n[hold] == 0)
    # And anchors again before the end, so the return from the stretch can be scored.
    last_zero = np.flatnonzero(zero_driving)[-1]
    assert np.any(n[last_zero:] >= 2)
