"""Supervisor: back-off policy (no processes), and the live pipeline surviving a SIGKILL of each node.

The live test runs the four nodes as processes on the default simulator scenario, kills each in
turn with SIGKILL and measures the time from the kill to the first /minebl/pose computed from a
camera frame taken after the kill (its stamp is later than the kill), so poses already in flight
do not count: every node lies on the path from the camera to the pose, so such a pose proves the
killed node was restarted and is working again. The test waits on that event (a deadline only bounds a
failure) and checks that the warm spare took over, which is what makes recovery fast; how fast (the
README's 0.6 to 1.9 s) is a measurement, printed here, not asserted: a wall-clock bound failed on a
loaded machine (2.19 s against 2.0).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from minebl_ros.launch.pipeline import NODES, Pipeline, ros_env, scenario_setup
from minebl_ros.launch.supervisor import RestartPolicy, Supervisor, SupervisorError
from minebl_ros.ros.shm import SEGMENT

RECOVERY_DEADLINE_S = 30.0
"""A failure bound (no pose after the kill), not the recovery time."""


class FakeProc:
    def __init__(self, code: int | None = None) -> None:
        self.code = code
        self.pid = 1

    def poll(self) -> int | None:
        return self.code


class FakePipeline(Pipeline):
    def start(self) -> None:
        self.procs = {n: FakeProc() for n in self.nodes}
        self.spawned = []

    def restart(self, node: str) -> None:
        self.spawned.append(node)
        self.procs[node] = FakeProc()


def test_policy_backs_off_and_rejects_nonsense() -> None:
    p = RestartPolicy(initial_s=0.1, factor=2.0, max_s=1.0)
    assert [p.delay(k) for k in range(6)] == pytest.approx([0.1, 0.2, 0.4, 0.8, 1.0, 1.0])
    with pytest.raises(SupervisorError, match="max_s=0.01"):
        RestartPolicy(initial_s=0.1, max_s=0.01)
    with pytest.raises(SupervisorError, match="factor=0.5"):
        RestartPolicy(factor=0.5)


def test_restart_delay_grows_for_quick_failures_and_resets_after_stable_run() -> None:
    now = [0.0]
    pipe = FakePipeline(nodes=("a", "b"))
    sup = Supervisor(pipe, RestartPolicy(initial_s=0.1, factor=2.0, max_s=1.0, stable_s=5.0), log=lambda m: None)
    sup.clock = lambda: now[0]
    sup.start()
    waits = []
    for _ in range(4):  # 'a' crashes right after every start
        pipe.procs["a"].code = -9
        sup.poll()
        exited = now[0]
        while not sup.poll():
            now[0] += 0.01
        waits.append(now[0] - exited)
    assert waits == pytest.approx([0.1, 0.2, 0.4, 0.8], abs=0.011)
    assert pipe.spawned == ["a"] * 4 and sup.restarts("a") == 4 and sup.restarts("b") == 0
    now[0] += 6.0  # a stable run: the next restart is at once (after_stable_s, 0 by default)
    pipe.procs["a"].code = 1
    assert sup.poll() and sup.events[-1].restarted == sup.events[-1].exited
    assert sup.events[-1].code == 1 and sup.events[-1].attempt == 5


def _need_ros() -> None:
    from conftest import REQUIRE_ROS

    if not REQUIRE_ROS:
        pytest.importorskip("rclpy")


def test_pipeline_publishes_poses_again_after_each_node_is_killed(tmp_path, domain_id: int) -> None:
    _need_ros()
    import rclpy
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from minebl_ros.ros import qos
    from minebl_ros.ros.convert import stamp_to_ns

    files, overrides = scenario_setup("default")
    pipe = Pipeline(
        param_files=files,
        overrides=overrides,
        env=ros_env(domain_id),
        log_dir=tmp_path,
        warm_spares=True,
        spare_delay_s=1.0,
    )
    lines: list[str] = []
    sup = Supervisor(pipe, RestartPolicy(initial_s=0.0, max_s=1.0), log=lines.append)
    ctx = Context()
    rclpy.init(args=[], context=ctx, domain_id=domain_id)
    executor = SingleThreadedExecutor(context=ctx)
    probe = Node("supervisor_probe", context=ctx)
    executor.add_node(probe)
    poses: list[tuple[float, int]] = []  # (arrival monotonic s, stamp ns)
    probe.create_subscription(
        PoseWithCovarianceStamped,
        "/minebl/pose",
        lambda m: poses.append((time.monotonic(), stamp_to_ns(m.header.stamp))),
        qos.RELIABLE,
    )

    def spin_until(cond, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if cond():
                return True
            executor.spin_once(timeout_sec=0.01)
            sup.poll()
        return cond()

    def logs() -> str:
        return "\n".join(f"--- {p.name}\n{p.read_text()[-1500:]}" for p in sorted(tmp_path.glob("*.log")))

    recoveries: dict[str, float] = {}
    killed_segments: list[Path] = []
    try:
        sup.start()
        assert spin_until(lambda: len(poses) >= 10, 60.0), f"no poses before the kills\n{logs()}"
        for node in NODES:
            # Steady again (poses arriving, a spare imported for every node) before each kill.
            assert spin_until(pipe.spares_ready, 30.0), f"spares not ready\n{logs()}"
            assert spin_until(lambda: poses and time.monotonic() - poses[-1][0] < 0.2, 10.0), logs()
            pid = sup.pids()[node]
            spare_pid = pipe.spares[node].pid
            segments = _shm_segments(pid)
            kill_wall_ns, t_kill = time.time_ns(), time.monotonic()
            os.kill(pid, signal.SIGKILL)
            back = spin_until(lambda k=kill_wall_ns: any(s > k for _, s in poses[-5:]), RECOVERY_DEADLINE_S)
            assert back, f"no pose after {node} was killed, {RECOVERY_DEADLINE_S} s\n{lines}\n{logs()}"
            first = next(t for t, s in poses if s > kill_wall_ns)
            recoveries[node] = first - t_kill
            assert sup.restarts(node) == 1, lines
            assert sup.pids()[node] == spare_pid, f"{node} was restarted cold, not by its warm spare: {lines}"
            assert segments, node
            killed_segments += segments
        print(f"recovery after SIGKILL (s): { {n: round(v, 2) for n, v in recoveries.items()} }")
        assert [e.node for e in sup.events] == list(NODES)
        # The killed participants' shared memory does not stay in tmpfs once their lease has run out.
        assert spin_until(lambda: not any(s.exists() for s in killed_segments), 15.0), (
            [s for s in killed_segments if s.exists()],
            lines,
        )
    finally:
        codes = sup.stop()
        executor.remove_node(probe)
        probe.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=ctx)
    assert all(c == 0 for c in codes.values()), f"exit codes {codes}\n{logs()}"


def _shm_segments(pid: int) -> list[Path]:
    """The Fast DDS segments a process holds open (their _el lock files and the segments)."""
    out = []
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = Path(os.readlink(fd))
        except OSError:
            continue
        if SEGMENT.fullmatch(target.name):
            out += [target, target.with_name(target.name[: -len("_el")])]
    return out


def test_minebl_run_stops_its_nodes_on_sigterm(tmp_path, domain_id: int) -> None:
    _need_ros()
    env = ros_env(domain_id)
    cmd = [sys.executable, "-m", "minebl_ros.cli", "run", "--no-camera", "--no-spares", "--log-dir", str(tmp_path)]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        first = _first_line(proc, 60.0)
        assert first.startswith("running detector_node"), first
        pids = [int(m) for m in re.findall(r"pid (\d+)", first)]
        assert len(pids) == 3, first
        proc.send_signal(signal.SIGTERM)
        try:
            out, _ = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            _abort(pids)  # faulthandler: each hung node writes its stacks to its log
            pytest.fail(f"minebl run did not stop within 30 s of SIGTERM\n{_logs(tmp_path)}")
    finally:
        if proc.poll() is None:
            proc.kill()  # its nodes get SIGTERM from the kernel (ros.runtime.die_with_supervisor)
            proc.wait()
    assert proc.returncode == 0, out
    for pid in pids:  # no orphaned node
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


def test_nodes_die_with_a_killed_minebl_run(tmp_path, domain_id: int) -> None:
    _need_ros()
    env = ros_env(domain_id)
    cmd = [sys.executable, "-m", "minebl_ros.cli", "run", "--no-camera", "--no-spares", "--log-dir", str(tmp_path)]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        first = _first_line(proc, 60.0)
        pids = [int(m) for m in re.findall(r"pid (\d+)", first)]
        assert len(pids) == 3, first
    finally:
        proc.kill()
        proc.wait()

    def alive(pid: int) -> bool:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        # A zombie is dead too (reaped by init later).
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ", 1)[1][0] != "Z"

    deadline = time.monotonic() + 15.0
    while any(alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)  # polling process state; nothing to wait on for a non-child
    orphans = [p for p in pids if alive(p)]
    _abort(orphans)
    deadline = time.monotonic() + 5.0
    while any(alive(p) for p in orphans) and time.monotonic() < deadline:
        time.sleep(0.1)  # the aborted ones writing their stacks to the logs
    assert not orphans, f"orphaned nodes {orphans}\n{_logs(tmp_path)}"


def _first_line(proc: subprocess.Popen, timeout: float) -> str:
    """The process's first line of output, or a failure after timeout (a reader thread: no blocking test)."""
    got: list[str] = []
    reader = threading.Thread(target=lambda: got.append(proc.stdout.readline()), daemon=True)
    reader.start()
    reader.join(timeout)
    if not got:
        proc.kill()
        pytest.fail(f"no output from {proc.args} within {timeout:.0f} s")
    return got[0]


def _abort(pids: list[int]) -> None:
    """SIGABRT: Python's faulthandler (PYTHONFAULTHANDLER, set for every node) dumps the stacks, then exits."""
    for pid in pids:
        try:
            os.kill(pid, signal.SIGABRT)
        except ProcessLookupError:
            pass


def _logs(d: Path) -> str:
    return "\n".join(f"--- {p.name}\n{p.read_text()[-3000:]}" for p in sorted(d.glob("*.log")))


def test_overrides_are_typed_and_passed_as_ros_yaml() -> None:
    from minebl_ros.launch.pipeline import node_command, param_arg, scenario_dock

    assert param_arg(True) == "true" and param_arg("default") == "default" and param_arg(3) == "3"
    assert param_arg([0.5, -1.25, 1e-3]) == "[0.5, -1.25, 0.001]"
    files, overrides = scenario_setup("default")
    dock = overrides["ranging_node"]["initial_pose"]
    assert dock == scenario_dock("default") and len(dock) == 7 and all(isinstance(v, float) for v in dock)
    cmd = node_command("ranging_node", files, overrides["ranging_node"])
    assert cmd[-1] == "ranging_node:initial_pose:=[" + ", ".join(repr(v) for v in dock) + "]"
