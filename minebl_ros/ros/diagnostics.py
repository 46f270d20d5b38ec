"""Small helpers for publishing diagnostic_msgs/DiagnosticArray from the nodes."""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from std_msgs.msg import Header

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR
STALE = DiagnosticStatus.STALE


class RateMeter:
    """Events per second over a sliding window of wall-clock time."""

    def __init__(self, window_s: float = 5.0) -> None:
        self.window = window_s
        self._t: deque[float] = deque()

    def tick(self, now: float | None = None) -> None:
        self._t.append(time.monotonic() if now is None else now)

    def rate(self, now: float | None = None) -> float:
        now = time.monotonic() if now is None else now
        while self._t and now - self._t[0] > self.window:
            self._t.popleft()
        if len(self._t) < 2:
            return 0.0
        return (len(self._t) - 1) / max(self._t[-1] - self._t[0], 1e-9)


def status(name: str, level: bytes, message: str, hardware_id: str = "", **values: object) -> DiagnosticStatus:
    return DiagnosticStatus(
        level=level,
        name=name,
        message=message,
        hardware_id=hardware_id,
        values=[KeyValue(key=k, value=f"{v:.4g}" if isinstance(v, float) else str(v)) for k, v in values.items()],
    )


def array(stamp, *statuses: DiagnosticStatus) -> DiagnosticArray:
    return DiagnosticArray(header=Header(stamp=stamp), status=list(statuses))


LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}


@dataclass
class Fault:
    """One kind of fault a node has seen: how often, when last (monotonic s), the last message."""

    key: str
    message: str
    level: bytes
    count: int = 0
    last: float = 0.0
    logged: float = -1e18


class NodeHealth:
    """What a node's /diagnostics status says: input and output rates, processing time, faults, state.

    ``fault(key, message)`` logs the message (at most once per ``throttle_s`` per fault key, so
    one fault does not hide another) and makes the status WARN (or ERROR) for ``fault_hold_s``;
    ``no_output(reason)`` records why the last input produced nothing (shown while it holds);
    the status is STALE while no input has arrived for ``stale_after_s``. ``status()`` builds the
    DiagnosticStatus; ``logged`` keeps the messages that went to the log (tests read it).
    """

    def __init__(
        self,
        name: str,
        logger,
        inputs: tuple[str, ...],
        stale_after_s: float = 0.5,
        throttle_s: float = 5.0,
        fault_hold_s: float = 2.0,
        clock=time.monotonic,
        hardware_id: str = "",
    ) -> None:
        self.name = name
        self.hardware_id = hardware_id or name.split(":", 1)[0].strip()
        """diagnostic_msgs hardware_id: the camera serial where the node knows it, else the node name."""
        self._logger = logger
        self._clock = clock
        self.stale_after_s = stale_after_s
        self.throttle_s = throttle_s
        self.fault_hold_s = fault_hold_s
        self.inputs = {k: RateMeter() for k in inputs}
        self.outputs: dict[str, RateMeter] = {}
        self.faults: dict[str, Fault] = {}
        self.logged: deque[str] = deque(maxlen=200)
        self.values: dict[str, object] = {}
        self.reason = ""
        self._reason_t = 0.0
        self._proc: deque[float] = deque(maxlen=300)
        self._last_input: float | None = None

    def input(self, topic: str) -> None:
        now = self._clock()
        self.inputs.setdefault(topic, RateMeter()).tick(now)
        self._last_input = now

    def output(self, topic: str) -> None:
        self.outputs.setdefault(topic, RateMeter()).tick(self._clock())
        self.reason = ""

    def processing(self, seconds: float) -> None:
        self._proc.append(seconds)

    def fault(self, key: str, message: str, level: bytes = WARN) -> bool:
        """Record a fault; log it unless the same fault key was logged within throttle_s. True if logged."""
        now = self._clock()
        f = self.faults.get(key)
        if f is None:
            f = self.faults[key] = Fault(key, message, level)
        f.message, f.level, f.count, f.last = message, level, f.count + 1, now
        self.no_output(message)
        if now - f.logged < self.throttle_s:
            return False
        f.logged = now
        text = f"{message} [{key}, {f.count} so far]"
        # One call site per severity: rclpy refuses a call site whose severity changes
        # ("Logger severity cannot be changed between calls"), which killed a node.
        if level == ERROR:
            self._logger.error(text)
        else:
            self._logger.warning(text)
        self.logged.append(text)
        return True

    def no_output(self, reason: str) -> None:
        """Why the latest input produced no output (shown in the status message while it holds)."""
        self.reason, self._reason_t = reason, self._clock()

    def input_age(self) -> float | None:
        return None if self._last_input is None else self._clock() - self._last_input

    def level(self) -> tuple[bytes, str]:
        now = self._clock()
        age = self.input_age()
        if age is None:
            return STALE, "no input yet"
        if age > self.stale_after_s:
            return STALE, f"stale: no input for {age:.1f} s"
        recent = [f for f in self.faults.values() if now - f.last <= self.fault_hold_s]
        if recent:
            worst = max(recent, key=lambda f: (f.level, f.last))
            return worst.level, worst.message
        if self.reason and now - self._reason_t <= self.fault_hold_s:
            return WARN, self.reason
        return OK, "ok"

    def status(self, hardware_id: str = "") -> DiagnosticStatus:
        """The DiagnosticStatus now; hardware_id defaults to the health's own (the node name)."""
        now = self._clock()
        level, message = self.level()
        values: dict[str, object] = {}
        for k, m in self.inputs.items():
            values[f"in {k} (Hz)"] = m.rate(now)
        for k, m in self.outputs.items():
            values[f"out {k} (Hz)"] = m.rate(now)
        if self._proc:
            p = sorted(self._proc)
            values["processing median (ms)"] = 1000.0 * p[len(p) // 2]
            values["processing max (ms)"] = 1000.0 * p[-1]
        age = self.input_age()
        values["input age (s)"] = float("nan") if age is None else age
        values.update(self.values)
        for f in self.faults.values():
            values[f"fault {f.key}"] = f.count
        return status(self.name, level, message, hardware_id or self.hardware_id, **values)
