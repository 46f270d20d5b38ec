"""Colour and infrared sensors of the simulated D455: auto exposure over the paper's light levels,
shot/read noise, white balance that follows the light, saturation, motion blur."""

from __future__ import annotations

import numpy as np
import pytest

from minebl_ros.sim import Scenario, SensorSpec, TunnelSimulator
from minebl_ros.sim.noise import Exposure, auto_exposure, color_sensor

PAPER_LUX = (1.0, 50.0, 250.0, 1250.0, 2500.0, 3750.0, 5000.0)
BALL = np.array([[4.2, 0.4, 0.9]])


def scene(**over) -> dict:
    """The robot standing in the default tunnel, no people; one ball 3 m ahead."""
    d = {
        "seed": 4,
        "duration_s": 2.0,
        "width": 424,
        "height": 240,
        "robot": {"start_x": 1.0, "speed": 0.0, "yaw_amplitude_deg": 0.0},
        "noise": {"depth_dropout": 0.0},
    }
    d.update(over)
    return d


def grey(img: np.ndarray) -> np.ndarray:
    return img.astype(float).mean(axis=2)


@pytest.fixture(scope="module")
def lux_sweep() -> dict[float, tuple]:
    out = {}
    for lux in PAPER_LUX:
        sim = TunnelSimulator(Scenario.from_dict(scene(lighting={"lux": lux})), [1], BALL)
        out[lux] = (sim, sim.frame(0), sim.frame(1))
    return out


