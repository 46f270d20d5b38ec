"""The node processes of one pipeline run: their command lines, start, restart (from a warm spare
when one is ready) and a clean stop with a deadline.

Its own launcher because ros2 launch has no wheel for the venv install; ``launch/minebl.launch.py``
starts the same nodes with the same parameter files for a ROS install.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from minebl_ros.resources import ParamFileError, params_dir

if TYPE_CHECKING:
    from minebl_ros.core.transforms import Transform

ParamValue = str | bool | int | float | Sequence[str | bool | int | float]
"""A parameter override: typed, or a string taken as YAML (as on a ros2 command line)."""

NODES = ("camera_node", "detector_node", "ranging_node", "pose_solver_node")
ABORT_GRACE_S = 5.0
"""After SIGABRT at the shutdown deadline, how long a hung node has to dump its stacks and die."""
MANAGED_NODES = ("pose_solver_node",)
"""Lifecycle nodes: the pipeline has no lifecycle manager, so it starts them with autostart:=true."""


def default_param_files() -> list[Path]:
    """The bundled anchor map and node settings (params/anchors.yaml, params/minebl.yaml)."""
    d = params_dir()
    return [d / "anchors.yaml", d / "minebl.yaml"]


PRIOR_OFFSET_SIGMAS = (1.0, -1.0, 1.0)
"""How far the start-up prior scenario_setup gives is off the robot's true start: x, y and yaw in
units of the identifier's documented initial_position_sigma / initial_rotation_sigma (1 m, 0.35 rad),
so every simulated run starts from a prior as wrong as the sigmas say a real one can be, not from the
truth (chi-square 3 of the prior's 6 dof)."""


def offset_prior(base_in_map: Transform, offset_sigmas: tuple[float, float, float] = PRIOR_OFFSET_SIGMAS) -> Transform:
    """A start-up prior (base_link in map) for a robot truly at ``base_in_map``: moved by
    ``offset_sigmas`` (map x, map y, yaw about map z) times the documented prior sigmas, deterministically."""
    import numpy as np

    from minebl_ros.core.identification import IdentifierConfig
    from minebl_ros.core.transforms import Transform, yaw_to_rotation

    cfg = IdentifierConfig()
    sx, sy, syaw = offset_sigmas
    p, r = cfg.initial_position_sigma, cfg.initial_rotation_sigma
    t = np.asarray(base_in_map.translation, dtype=float) + [sx * p, sy * p, 0.0]
    return Transform(yaw_to_rotation(syaw * r) @ base_in_map.rotation, t)


def scenario_dock(scenario: str) -> list[float]:
    """The ranging node's initial_pose (x y z qx qy qz qw, base_link in map) for a simulator scenario:
    the robot's dock (where the scenario starts it) off by the prior's documented sigmas
    (``offset_prior``), as an operator would set it, roughly, on a real robot."""
    from minebl_ros.core.transforms import Transform, yaw_to_rotation

    x, y, yaw = _scenario(scenario).robot.pose_at(0.0)
    return [float(v) for v in offset_prior(Transform(yaw_to_rotation(yaw), [x, y, 0.0])).to_xyzquat()]


def scenario_setup(scenario: str) -> tuple[list[Path], dict[str, dict[str, ParamValue]]]:
    """Parameter files and overrides to run the pipeline on a simulator scenario: the anchor map the
    scene was laid out for (the scenario's ``anchor_map``) and its dock as ``initial_pose``."""
    files = [params_dir() / _scenario(scenario).anchor_map, params_dir() / "minebl.yaml"]
    overrides: dict[str, dict[str, ParamValue]] = {
        "camera_node": {"scenario": scenario},
        "ranging_node": {"initial_pose": scenario_dock(scenario)},
    }
    return files, overrides


def _scenario(scenario: str):  # noqa: ANN202 - sim.scenario.Scenario, imported only when used
    import yaml

    from minebl_ros.resources import scenario_path
    from minebl_ros.sim.scenario import Scenario

    return Scenario.from_dict(yaml.safe_load(scenario_path(scenario).read_text()) or {})


def apply_local_dds_defaults(env: dict[str, str] | os._Environ) -> None:
    """Keep discovery on loopback and, unless the user has a profile of their own, use the
    bundled Fast DDS profile whose shared-memory segment carries whole camera frames."""
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if env.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp") == "rmw_fastrtps_cpp":
        if "FASTRTPS_DEFAULT_PROFILES_FILE" not in env and "FASTDDS_DEFAULT_PROFILES_FILE" not in env:
            env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(params_dir() / "fastdds_localhost.xml")


def ros_env(domain_id: int | None = None) -> dict[str, str]:
    """The current environment with DDS kept on this machine and an optional domain id."""
    env = dict(os.environ)
    apply_local_dds_defaults(env)
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def param_arg(value: ParamValue) -> str:
    """A parameter value as ``-p node:name:=VALUE`` takes it (YAML): a string is passed as it is."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(param_arg(v) for v in value) + "]"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def node_command(node: str, param_files: Sequence[Path], overrides: dict[str, ParamValue] | None = None) -> list[str]:
    """The command line of one node process: its module, the parameter files, then the overrides."""
    cmd = [sys.executable, "-m", f"minebl_ros.nodes.{node}", "--ros-args"]
    for f in param_files:
        cmd += ["--params-file", str(f)]
    if node in MANAGED_NODES:
        cmd += ["-p", f"{node}:autostart:=true"]
    # Node-qualified: rcl ranks a node's own section of a parameter file above wildcard overrides.
    for k, v in (overrides or {}).items():
        cmd += ["-p", f"{node}:{k}:={param_arg(v)}"]
    return cmd


@dataclass
class Pipeline:
    """The node processes of one pipeline run."""

    param_files: list[Path] = field(default_factory=default_param_files)
    overrides: dict[str, dict[str, ParamValue]] = field(default_factory=dict)
    nodes: Sequence[str] = NODES
    env: dict[str, str] = field(default_factory=ros_env)
    log_dir: Path | None = None
    warm_spares: bool = False
    spare_delay_s: float = 3.0
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)
    spares: dict[str, subprocess.Popen] = field(default_factory=dict)
    _spare_due: dict[str, float] = field(default_factory=dict)
    _ready_fds: dict[int, int] = field(default_factory=dict)
    _ready_pids: set[int] = field(default_factory=set)
    _logs: list = field(default_factory=list)
    hung: list[str] = field(default_factory=list)
    """Processes the last stop() had to abort (their logs hold the stack dump)."""

    def start(self) -> None:
        for f in self.param_files:
            if not Path(f).is_file():
                raise ParamFileError(f"parameter file '{f}' does not exist")
        for node in self.nodes:
            self.procs[node] = self._popen(node, "w", warm=False)
        if self.warm_spares:
            for node in self.nodes:
                self.spares[node] = self._popen(node, "a", warm=True)

    def _popen(self, node: str, mode: str, warm: bool) -> subprocess.Popen:
        out = subprocess.DEVNULL
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            out = open(self.log_dir / f"{node}.log", mode)  # noqa: SIM115 - closed in stop()
            self._logs.append(out)
        cmd = node_command(node, self.param_files, self.overrides.get(node))
        # Nodes die with us (minebl_ros.ros.runtime.die_with_supervisor). Linux ties the parent-death signal to the
        # thread that forks: start and restart nodes from a thread that lives as long as the pipeline.
        # Faulthandler on: a node aborted at the shutdown deadline (stop()) logs where it hung.
        env = {"PYTHONFAULTHANDLER": "1", **self.env, "MINEBL_SUPERVISOR_PID": str(os.getpid())}
        if not warm:
            return subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT)
        r, w = os.pipe()
        cmd[1:3] = ["-m", "minebl_ros.launch.warm", "--ready-fd", str(w), f"minebl_ros.nodes.{node}"]
        try:
            proc = subprocess.Popen(
                cmd, env=env, stdin=subprocess.PIPE, stdout=out, stderr=subprocess.STDOUT, text=True, pass_fds=(w,)
            )
        finally:
            os.close(w)
        os.set_blocking(r, False)
        self._ready_fds[proc.pid] = r
        return proc

    def spares_ready(self) -> bool:
        """Every node has a spare that has finished importing (warm_spares only; else True)."""
        if not self.warm_spares:
            return True
        if self._spare_due or len(self.spares) < len(self.procs):
            return False
        return all(self._ready(p) for p in self.spares.values())

    def _ready(self, proc: subprocess.Popen) -> bool:
        if proc.pid in self._ready_pids:
            return True
        fd = self._ready_fds.get(proc.pid)
        if fd is None:
            return False
        try:
            got = os.read(fd, 1)
        except BlockingIOError:
            return False
        self._forget_ready(proc)
        if got == b"r":
            self._ready_pids.add(proc.pid)
        return got == b"r"

    def _forget_ready(self, proc: subprocess.Popen) -> None:
        fd = self._ready_fds.pop(proc.pid, None)
        if fd is not None:
            os.close(fd)

    def _go(self, proc: subprocess.Popen) -> None:
        from minebl_ros.launch.warm import GO

        self._forget_ready(proc)
        self._ready_pids.discard(proc.pid)
        proc.stdin.write(GO + "\n")
        proc.stdin.flush()

    def restart(self, node: str) -> None:
        """Start a node again (after it exited): its warm spare if one is ready, else a new process.

        The log is appended to. A used spare is replaced ``spare_delay_s`` later (maintain()), so
        its imports do not compete for the CPU with the node that has just taken over.
        """
        old = self.procs.get(node)
        if old is not None and old.poll() is None:
            old.kill()
            old.wait()
        spare = self.spares.pop(node, None)
        if spare is not None and spare.poll() is None:
            self.procs[node] = spare
            self._go(spare)
        else:
            if spare is not None:
                self._forget_ready(spare)
            self.procs[node] = self._popen(node, "a", warm=False)
        if self.warm_spares:
            self._spare_due[node] = time.monotonic() + self.spare_delay_s

    def maintain(self) -> None:
        """Start the spares that are due (warm_spares only)."""
        now = time.monotonic()
        for node, spare in list(self.spares.items()):
            if spare.poll() is not None and node not in self._spare_due:  # a spare that died: replace it
                self._forget_ready(spare)
                del self.spares[node]
                self._spare_due[node] = now + self.spare_delay_s
        for node, due in list(self._spare_due.items()):
            if now >= due:
                del self._spare_due[node]
                self.spares[node] = self._popen(node, "a", warm=True)

    def dead(self) -> dict[str, int]:
        """Nodes that have exited, with their exit codes."""
        return {n: p.returncode for n, p in self.procs.items() if p.poll() is not None}

    def stop(self, timeout: float = 15.0) -> dict[str, int]:
        """SIGINT every node and wait until one deadline, ``timeout`` from now; returns the exit codes
        (of the nodes, not spares).

        A process still running at the deadline gets SIGABRT, on which Python's faulthandler (on in
        every node: PYTHONFAULTHANDLER) writes each thread's stack to its log, then SIGKILL if it has
        not died ``ABORT_GRACE_S`` later. Its exit code is then -6 (or -9) and its name is in ``hung``.
        """
        for spare in self.spares.values():
            if spare.poll() is None:
                spare.stdin.close()  # end of input: a waiting spare exits 0
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        deadline = time.monotonic() + timeout
        waiting = {**self.procs, **{f"{n} (spare)": p for n, p in self.spares.items()}}
        codes = {}
        self.hung = []
        for n, p in waiting.items():
            try:
                codes[n] = p.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self.hung.append(n)
        for n in self.hung:
            waiting[n].send_signal(signal.SIGABRT)
        for n in self.hung:
            try:
                codes[n] = waiting[n].wait(timeout=ABORT_GRACE_S)
            except subprocess.TimeoutExpired:
                waiting[n].kill()
                codes[n] = waiting[n].wait()
        codes = {n: codes[n] for n in self.procs}
        self.spares.clear()
        self._spare_due.clear()
        for fd in self._ready_fds.values():
            os.close(fd)
        self._ready_fds.clear()
        for f in self._logs:
            f.close()
        self._logs.clear()
        return codes
