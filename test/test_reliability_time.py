"""Time faults at the lateness gate: one outlier never moves the baseline, loops and jumps re-baseline.

Property tests (hypothesis) over stamp sequences with glitches, loops and jumps: the glitch itself is
refused, and every valid frame after a disturbance is let through within a bounded number of frames.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from minebl_ros.ros.inputs import InputError, LagGate

S = 1_000_000_000
MAX_AGE = 0.5


def run(gate: LagGate, frames: list[tuple[int, int]]) -> list[bool | str]:
    """True for each frame let through, else the fault key of its refusal."""
    out: list[bool | str] = []
    for stamp, now in frames:
        try:
            gate.check(stamp, now)
            out.append(True)
        except InputError as exc:
            out.append(exc.fault)
    return out


def stream(n: int, period_ns: int, lag_ns: int, t0: int = 1000 * S, jitter: list[int] | None = None):
    """n frames stamped every period with receive times lag later (plus jitter)."""
    j = jitter or [0] * n
    return [(t0 + k * period_ns, t0 + k * period_ns + lag_ns + j[k % len(j)]) for k in range(n)]


def test_one_future_frame_is_refused_and_the_next_frame_passes() -> None:
    gate = LagGate(MAX_AGE)
    frames = stream(20, S // 10, 30_000_000)
    stamp, now = frames[10]
    frames[10] = (stamp + 3600 * S, now)  # one frame stamped an hour ahead
    got = run(gate, frames)
    assert got[10] == "future_stamp"
    assert all(g is True for k, g in enumerate(got) if k != 10), got


def test_the_old_gate_defect_one_negative_lag_does_not_refuse_the_next_89() -> None:
    gate = LagGate(MAX_AGE)
    frames = stream(120, S // 30, 40_000_000)
    frames[5] = (frames[5][0], frames[5][0] - 2 * S)  # received "before" it was stamped
    got = run(gate, frames)
    assert got[5] == "future_stamp" and got.count(True) == 119


def test_a_late_frame_is_stale_and_a_burst_of_held_up_frames_is_refused_whole() -> None:
    gate = LagGate(MAX_AGE)
    frames = stream(30, S // 30, 20_000_000)
    # frames 10..19 held up 2 s, then delivered at once (a stalled node)
    t_release = frames[19][0] + 2 * S
    for k in range(10, 20):
        frames[k] = (frames[k][0], t_release + k * 1000)
    after = stream(10, S // 30, 20_000_000, t0=t_release + S // 30)  # captured after the stall
    frames[20:] = after
    got = run(gate, frames)
    assert all(g == "stale_input" for g in got[10:20]), got
    assert all(g is True for g in got[:10] + got[20:]), got


def test_a_bag_loop_with_a_wall_clock_costs_one_frame() -> None:
    gate = LagGate(MAX_AGE)
    lap = stream(50, S // 10, 7 * 86400 * S)  # recorded stamps, a week old
    second = [(s, n + 5 * S + 100_000) for s, n in lap]  # the same stamps again, 5 s later
    got = run(gate, lap + second)
    assert got[:50] == [True] * 50
    assert got[50] == "stale_input" and got[51:] == [True] * 49
    assert gate.resets == 1


def test_a_loop_under_a_replayed_clock_passes_at_once() -> None:
    gate = LagGate(MAX_AGE)
    lap = stream(20, S // 10, 10_000_000)
    assert run(gate, lap + lap) == [True] * 40
    assert gate.resets == 1


@pytest.mark.parametrize("jump_s", [10.0, 3600.0, -3600.0])
def test_a_lasting_clock_jump_is_adopted_after_the_confirmation(jump_s: float) -> None:
    gate = LagGate(MAX_AGE)
    frames = stream(40, S // 30, 30_000_000)
    shifted = [(s + int(jump_s * S), n) for s, n in stream(40, S // 30, 30_000_000, t0=frames[-1][0] + S // 30)]
    got = run(gate, frames + shifted)
    assert got[:40] == [True] * 40
    first = next(k for k in range(40, 80) if got[k] is True)
    assert all(g is True for g in got[first:]), got
    # ahead: 3 frames agree; behind (later stamps than the clock expects): 0.5 s of frames at 30 Hz
    assert first - 40 <= (2 if jump_s > 0 else math.ceil(MAX_AGE * 30) + 1)


def test_frames_sooner_than_the_first_ones_are_used() -> None:
    gate = LagGate(MAX_AGE)
    slow = [(k * S // 10, k * S // 10 + 2 * S - k * S // 5) for k in range(6)]  # a warming-up pipeline
    fast = [(s, s + 30_000_000) for s, _ in stream(20, S // 10, 0, t0=6 * S // 10)]
    assert run(gate, slow + fast) == [True] * 26


def test_start_up_frames_slower_than_the_rest_do_not_refuse_the_rest() -> None:
    gate = LagGate(MAX_AGE)
    frames = [(k * S // 10, k * S // 10 + (3 * S if k == 0 else 20_000_000)) for k in range(10)]
    assert run(gate, frames) == [True] * 10


@st.composite
def disturbed(draw):
    """A 10-30 Hz stream with jitter, and one disturbance at frame d of a drawn kind."""
    rate = draw(st.integers(10, 30))
    period = S // rate
    lag = draw(st.integers(0, 10**6)) * 1000
    n = 60
    jitter = draw(st.lists(st.integers(0, 50_000_000), min_size=1, max_size=8))
    frames = stream(n, period, lag, jitter=jitter)
    d = draw(st.integers(4, 30))
    kind = draw(st.sampled_from(["glitch", "glitches", "loop", "loop_clock", "jump", "pause", "clock_step"]))
    bad: set[int] = set()
    amount = draw(st.integers(60, 100_000)) * S // 10  # beyond LagGate.future_ns (5 s at max_age 0.5 s)
    if kind == "glitch":  # one frame stamped far off, either way
        sign = draw(st.sampled_from([-1, 1]))
        frames[d] = (frames[d][0] + sign * amount, frames[d][1])
        bad = {d}
    elif kind == "glitches":  # two isolated future frames
        frames[d] = (frames[d][0] + amount, frames[d][1])
        frames[d + 3] = (frames[d + 3][0] + amount, frames[d + 3][1])
        bad = {d, d + 3}
    elif kind == "loop":  # stamps start again from the first frame's, the clock goes on
        frames = frames[:d] + [(frames[k - d][0], frames[k][1]) for k in range(d, n)]
    elif kind == "loop_clock":  # stamps and clock start again (a bag with /clock)
        frames = frames[:d] + frames[: n - d]
    elif kind == "jump":  # stamps skip ahead, the clock does not
        frames = frames[:d] + [(s + amount, t) for s, t in frames[d:]]
    elif kind == "pause":  # nothing for a while, then the stream goes on with the same lag
        frames = frames[:d] + [(s + amount, t + amount) for s, t in frames[d:]]
    else:  # the receiving clock steps ahead
        frames = frames[:d] + [(s, t + amount) for s, t in frames[d:]]
    return rate, frames, d, kind, bad


@settings(max_examples=300, deadline=None)
@given(disturbed())
def test_every_valid_frame_after_a_disturbance_passes_within_a_bound(case) -> None:
    rate, frames, d, kind, bad = case
    got = run(LagGate(MAX_AGE), frames)
    assert all(g is True for g in got[:d]), (kind, got)
    for k in bad:
        assert got[k] in ("future_stamp", "stale_input"), (kind, k, got)
    # bound: the confirmation (3 frames), or max_age of receive time for a longer lag
    bound = max(3, math.ceil(MAX_AGE * rate) + 2)
    late = [k for k, g in enumerate(got) if g is not True and k not in bad and k >= d + bound]
    assert not late, (kind, rate, d, late, got)
    if kind in ("glitch", "glitches", "pause", "loop_clock"):
        assert all(g is True for k, g in enumerate(got) if k not in bad), (kind, got)
