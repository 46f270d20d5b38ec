"""NodeHealth: per-fault throttled logging, levels OK/WARN/ERROR/STALE, rates and values in the status."""

from __future__ import annotations

from minebl_ros.ros import diagnostics as diag


class Log:
    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def warning(self, m: str) -> None:
        self.lines.append(("warn", m))

    def error(self, m: str) -> None:
        self.lines.append(("error", m))


def make():
    now = [0.0]
    log = Log()
    h = diag.NodeHealth("n: x", log, ("in",), stale_after_s=0.5, throttle_s=5.0, fault_hold_s=2.0, clock=lambda: now[0])
    return h, log, now


def test_stale_until_input_and_after_it_stops() -> None:
    h, _, now = make()
    assert h.level() == (diag.STALE, "no input yet")
    for k in range(10):
        now[0] = k * 0.033
        h.input("in")
        h.output("out")
    assert h.level() == (diag.OK, "ok")
    st = h.status()
    values = {v.key: v.value for v in st.values}
    assert float(values["in in (Hz)"]) > 29 and float(values["out out (Hz)"]) > 29
    now[0] += 0.6
    level, msg = h.level()
    assert level == diag.STALE and "no input for 0.6 s" in msg


def test_faults_throttled_per_key_and_shown_while_recent() -> None:
    h, log, now = make()
    h.input("in")
    assert h.fault("encoding", "colour encoding 'yuv422' is not accepted")
    assert not h.fault("encoding", "colour encoding 'yuv422' is not accepted")  # throttled
    assert h.fault("no_depth", "depth has no valid reading", diag.ERROR)  # another fault is not hidden
    assert [lvl for lvl, _ in log.lines] == ["warn", "error"]
    assert "[encoding, 1 so far]" in log.lines[0][1]
    assert h.level() == (diag.ERROR, "depth has no valid reading")
    values = {v.key: v.value for v in h.status().values}
    assert values["fault encoding"] == "2" and values["fault no_depth"] == "1"
    now[0] = 0.3
    h.input("in")
    h.output("out")
    now[0] = 2.4  # faults older than fault_hold_s no longer colour the status
    h.input("in")
    assert h.level() == (diag.OK, "ok")
    now[0] = 6.0
    h.input("in")
    assert h.fault("encoding", "again")  # throttle window over
    assert len(log.lines) == 3


def test_reason_without_fault_warns_until_next_output() -> None:
    h, _, now = make()
    h.input("in")
    h.no_output("too few anchors: 3 of 4")
    assert h.level() == (diag.WARN, "too few anchors: 3 of 4")
    h.output("out")
    assert h.level() == (diag.OK, "ok")


def test_faults_of_both_severities_log_through_a_real_rclpy_logger() -> None:
    """rclpy refuses a call site whose severity changes; a warning then an error must both log."""
    from rclpy.logging import get_logger

    from minebl_ros.ros.diagnostics import ERROR, WARN, NodeHealth

    health = NodeHealth("severity_probe", get_logger("severity_probe"), ("a",), throttle_s=0.0)
    assert health.fault("one", "first", WARN)
    assert health.fault("two", "second", ERROR)
    assert health.fault("one", "third", WARN)
    assert len(health.logged) == 3
