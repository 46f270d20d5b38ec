"""`minebl eval` on the bundled bags: live (nodes as processes over DDS) and offline, bounds, agreement, errors.

This is the regression gate: `make test` runs it, so a change that worsens accuracy on a bundled
bag beyond the bounds below fails the build.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import lease_domain
from rosbags.rosbag2 import StoragePlugin, Writer
from simdata import gate

from minebl_ros.bag.reader import open_reader, read_bag
from minebl_ros.launch.pipeline import ros_env

ROOT = Path(__file__).resolve().parents[1]
BAGS = ROOT / "bags"
BUNDLED = sorted(p.name for p in BAGS.iterdir() if (p / "metadata.yaml").exists())
"""Every bundled bag is gated (corridor and tunnel today)."""
MAX_MEDIAN = {name: gate("pose_covariance_calibration", name, "median_error_m") for name in ("corridor", "tunnel")}
"""Per bag: three times the median error make bench measured on the bag's scenario (all 600 frames, in
process; bench/results.json, quoted in the README): 6 mm for the corridor, 10 mm for the tunnel."""
MAX_P95 = 0.30
"""No figure is stated for a bag's p95: the README's example bound, which catches a wrong frame."""

# Live and offline run the same core functions on the same frames. Playback starts only once every
# node has answered a service call (so no camera frame is lost to a reader still matching), but a
# frame can still be late or dropped on a loaded machine, and while the core is being reworked the
# nodes may lag the core by one identification change (a frame refused live, solved offline). So:
# medians within 1 cm and p95 within 2 cm, the same error within 1 cm at every stamp both produced,
# and availability within 10 points (1 of the 12 frames). The live replay waits for the pipeline
# before each frame, on the bag's clock, so load does not cost frames (before, load 8-20 on 2 cores
# left 2 or 3 of 12 unposed): 11 of 12 live as offline.
AGREE_MEDIAN_M = 0.01
AGREE_P95_M = 0.02
AGREE_STAMP_M = 0.01
AGREE_AVAILABILITY = 0.10
MIN_AVAILABILITY = {"live": 0.9, "offline": 0.9}


def minebl(*args: str, timeout: float = 240.0) -> subprocess.CompletedProcess:
    """`minebl ARGS` in a leased domain of its own (held until it has exited)."""
    with lease_domain() as domain:
        return subprocess.run(
            [sys.executable, "-m", "minebl_ros.cli", *args],
            env=ros_env(domain.id),
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=timeout,
        )


_RUNS: dict[tuple[str, str], dict] = {}


def evaluated(name: str, mode: str, tmp_root: Path) -> dict:
    """summary.json of `minebl eval` (once per bag and mode in this session), with its output directory."""
    if (name, mode) not in _RUNS:
        out = tmp_root / f"{name}_{mode}"
        bounds = ["--max-median", str(MAX_MEDIAN[name]), "--max-p95", str(MAX_P95)]
        args = ["eval", str(BAGS / name), "--out", str(out), *bounds]
        if mode == "offline":
            args.append("--offline")
        proc = minebl(*args)
        logs = {p.name: p.read_text()[-1500:] for p in (out / "logs").glob("*.log")} if (out / "logs").exists() else {}
        assert proc.returncode == 0, (proc.stdout, proc.stderr, logs)
        assert "Traceback" not in proc.stderr
        summary = json.loads((out / "summary.json").read_text())
        summary["_out"] = out
        _RUNS[(name, mode)] = summary
    return _RUNS[(name, mode)]


@pytest.fixture(scope="module")
def tmp_root(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("eval")


@pytest.mark.parametrize("mode", ["live", "offline"])
@pytest.mark.parametrize("name", BUNDLED)
def test_eval_bundled_bag_within_bounds(name: str, mode: str, tmp_root: Path) -> None:
    assert {"corridor", "tunnel"} <= set(BUNDLED)
    s = evaluated(name, mode, tmp_root)
    out = s["_out"]
    assert s["frames"] == 12 and s["ground_truth"]
    pe = s["position_error_m"]
    assert pe["median"] < MAX_MEDIAN[name] and pe["p95"] < MAX_P95, pe
    assert s["availability"] >= MIN_AVAILABILITY[mode], s["availability"]
    assert s["position_error_m"]["count"] == s["poses"]
    for f in ("error_cdf.png", "error_over_time.png"):
        assert (out / f).stat().st_size > 5000
    if mode == "live":
        # What the nodes published was recorded and reads back.
        counts = {}
        for m in read_bag(out / "recorded"):
            counts[m.topic] = counts.get(m.topic, 0) + 1
        assert counts.get("/minebl/pose") == s["poses"]
        assert counts.get("/minebl/ranges", 0) >= s["poses"]
        assert counts.get("/minebl/detections", 0) == 12  # every camera frame reached the detector
        assert "/minebl/targets" in counts
        # Latency and wall time are measured (make bench), not asserted: a pose after its image.
        assert s["latency_s"]["count"] == s["poses"] and s["latency_s"]["median"] > 0


@pytest.mark.parametrize("name", BUNDLED)
def test_live_and_offline_agree(name: str, tmp_root: Path) -> None:
    live, off = evaluated(name, "live", tmp_root), evaluated(name, "offline", tmp_root)
    lp, op = live["position_error_m"], off["position_error_m"]
    assert abs(lp["median"] - op["median"]) <= AGREE_MEDIAN_M, (lp, op)
    assert abs(lp["p95"] - op["p95"]) <= AGREE_P95_M, (lp, op)
    assert abs(live["availability"] - off["availability"]) <= AGREE_AVAILABILITY
    by_t = dict(zip(off["series"]["t_s"], off["series"]["position_error_m"], strict=True))
    common = [
        (e, by_t[t])
        for t, e in zip(live["series"]["t_s"], live["series"]["position_error_m"], strict=True)
        if t in by_t
    ]
    assert len(common) >= 10
    assert max(abs(a - b) for a, b in common) <= AGREE_STAMP_M, common


def test_offline_is_deterministic(tmp_root: Path) -> None:
    a = evaluated("tunnel", "offline", tmp_root)
    proc = minebl("eval", str(BAGS / "tunnel"), "--offline", "--out", str(tmp_root / "again"))
    assert proc.returncode == 0, proc.stderr
    b = json.loads((tmp_root / "again" / "summary.json").read_text())
    assert b["position_error_m"] == a["position_error_m"] and b["series"] == a["series"]


def test_bound_violation_exits_non_zero_with_one_line(tmp_path: Path) -> None:
    proc = minebl("eval", str(BAGS / "corridor"), "--offline", "--out", str(tmp_path), "--max-median", "0.0001")
    assert proc.returncode == 3
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "exceeds 0.000 m" in lines[0], proc.stderr
    assert (tmp_path / "summary.json").exists()


@pytest.mark.parametrize(
    "make_bag",
    ["missing", "not_a_bag", "truncated"],
)
def test_bad_bags_give_one_line_errors(make_bag: str, tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    if make_bag == "not_a_bag":
        bag.mkdir()
        (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: [1, 2\n")
    elif make_bag == "truncated":
        bag.mkdir()
        for f in (BAGS / "corridor").iterdir():
            data = f.read_bytes()
            (bag / f.name).write_bytes(data if f.suffix == ".yaml" else data[: len(data) // 3])
    for mode in ([], ["--offline"]):
        proc = minebl("eval", str(bag), "--out", str(tmp_path / "out"), *mode, timeout=120)
        assert proc.returncode == 1, (proc.stdout, proc.stderr)
        assert "Traceback" not in proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("minebl eval: error: "), proc.stderr


def strip_ground_truth(src: Path, dst: Path) -> None:
    with open_reader(src) as reader:
        conns = [c for c in reader.connections if not c.topic.startswith("/minebl/ground_truth/")]
        writer = Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP)
        writer.open()
        out = {
            c.topic: writer.add_connection(
                c.topic,
                c.msgtype,
                msgdef=c.msgdef.data,
                rihs01=c.digest,
                offered_qos_profiles=c.ext.offered_qos_profiles,
            )
            for c in conns
        }
        for c, t, data in reader.messages(connections=conns):
            writer.write(out[c.topic], t, data)
        writer.close()


def test_bag_without_ground_truth_is_replayed_and_summarised(tmp_path: Path) -> None:
    bag = tmp_path / "nogt"
    strip_ground_truth(BAGS / "corridor", bag)
    out = tmp_path / "out"
    proc = minebl("eval", str(bag), "--scenario", "corridor", "--out", str(out))
    assert proc.returncode == 0, (proc.stdout, proc.stderr)
    s = json.loads((out / "summary.json").read_text())
    assert not s["ground_truth"] and "no error can be computed" in s["note"]
    assert s["frames"] == 12 and s["poses"] >= 12 * MIN_AVAILABILITY["live"]
    assert s["position_sigma_m"]["count"] == s["poses"]
    assert "no error can be computed" in proc.stdout
    # A bound cannot be checked without ground truth: that fails rather than passes.
    proc = minebl("eval", str(bag), "--scenario", "corridor", "--offline", "--out", str(out), "--max-median", "1")
    assert proc.returncode == 3 and "unavailable" in proc.stderr
