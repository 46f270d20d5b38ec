"""Keep every node process of a pipeline running: restart one that dies, with exponential back-off.

``minebl run`` polls a Supervisor. A node that exits (crash, SIGKILL, OOM) is started again after
``RestartPolicy.delay``: ``initial_s`` for the first restart, doubled for each further exit that
follows a start by less than ``stable_s`` (a node that crashes at once does not spin the CPU), up to
``max_s``; a node that ran ``stable_s`` or longer counts as healthy again and is restarted after
``after_stable_s`` (at once by default: a first crash costs no wait, a crash loop is still slowed).
Restarts are events (``Supervisor.events``) and logged one line each. After a node
exits abnormally, and at start, the shared-memory segments of dead DDS participants are removed
(:mod:`minebl_ros.ros.shm`): a killed process leaves them, up to 32 MB each, in tmpfs.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial

from minebl_ros.core.errors import MineblError
from minebl_ros.launch.pipeline import Pipeline
from minebl_ros.ros.shm import Cleanup, remove_stale_segments


class SupervisorError(MineblError, ValueError):
    """A restart policy whose values make no sense (negative, or max below initial)."""


@dataclass(frozen=True)
class RestartPolicy:
    """Back-off between restarts of a node that keeps dying."""

    initial_s: float = 0.05
    factor: float = 2.0
    max_s: float = 10.0
    stable_s: float = 10.0
    after_stable_s: float = 0.0

    def __post_init__(self) -> None:
        if not (
            self.initial_s >= 0
            and self.factor >= 1
            and self.max_s >= self.initial_s
            and self.stable_s >= 0
            and 0 <= self.after_stable_s <= self.max_s
        ):
            raise SupervisorError(
                f"restart policy initial_s={self.initial_s}, factor={self.factor}, max_s={self.max_s}, "
                f"stable_s={self.stable_s}, after_stable_s={self.after_stable_s}: need initial_s >= 0, factor >= 1, "
                "max_s >= initial_s, stable_s >= 0, 0 <= after_stable_s <= max_s"
            )

    def delay(self, quick_failures: int) -> float:
        """Wait before the next start after this many consecutive quick exits (0: the first one)."""
        return min(self.max_s, self.initial_s * self.factor ** max(0, quick_failures))


@dataclass(frozen=True)
class RestartEvent:
    """A node that exited (code) at ``exited`` (monotonic s) and was started again at ``restarted``."""

    node: str
    code: int
    exited: float
    restarted: float
    attempt: int


@dataclass
class _NodeState:
    started: float
    quick_failures: int = 0
    restart_due: float | None = None
    exit_code: int | None = None
    exited: float = 0.0


@dataclass
class Supervisor:
    """Starts a Pipeline and restarts its nodes; call ``poll()`` often (every 50-100 ms)."""

    pipeline: Pipeline
    policy: RestartPolicy = field(default_factory=RestartPolicy)
    log: Callable[[str], None] = print
    clock: Callable[[], float] = time.monotonic
    events: list[RestartEvent] = field(default_factory=list)
    clean_shm: Callable[[], Cleanup] | None = partial(remove_stale_segments, min_age_s=2.0)
    shm_retry_s: tuple[float, ...] = (0.0, 6.0, 30.0)
    """When to look for stale segments after an abnormal exit: the other participants keep a dead
    one's segments locked until its discovery lease (4 s in params/fastdds_localhost.xml) runs out."""
    _state: dict[str, _NodeState] = field(default_factory=dict)
    _shm_due: list[float] = field(default_factory=list)

    def _clean_shm(self) -> None:
        if self.clean_shm is None:
            return
        got = self.clean_shm()
        if got.segments:
            self.log(f"minebl run: removed {got.segments} stale DDS shared-memory segments ({got.bytes / 1e6:.1f} MB)")

    def start(self) -> None:
        self._clean_shm()
        self.pipeline.start()
        now = self.clock()
        self._state = {n: _NodeState(started=now) for n in self.pipeline.procs}

    def pids(self) -> dict[str, int]:
        """Process id of each running node."""
        return {n: p.pid for n, p in self.pipeline.procs.items() if p.poll() is None}

    def restarts(self, node: str) -> int:
        return sum(1 for e in self.events if e.node == node)

    def poll(self) -> list[RestartEvent]:
        """Notice exited nodes, schedule their restart, start those that are due; returns new restarts."""
        now = self.clock()
        new = []
        for node, proc in list(self.pipeline.procs.items()):
            st = self._state[node]
            if st.restart_due is None:
                code = proc.poll()
                if code is None:
                    continue
                ran = now - st.started
                st.quick_failures = st.quick_failures + 1 if ran < self.policy.stable_s else 0
                wait = self.policy.delay(st.quick_failures - 1) if st.quick_failures else self.policy.after_stable_s
                st.restart_due, st.exit_code, st.exited = now + wait, code, now
                self.log(f"minebl run: {node} exited with code {code} after {ran:.1f} s; restarting in {wait:.2f} s")
                if code != 0 and self.clean_shm is not None:
                    self._shm_due += [now + d for d in self.shm_retry_s]
            if now >= st.restart_due:
                self.pipeline.restart(node)
                ev = RestartEvent(node, int(st.exit_code or 0), st.exited, self.clock(), self.restarts(node) + 1)
                self.events.append(ev)
                new.append(ev)
                st.started, st.restart_due = ev.restarted, None
        if self._shm_due and min(self._shm_due) <= now:
            self._shm_due = [t for t in self._shm_due if t > now]
            self._clean_shm()
        self.pipeline.maintain()
        return new

    def stop(self, timeout: float = 15.0) -> dict[str, int]:
        return self.pipeline.stop(timeout)
