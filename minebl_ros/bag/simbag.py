"""Write a simulated scenario as a rosbag2 MCAP bag: what camera_node publishes, plus the anchor map.

    python -m minebl_ros.bag.simbag OUT --scenario NAME --seconds S --seed N [--rate HZ] ...
    python -m minebl_ros.bag.simbag --verify BAG ...    # is a bag what the current code renders?

(``minebl sim-bag`` calls :func:`write_sim_bag`, the same function.) The bag holds, per frame,
exactly the topics, encodings, frame ids and QoS of camera_node (realsense-ros 4.x names):

=================================================  ==============================  ========  =================
topic                                              type                            frame     QoS recorded
=================================================  ==============================  ========  =================
/camera/camera/color/image_raw                     sensor_msgs/Image rgb8          camera    best effort
/camera/camera/color/camera_info                   sensor_msgs/CameraInfo          camera    best effort
/camera/camera/aligned_depth_to_color/image_raw    sensor_msgs/Image 16UC1 (mm)    camera    best effort
/camera/camera/aligned_depth_to_color/camera_info  sensor_msgs/CameraInfo          camera    best effort
/camera/camera/infra1/image_rect_raw               sensor_msgs/Image mono8 [1]     camera    best effort
/minebl/ground_truth/pose                          geometry_msgs/PoseStamped       map       reliable
/minebl/ground_truth/targets                       minebl_msgs/TargetArray         map       reliable
/minebl/ground_truth/detections                    minebl_msgs/NodeDetectionArray  camera    reliable
/minebl/anchors (one message, at the start)        minebl_msgs/AnchorMap           map       reliable, latched
/tf_static (one message, at the start) [2]         tf2_msgs/TFMessage              base      reliable, latched
/odom (odometry.rate_hz, 50 Hz) [2]                nav_msgs/Odometry               odom      reliable
/tf (odom -> base_link, with /odom) [2]            tf2_msgs/TFMessage              odom      reliable, depth 100
/camera/camera/imu (imu.rate_hz, 200 Hz) [2]       sensor_msgs/Imu                 imu       best effort
=================================================  ==============================  ========  =================

"camera" is camera_color_optical_frame. [1] only when the simulator's frames have an ``infra``
image. [2] only for scenarios with ``odometry`` / ``imu`` sections (or ``robot_data=True``,
``--robot-data``): wheel odometry and the camera IMU of minebl_ros.sim.odometry, the mount
base_link -> camera_link -> camera_color_frame -> camera_color_optical_frame (and camera_link ->
camera_gyro_frame -> camera_imu_optical_frame, "imu") as realsense-ros names it; stamped on the
frames' clock, one sample before the first and after the last frame included. Ground-truth
detections are every visible ball (the simulator's ``visible``): u, v, radius_px, score 1 and
label ``anchor:<anchor id>`` or ``target:<target id>`` (as camera_node's truth_label). Header
stamps are ``start_time_ns`` plus the frame's time since the bag's first frame, and each
message's log time equals its header stamp, so the same arguments give
byte-identical message payloads and timestamps. MCAP chunks are zstd-compressed. The scenario
and the generation arguments are stored in the bag's ``custom_data`` (keys ``minebl.*``).
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import yaml
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin

from minebl_ros.bag import topics as T
from minebl_ros.bag.convert import MessageFactory
from minebl_ros.bag.reader import BagSummary, bag_info
from minebl_ros.bag.robot import robot_messages
from minebl_ros.bag.types import BagError, typestore
from minebl_ros.core.anchors import AnchorMap, AnchorMapError
from minebl_ros.resources import ParamFileError, params_dir, read_param_file, scenario_path
from minebl_ros.sim.odometry import SimRobotData
from minebl_ros.sim.render import SimFrame, TunnelSimulator
from minebl_ros.sim.scenario import Scenario

if sys.version_info >= (3, 14):  # pragma: no cover - same choice as rosbags
    from compression import zstd
else:
    from backports import zstd

DEFAULT_START_NS = 1_735_689_600 * 1_000_000_000
"""Header stamp of the first frame by default: 2025-01-01T00:00:00Z (fixed, so bags are reproducible)."""


def load_anchor_map(path: Path | None = None) -> AnchorMap:
    """Anchor map of a ROS parameter file like params/anchors.yaml (``/**: ros__parameters:``) or a
    plain mapping with ``anchor_ids``, ``anchor_positions`` (flat x, y, z) and ``anchor_radius``."""
    p = Path(path) if path is not None else params_dir() / "anchors.yaml"
    if not p.is_file():
        raise AnchorMapError(f"anchor map file '{p}' does not exist")
    try:
        doc = read_param_file(p)
    except ParamFileError as exc:
        raise AnchorMapError(f"anchor map file: {exc}") from exc
    candidates = [doc]
    for v in doc.values():
        if isinstance(v, Mapping) and isinstance(v.get("ros__parameters"), Mapping):
            candidates.append(v["ros__parameters"])
    for c in candidates:
        if "anchor_ids" in c and "anchor_positions" in c:
            radius = c.get("anchor_radius", 0.035)
            return AnchorMap.from_flat(c["anchor_ids"], c["anchor_positions"], radius=float(radius))
    raise AnchorMapError(f"anchor map file '{p}' has no anchor_ids and anchor_positions")


def scenario_anchor_file(raw: Mapping[str, Any], scenario_file: Path) -> Path:
    """The anchor map a scenario names (``anchor_map``, a file in params/ or beside the scenario
    file, or a path), else params/anchors.yaml."""
    name = raw.get("anchor_map")
    if not name:
        return params_dir() / "anchors.yaml"
    p = Path(str(name))
    for cand in (p, params_dir() / p, scenario_file.parent / p):
        if cand.is_file():
            return cand
    raise AnchorMapError(
        f"scenario '{scenario_file}' names anchor_map '{name}', which is neither in {params_dir()} nor beside it"
    )


def _scenario_dict(
    scenario: str | Path,
    seed: int | None,
    rate_hz: float | None,
    overrides: Mapping[str, Any] | None,
    robot_data: bool | None = None,
) -> tuple[dict[str, Any], Path]:
    path = scenario_path(str(scenario))
    try:
        raw = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ValueError(f"scenario file '{path}' is not valid YAML: {' '.join(str(exc).split())}") from exc
    if not isinstance(raw, Mapping):
        raise ValueError(f"scenario file '{path}' must hold a mapping, got {type(raw).__name__}")
    raw = dict(raw)
    raw.update(dict(overrides or {}))
    if seed is not None:
        raw["seed"] = seed
    if rate_hz is not None:
        raw["rate_hz"] = rate_hz
    if robot_data is True:  # the scenario's sections, else the defaults
        raw["odometry"] = raw.get("odometry") or {}
        raw["imu"] = raw.get("imu") or {}
    elif robot_data is False:
        raw.pop("odometry", None)
        raw.pop("imu", None)
    return raw, path


@dataclass(frozen=True)
class SimSetup:
    """The simulator a bag is rendered from and which of its frames the bag holds."""

    simulator: TunnelSimulator
    anchors: AnchorMap
    first_frame: int  # simulator frame index of the bag's first frame
    frames: int  # number of frames in the bag
    rate_hz: float
    scenario_dict: dict[str, Any]  # the scenario as rendered (file + overrides), for the record
    scenario_file: Path
    anchors_file: Path

    @property
    def frame_indices(self) -> range:
        return range(self.first_frame, self.first_frame + self.frames)

    def robot_data(self) -> SimRobotData | None:
        """The odometry and IMU of the run (None when the scenario has neither)."""
        sc = self.simulator.scenario
        if sc.odometry is None and sc.imu is None:
            return None
        return SimRobotData(sc, camera_in_base=self.simulator.camera_in_base)

    def robot_messages(self, store: Any, start_time_ns: int) -> list[tuple[int, str, Any]]:
        """(stamp, topic, message) of the robot topics the bag holds (empty without robot data)."""
        data = self.robot_data()
        if data is None:
            return []
        first, last = self.first_frame / self.rate_hz, (self.first_frame + self.frames - 1) / self.rate_hz
        return robot_messages(store, data, first, last, int(start_time_ns))


def sim_setup(
    scenario: str | Path,
    seconds: float,
    seed: int | None = None,
    anchors_file: Path | None = None,
    *,
    rate_hz: float | None = None,
    start_s: float = 0.0,
    overrides: Mapping[str, Any] | None = None,
    robot_data: bool | None = None,
) -> SimSetup:
    """The simulator and frame range :func:`write_sim_bag` renders for these arguments."""
    if not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"seconds must be a positive number, got {seconds!r}")
    if not (isinstance(start_s, (int, float)) and math.isfinite(start_s) and start_s >= 0):
        raise ValueError(f"start_s must be a non-negative number, got {start_s!r}")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise ValueError(f"seed must be a non-negative integer or None, got {seed!r}")
    if robot_data not in (None, True, False):
        raise ValueError(f"robot_data must be None, True or False, got {robot_data!r}")
    raw, scenario_file = _scenario_dict(scenario, seed, rate_hz, overrides, robot_data)
    anchors_path = Path(anchors_file) if anchors_file is not None else scenario_anchor_file(raw, scenario_file)
    amap = load_anchor_map(anchors_path)
    if overrides is None or "ball_radius" not in overrides:
        raw["ball_radius"] = amap.radius  # as camera_node: the balls are the anchor map's
    rate = raw.get("rate_hz", Scenario.rate_hz)
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"rate_hz must be a positive number, got {rate!r}")
    rate = float(rate)
    k0 = int(round(start_s * rate))
    n = max(1, int(round(seconds * rate)))
    raw["duration_s"] = (k0 + n) / rate  # the simulator renders frames [0, k0 + n)
    sim = TunnelSimulator(Scenario.from_dict(raw), list(amap.ids), amap.positions)
    if sim.num_frames < k0 + n:  # float rounding of duration_s * rate
        raise ValueError(f"scenario renders {sim.num_frames} frames, {k0 + n} needed")
    return SimSetup(sim, amap, k0, n, sim.scenario.rate_hz, raw, scenario_file, anchors_path)


def write_sim_bag(
    out: Path | str,
    scenario: str | Path,
    seconds: float,
    seed: int | None,
    anchors_file: Path | None = None,
    *,
    rate_hz: float | None = None,
    start_s: float = 0.0,
    start_time_ns: int = DEFAULT_START_NS,
    overrides: Mapping[str, Any] | None = None,
    storage: str = "mcap",
    compression_level: int | None = None,
    infra: bool | None = None,
    robot_data: bool | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> BagSummary:
    """Render ``seconds`` of ``scenario`` and write it as a rosbag2 bag directory ``out``.

    - scenario: name in params/scenarios or a path to a scenario YAML file.
    - seed: the simulator's seed (None keeps the scenario's).
    - anchors_file: the anchor map (default: the scenario's ``anchor_map``, else
      params/anchors.yaml); its radius is the balls' radius, as camera_node does.
    - rate_hz: frame rate (None keeps the scenario's). The bag holds round(seconds * rate) frames.
    - start_s: scenario time of the first frame, rounded to the frame grid (the robot stands at its
      dock for the scenario's ``robot.dwell_s``); the bag's stamps still start at ``start_time_ns``.
    - overrides: top-level scenario keys to replace, e.g. ``{"width": 320, "height": 180}``.
    - storage: "mcap" (zstd-compressed chunks, default) or "sqlite3" (uncompressed).
    - compression_level: zstd level of the MCAP chunks (None: rosbags' default, 3; 19 gives about
      10 % smaller bags at 0.4 s per 848x480 frame).
    - infra: write /camera/camera/infra1/image_rect_raw (None: when the simulator renders it;
      False: never; True: required).
    - robot_data: write /odom, /tf, /tf_static and /camera/camera/imu (None: when the scenario
      has ``odometry`` / ``imu`` sections; True: with the default sections where it has none;
      False: never).
    - progress: called with (frames written, total) after each frame.

    Returns the written bag's :class:`BagSummary`. Raises BagError when ``out`` exists or cannot
    be written, ValueError subclasses (ScenarioError, ResourceError, AnchorMapError) naming a bad
    scenario, anchor map or argument. Nothing is left at ``out`` after a failure.
    """
    out = Path(out)
    if out.exists():
        raise BagError(f"output '{out}' exists already; remove it or choose another path")
    if storage not in ("mcap", "sqlite3"):
        raise ValueError(f"storage must be 'mcap' or 'sqlite3', got {storage!r}")
    if compression_level is not None and not -7 <= int(compression_level) <= 22:
        raise ValueError(f"compression_level must be a zstd level in [-7, 22], got {compression_level!r}")
    if int(start_time_ns) < 0:
        raise ValueError(f"start_time_ns must be >= 0, got {start_time_ns!r}")

    setup = sim_setup(
        scenario,
        seconds,
        seed,
        anchors_file,
        rate_hz=rate_hz,
        start_s=start_s,
        overrides=overrides,
        robot_data=robot_data,
    )
    sim, amap, k0, n, rate = setup.simulator, setup.anchors, setup.first_frame, setup.frames, setup.rate_hz

    store = typestore()
    fac = MessageFactory(store)
    robot = setup.robot_messages(store, start_time_ns)
    first = sim.frame(k0)
    has_infra = getattr(first, "infra", None) is not None
    if infra is True and not has_infra:
        raise ValueError(f"infra=True but scenario '{scenario}' renders no infrared image")
    has_infra = has_infra and infra is not False

    writer = Writer(out, version=9, storage_plugin=StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3)
    if storage == "mcap":
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    for key, value in _custom_data(setup, scenario, start_time_ns).items():
        writer.set_custom_data(key, value)
    created = False
    try:
        try:
            writer.open()
        except Exception as exc:
            raise BagError(f"cannot create bag '{out}': {exc}") from exc
        created = True
        if compression_level is not None:
            _set_chunk_level(writer, int(compression_level))
        conns = {}
        for topic, (msgtype, qos) in T.SIM_TOPICS.items():
            if topic == T.INFRA_IMAGE and not has_infra:
                continue
            conns[topic] = writer.add_connection(topic, msgtype, typestore=store, offered_qos_profiles=[qos])
        for topic in dict.fromkeys(topic for _, topic, _ in robot):
            msgtype, qos = T.ROBOT_TOPICS[topic]
            conns[topic] = writer.add_connection(topic, msgtype, typestore=store, offered_qos_profiles=[qos])

        def put(topic: str, msg: Any, ts: int) -> None:
            msgtype = (T.SIM_TOPICS.get(topic) or T.ROBOT_TOPICS[topic])[0]
            writer.write(conns[topic], ts, fac.serialize(msg, msgtype))

        put(T.ANCHORS, fac.anchor_map(amap, fac.header(start_time_ns, T.MAP_FRAME)), start_time_ns)
        intr = sim.intrinsics
        j = 0  # robot messages go in stamp order between the frames
        for i in range(n):
            frame = first if i == 0 else sim.frame(k0 + i)
            ts = int(start_time_ns) + int(round(i * 1e9 / rate))
            while j < len(robot) and robot[j][0] <= ts:
                put(robot[j][1], robot[j][2], robot[j][0])
                j += 1
            for topic, msg in frame_messages(fac, frame, intr, ts, has_infra):
                put(topic, msg, ts)
            if progress is not None:
                progress(i + 1, n)
        for ts_r, topic, msg in robot[j:]:
            put(topic, msg, ts_r)
        writer.close()
    except BaseException:
        try:
            writer.abort()
        except Exception:  # noqa: BLE001 - the original error matters
            pass
        if created:
            shutil.rmtree(out, ignore_errors=True)
        raise
    return bag_info(out)


def verify_sim_bag(path: Path | str, anchors_file: Path | None = None) -> str | None:
    """Re-render a simulated bag from what it records (``custom_data``) and compare the payloads.

    Returns None when the current simulator, scenario record and anchor map give the bag's message
    payloads and timestamps exactly, else a one-line description of the first difference (a stale
    bag: regenerate it). anchors_file defaults to the recorded ``minebl.anchors_file`` in params/.
    Raises BagError for a bag that was not written by :func:`write_sim_bag`.
    """
    from minebl_ros.bag.reader import read_bag

    info = bag_info(path)
    cd = info.custom_data
    needed = ("minebl.scenario_yaml", "minebl.first_frame", "minebl.frames", "minebl.start_time_ns")
    missing = [k for k in needed if k not in cd]
    if missing:
        raise BagError(f"bag '{path}' was not written by write_sim_bag (no {', '.join(missing)} in custom_data)")
    raw = yaml.safe_load(cd["minebl.scenario_yaml"])
    amap = load_anchor_map(anchors_file or params_dir() / cd.get("minebl.anchors_file", "anchors.yaml"))
    sim = TunnelSimulator(Scenario.from_dict(raw), list(amap.ids), amap.positions)
    k0, n, start = int(cd["minebl.first_frame"]), int(cd["minebl.frames"]), int(cd["minebl.start_time_ns"])
    store = typestore()
    fac = MessageFactory(store)
    recorded = {(m.topic, m.timestamp_ns): m.msg for m in read_bag(path, raw=True)}
    has_infra = T.INFRA_IMAGE in info.topics
    expected = [(T.ANCHORS, start, fac.anchor_map(amap, fac.header(start, T.MAP_FRAME)))]
    for i in range(n):
        ts = start + int(round(i * 1e9 / sim.scenario.rate_hz))
        frame = sim.frame(k0 + i)
        expected.extend((topic, ts, msg) for topic, msg in frame_messages(fac, frame, sim.intrinsics, ts, has_infra))
    sc = sim.scenario
    if sc.odometry is not None or sc.imu is not None:
        rate = sim.scenario.rate_hz
        data = SimRobotData(sc, camera_in_base=sim.camera_in_base)
        robot = robot_messages(store, data, k0 / rate, (k0 + n - 1) / rate, start)
        expected.extend((topic, ts, msg) for ts, topic, msg in robot)
    keys = set()
    for topic, ts, msg in expected:
        keys.add((topic, ts))
        got = recorded.get((topic, ts))
        if got is None:
            return f"{path}: no {topic} message at t={ts} ns"
        if got != fac.serialize(msg, (T.SIM_TOPICS.get(topic) or T.ROBOT_TOPICS[topic])[0]):
            return f"{path}: {topic} at t={ts} ns differs from a fresh rendering (the bag is stale)"
    extra = sorted(set(recorded) - keys)
    if extra:
        return f"{path}: unexpected {extra[0][0]} message at t={extra[0][1]} ns"
    return None


def frame_messages(
    fac: MessageFactory, frame: SimFrame, intr, ts: int, has_infra: bool = False
) -> list[tuple[str, Any]]:
    """(topic, message) of one simulated frame stamped ``ts`` ns, in camera_node's publishing order."""
    cam = fac.header(ts, T.COLOR_FRAME)
    info = fac.camera_info(intr, cam)
    msgs: list[tuple[str, Any]] = [
        (T.COLOR_IMAGE, fac.image(frame.color, T.COLOR_ENCODING, cam)),
        (T.COLOR_INFO, info),
        (T.DEPTH_IMAGE, fac.image(frame.depth_mm, T.DEPTH_ENCODING, cam)),
        (T.DEPTH_INFO, info),
    ]
    if has_infra:
        infra = getattr(frame, "infra", None)
        if infra is None:
            raise BagError(f"frame {frame.index} has no infrared image although the first frame had one")
        msgs.append((T.INFRA_IMAGE, fac.image(infra, T.INFRA_ENCODING, cam)))
    gt = fac.header(ts, T.MAP_FRAME)
    msgs.append((T.GT_POSE, fac.pose_stamped(frame.base_in_map, gt)))
    msgs.append((T.GT_TARGETS, fac.target_array([(str(t.id), t.position) for t in frame.targets], gt)))
    nodes = [
        (
            (T.ANCHOR_LABEL_PREFIX if n.kind == "anchor" else T.TARGET_LABEL_PREFIX) + str(n.id),
            n.u,
            n.v,
            n.radius_px,
            1.0,
        )
        for n in frame.visible
    ]
    msgs.append((T.GT_DETECTIONS, fac.detection_array(nodes, cam)))
    return msgs


def _set_chunk_level(writer: Writer, level: int) -> None:
    """Compress MCAP chunks at ``level``: rosbags 0.11 calls ``storage.compressor(bytes)`` per chunk."""
    st = writer.storage
    if st is None or not hasattr(st, "compressor") or getattr(st, "compression", "") != "zstd":
        raise BagError("this rosbags version does not expose the MCAP chunk compressor; omit compression_level")
    st.compressor = partial(zstd.compress, level=level)


def _custom_data(setup: SimSetup, scenario: str | Path, start_time_ns: int) -> dict[str, str]:
    sc = setup.simulator.scenario
    return {
        "minebl.generator": "minebl_ros.bag.simbag",
        "minebl.scenario": str(scenario),
        "minebl.scenario_name": sc.name,
        "minebl.scenario_file": setup.scenario_file.name,
        "minebl.seed": str(sc.seed),
        "minebl.rate_hz": repr(sc.rate_hz),
        "minebl.first_frame": str(setup.first_frame),
        "minebl.start_s": repr(setup.first_frame / sc.rate_hz),
        "minebl.frames": str(setup.frames),
        "minebl.start_time_ns": str(int(start_time_ns)),
        "minebl.anchors_file": setup.anchors_file.name,
        "minebl.camera_in_base": " ".join(repr(float(v)) for v in sc.camera_in_base),
        "minebl.scenario_yaml": yaml.safe_dump(dict(setup.scenario_dict), sort_keys=True),
    }


# ---------------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m minebl_ros.bag.simbag",
        description="Write a simulated scenario as a rosbag2 MCAP bag (camera, ground truth, anchor map;"
        " odometry, TF and IMU for scenarios that have them).",
    )
    ap.add_argument("out", type=Path, help="bag directory to create (must not exist)")
    ap.add_argument("--scenario", default="default", help="name in params/scenarios or a YAML path")
    ap.add_argument("--seconds", type=float, required=True, help="length of the bag (s)")
    ap.add_argument("--seed", type=int, default=None, help="simulator seed (default: the scenario's)")
    ap.add_argument("--anchors", type=Path, default=None, help="anchor map (default: the scenario's anchor_map)")
    ap.add_argument("--rate", type=float, default=None, help="frame rate (Hz; default: the scenario's)")
    ap.add_argument("--start", type=float, default=0.0, help="scenario time of the first frame (s)")
    ap.add_argument("--width", type=int, default=None, help="image width (default: the scenario's)")
    ap.add_argument("--height", type=int, default=None, help="image height (default: the scenario's)")
    ap.add_argument("--start-time-ns", type=int, default=DEFAULT_START_NS, help="header stamp of frame 0")
    ap.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    ap.add_argument("--zstd-level", type=int, default=None, help="zstd level of the MCAP chunks (default 3)")
    ir = ap.add_mutually_exclusive_group()
    ir.add_argument("--infra", dest="infra", action="store_true", default=None, help="require the infrared image")
    ir.add_argument("--no-infra", dest="infra", action="store_false", help="leave the infrared image out")
    rd = ap.add_mutually_exclusive_group()
    rd.add_argument(
        "--robot-data",
        dest="robot_data",
        action="store_true",
        default=None,
        help="write /odom, /tf, /tf_static and the camera IMU (default: when the scenario has odometry/imu)",
    )
    rd.add_argument("--no-robot-data", dest="robot_data", action="store_false", help="leave them out")
    ap.add_argument("--quiet", action="store_true", help="print only the summary")
    return ap


def _verify_main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m minebl_ros.bag.simbag --verify",
        description="Re-render simulated bags from their records; exit 1 when any differs (is stale).",
    )
    ap.add_argument("bags", type=Path, nargs="+")
    ap.add_argument("--anchors", type=Path, default=None, help="anchor map (default: the recorded one)")
    args = ap.parse_args(argv)
    status = 0
    for bag in args.bags:
        try:
            diff = verify_sim_bag(bag, args.anchors)
        except (ValueError, OSError) as exc:
            print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
            status = 1
            continue
        print(f"{bag}: up to date" if diff is None else diff)
        status = status if diff is None else 1
    return status


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["--verify"]:
        return _verify_main(argv[1:])
    args = build_parser().parse_args(argv)
    overrides = {k: v for k, v in (("width", args.width), ("height", args.height)) if v is not None}

    def progress(done: int, total: int) -> None:
        if not args.quiet and (done == total or done % 10 == 0):
            print(f"\r{done}/{total} frames", end="\n" if done == total else "", file=sys.stderr, flush=True)

    try:
        summary = write_sim_bag(
            args.out,
            args.scenario,
            args.seconds,
            args.seed,
            args.anchors,
            rate_hz=args.rate,
            start_s=args.start,
            start_time_ns=args.start_time_ns,
            overrides=overrides or None,
            storage=args.storage,
            compression_level=args.zstd_level,
            infra=args.infra,
            robot_data=args.robot_data,
            progress=progress,
        )
    except (ValueError, OSError) as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1
    print(summary)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