def _wall_noise(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Mean level and temporal noise (std of the frame difference / sqrt 2) on the lamp-lit left wall."""
    pa, pb = grey(a)[60:180, 10:60], grey(b)[60:180, 10:60]
    return float(pa.mean()), float(np.std(pa - pb) / np.sqrt(2.0))


def test_auto_exposure_follows_the_light(lux_sweep) -> None:
    exps = [lux_sweep[lux][1].exposure for lux in PAPER_LUX]
    times = [e.time_s for e in exps]
    assert all(t1 >= t2 for t1, t2 in zip(times, times[1:], strict=False))  # less light, longer exposure
    assert times[0] == pytest.approx(0.95 / 30.0)  # 1 lux: the whole frame period ...
    assert exps[0].gain > 2.0  # ... and gain on top
    assert all(e.gain == 1.0 for e in exps[2:])
    assert times[-1] < times[2] / 5.0  # 5000 lux: a short exposure


def test_dark_frames_are_dark_beyond_the_lamp_and_noisier(lux_sweep) -> None:
    stats = {lux: _wall_noise(f0.color, f1.color) for lux, (_, f0, f1) in lux_sweep.items()}
    mean_1, noise_1 = stats[1.0]
    mean_250, noise_250 = stats[250.0]
    assert noise_1 / mean_1 > 1.5 * noise_250 / mean_250  # the gain amplifies the noise
    # The tunnel 10 to 40 m ahead, beyond the lamp's reach: black at 1 lux, lit at 250.
    far = {lux: grey(f0.color)[112:128, 200:224].mean() for lux, (_, f0, _) in lux_sweep.items()}
    assert far[1.0] < 0.35 * far[250.0]
    # From 250 lux up the exposure keeps the picture at its level, and shot noise only falls.
    for lux in PAPER_LUX[2:]:
        assert stats[lux][0] == pytest.approx(mean_250, rel=0.15)
        assert stats[lux][1] <= noise_250 * 1.15


def test_retroreflective_ball_stays_bright_at_every_light_level(lux_sweep) -> None:
    for lux, (_, f0, _) in lux_sweep.items():
        (n,) = f0.visible
        assert grey(f0.color)[int(round(n.v)), int(round(n.u))] > 200, lux


def test_depth_is_the_same_at_every_light_level(lux_sweep) -> None:
    ref = lux_sweep[250.0][1].depth_mm
    for lux, (_, f0, _) in lux_sweep.items():
        assert np.array_equal(f0.depth_mm, ref), lux


def test_white_balance_follows_the_light() -> None:
    sodium = TunnelSimulator(Scenario.from_dict(scene(lighting={"lux": 250.0, "ambient": "sodium"})), [], BALL[:0])
    f = sodium.frame(0)
    r, g, b = f.exposure.wb
    assert b > 2.0 * r and g == 1.0  # orange light: blue turned up
    means = f.color.reshape(-1, 3).mean(axis=0)
    assert np.max(means) / np.min(means) < 1.25  # grey world: the picture is about neutral again
    no_awb = TunnelSimulator(
        Scenario.from_dict(scene(lighting={"lux": 250.0, "ambient": "sodium"}, sensor={"awb": False})),
        [],
        BALL[:0],
    ).frame(0)
    m = no_awb.color.reshape(-1, 3).mean(axis=0)
    assert m[0] > 1.4 * m[2]  # without it, sodium light is orange


def test_sensor_noise_is_shot_and_read_noise() -> None:
    spec = SensorSpec()
    exp = Exposure(time_s=0.01, gain=1.0, wb=(1.0, 1.0, 1.0), mean_luminance=0.0)
    sat = spec.saturation_nit_s / exp.time_s
    flat = np.full((200, 200, 3), 0.1 * sat, np.float32)  # 10 % of full well: 900 electrons
    a = color_sensor(flat, exp, spec, np.random.default_rng(1)).astype(float)
    b = color_sensor(flat, exp, spec, np.random.default_rng(2)).astype(float)
    clean = color_sensor(flat, exp, spec, np.random.default_rng(1), noise=False).astype(float)
    lin = np.std(a - b) / np.sqrt(2.0)
    # sRGB slope at 10 %: d(encoded)/d(linear) = 1.055 / 2.4 * 0.1 ** (1 / 2.4 - 1) * 255
    slope = 1.055 / 2.4 * 0.1 ** (1 / 2.4 - 1) * 255.0
    expected = slope * np.sqrt(900 + spec.read_noise_e**2) / spec.full_well_e
    assert lin == pytest.approx(expected, rel=0.25)  # demosaicing averages neighbours a little
    assert np.all(clean == clean[0, 0, 0])
    assert color_sensor(flat * 20.0, exp, spec, np.random.default_rng(1)).min() == 255  # saturation


def test_auto_exposure_ignores_a_small_very_bright_lamp() -> None:
    spec = SensorSpec()
    scene_nits = np.full((120, 160, 3), 40.0, np.float32)
    lit = scene_nits.copy()
    lit[50:60, 70:80] = 2.0e4  # a lamp on 0.5 % of the picture
    e0, e1 = auto_exposure(scene_nits, spec, 0.03), auto_exposure(lit, spec, 0.03)
    assert e1.time_s > 0.85 * e0.time_s  # the metering clips it at saturation


def test_motion_blur_grows_with_exposure_and_speed() -> None:
    def sharpness(speed: float, lux: float) -> float:
        d = scene(lighting={"lux": lux}, robot={"start_x": 1.0, "speed": speed, "yaw_amplitude_deg": 0.0})
        d["width"], d["height"] = 848, 480
        img = grey(TunnelSimulator(Scenario.from_dict(d), [], BALL[:0]).frame(15).color)[300:, :]
        return float(np.mean(np.abs(np.diff(img, axis=1))) + np.mean(np.abs(np.diff(img, axis=0))))

    still_dark, moving_dark = sharpness(0.0, 5.0), sharpness(1.5, 5.0)
    still_bright, moving_bright = sharpness(0.0, 5000.0), sharpness(1.5, 5000.0)
    assert moving_dark < 0.85 * still_dark  # 32 ms exposure at 1.5 m/s smears the near floor
    assert moving_bright > 0.97 * still_bright  # a 1 ms exposure freezes it


def test_infrared_image_shows_retroreflectors_brightest() -> None:
    sim = TunnelSimulator(Scenario.from_dict(scene(infra=True)), [1], BALL)
    f = sim.frame(0)
    (n,) = f.visible
    assert f.infra.dtype == np.uint8
    assert f.infra[int(round(n.v)), int(round(n.u))] == 255
    assert np.median(f.infra) < 60
    assert np.mean(f.infra == 255) < 0.01  # only the ball (and nothing else) saturates


def test_emitter_off_frame_loses_the_projector_only() -> None:
    sim = TunnelSimulator(Scenario.from_dict(scene(infra=True)), [1], BALL)
    on, off = sim.frame(0), sim.frame(0, projector=False)
    (n,) = on.visible
    assert np.array_equal(on.color, off.color) and np.array_equal(on.depth_mm, off.depth_mm)
    assert np.median(off.infra) < 0.5 * np.median(on.infra)  # the projector lit the rock
    # The ball, 3 m ahead, still saturates: it returns the robot's own lamp, whose little
    # near-infrared (cool-white LED) is still ~1/10 of the projector's; without that lamp it fades.
    assert off.infra[int(round(n.v)), int(round(n.u))] == 255
    dim = scene(infra=True, lighting={"lux": 250.0, "ambient": "led", "lamp_cd": 1.0})
    dark = TunnelSimulator(Scenario.from_dict(dim), [1], BALL)
    lit, unlit = dark.frame(0), dark.frame(0, projector=False)
    assert lit.infra[int(round(n.v)), int(round(n.u))] == 255
    assert unlit.infra[int(round(n.v)), int(round(n.u))] < 64
