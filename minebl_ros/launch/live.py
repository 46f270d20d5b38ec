"""Run the node processes over DDS against this process: collect their poses (``run_live``: demo,
bench, e2e) or play a bag into them and record their outputs (``replay_and_record``: ``minebl eval``).

Both start the player's (or collector's) endpoints before the nodes, and wait until every node
answers a service call before the first frame, so no best-effort frame meets a reader still matching.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from minebl_ros.core.errors import MineblError
from minebl_ros.launch.pipeline import Pipeline
from minebl_ros.ros.collector import PoseCollector
from minebl_ros.ros.player import BagPlayer
from minebl_ros.ros.recorder import BagRecorder


class LiveRunError(MineblError, RuntimeError):
    """A node process died during the run."""


@dataclass(frozen=True, eq=False)
class LiveRun:
    """What a live run produced: paired errors, counts, latency and the nodes' exit codes."""

    errors: np.ndarray
    yaw_errors: np.ndarray
    nees: np.ndarray
    poses: int
    frames: int
    latencies: np.ndarray
    exit_codes: dict[str, int]
    duration: float
    pipeline_latencies: np.ndarray
    """From the colour image's publication to the pose's arrival (s): the pipeline's own latency."""
    camera_latencies: np.ndarray
    """From the colour image's stamp to its publication (s): what producing the frame cost (rendering)."""


QUIET_S = 0.5
"""After a bag has been played, outputs still in flight are awaited until none arrives for this long."""


def run_live(
    pipe: Pipeline,
    duration: float,
    domain_id: int | None = None,
    stop_when: Callable[[PoseCollector], bool] | None = None,
    player_factory: Callable[[Context], BagPlayer] | None = None,
) -> LiveRun:
    """Start the pipeline, spin a collector for up to duration seconds (or until stop_when), stop.

    With a player_factory, the bag it plays stands in for the camera: it starts once the
    pipeline subscribes to its camera topics, and the run ends when it is played out and the
    pipeline's outputs have gone quiet.
    """
    ctx = Context()
    rclpy.init(args=[], context=ctx, domain_id=domain_id)
    executor = SingleThreadedExecutor(context=ctx)
    collector = PoseCollector(context=ctx)
    executor.add_node(collector)
    player = None
    t0 = time.monotonic()
    try:
        if player_factory is not None:
            # Created before the nodes start, so their camera readers find the player's writers in
            # the first discovery exchange instead of racing the first best-effort frame.
            player = player_factory(ctx)
            executor.add_node(player)
        pipe.start()
        if player is not None:
            while not player.subscribed() and time.monotonic() - t0 < duration:
                _spin_checked(executor, pipe)
            wait_nodes_answer(collector, list(pipe.nodes), lambda: _spin_checked(executor, pipe))
            player.start()
        while time.monotonic() - t0 < duration and not (stop_when and stop_when(collector)):
            _spin_checked(executor, pipe)
            if player is not None and player.done.is_set() and time.monotonic() - collector.last_message > QUIET_S:
                break
    finally:
        codes = stop_run(pipe, executor, ctx, collector, player)
    err, yaw, nees = collector.errors()
    pipeline, camera = collector.pipeline_latencies()
    if player is not None and not player.done.is_set():
        raise LiveRunError(f"the bag was not played out within {duration:.0f} s")
    return LiveRun(
        errors=err,
        yaw_errors=yaw,
        nees=nees,
        poses=len(collector.estimates),
        frames=len(collector.truths),
        latencies=np.array(collector.latencies),
        exit_codes=codes,
        duration=time.monotonic() - t0,
        pipeline_latencies=pipeline,
        camera_latencies=camera,
    )


def ros_context() -> tuple[Context, SingleThreadedExecutor]:
    """A context of this process's own (rclpy's signal handlers off: the caller handles Ctrl-C) and
    an executor on it, for a CLI that spins a player, recorder or listener."""
    from rclpy.signals import SignalHandlerOptions

    ctx = Context()
    rclpy.init(args=[], context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    return ctx, SingleThreadedExecutor(context=ctx)


def close_context(ctx: Context, executor: SingleThreadedExecutor, nodes: Iterable[Node | None]) -> None:
    """Destroy the nodes, the executor and the context of ``ros_context``."""
    for n in nodes:
        if n is not None:
            executor.remove_node(n)
            n.destroy_node()
    executor.shutdown()
    rclpy.try_shutdown(context=ctx)


def spin_until(executor: SingleThreadedExecutor, done: Callable[[], bool], duration: float | None) -> None:
    """Spin until ``done()`` or, when given, ``duration`` seconds have passed."""
    deadline = time.monotonic() + duration if duration else None
    while not done() and (deadline is None or time.monotonic() < deadline):
        executor.spin_once(timeout_sec=0.1)


def _spin_checked(executor: SingleThreadedExecutor, pipe: Pipeline) -> None:
    executor.spin_once(timeout_sec=0.1)
    dead = pipe.dead()
    if dead:
        raise LiveRunError(f"node exited early: {dead} (logs in {pipe.log_dir})")


def stop_run(pipe: Pipeline, executor: SingleThreadedExecutor, ctx: Context, *nodes: Node | None) -> dict[str, int]:
    """Stop the node processes, then this process's nodes and context; returns the exit codes."""
    codes = pipe.stop()
    for node in nodes:
        if node is not None:
            executor.remove_node(node)
            node.destroy_node()
    executor.shutdown()
    rclpy.try_shutdown(context=ctx)
    return codes


def wait_nodes_answer(
    node: Node, names: list[str], spin: Callable[[], None], retry_s: float = 0.5, timeout: float = 120.0
) -> None:
    """Until every node has answered a get_parameters request from this process (LiveRunError naming
    the silent ones after ``timeout``).

    A reply proves the node spins and has matched our request writer, which discovery announced
    after the player's camera writers on the same ordered channel: so its camera readers know the
    player's writers, and the first (best-effort) frame is not dropped by a reader still matching.
    """
    from rcl_interfaces.srv import GetParameters

    pending = {}
    for name in names:
        pending[name] = [node.create_client(GetParameters, f"/{name}/get_parameters"), None, 0.0]
    deadline = time.monotonic() + timeout
    try:
        while pending:
            if time.monotonic() > deadline:
                raise LiveRunError(f"no answer to a service call within {timeout:.0f} s from {sorted(pending)}")
            for name, entry in list(pending.items()):
                client, future, sent = entry
                if future is not None and future.done():
                    node.destroy_client(client)
                    del pending[name]
                elif client.service_is_ready() and (future is None or time.monotonic() - sent > retry_s):
                    entry[1] = client.call_async(GetParameters.Request(names=["use_sim_time"]))
                    entry[2] = time.monotonic()
            if pending:
                spin()
    finally:
        for client, _, _ in pending.values():
            node.destroy_client(client)


class ReplayError(MineblError, RuntimeError):
    """A node process died, or the bag was not played out in time."""


def replay_and_record(
    pipe: Pipeline,
    player_factory: Callable[[Context], BagPlayer],
    out: Path,
    topics: Iterable[str],
    timeout: float,
    domain_id: int | None = None,
    quiet_s: float = 0.5,
) -> tuple[BagPlayer, BagRecorder, dict[str, int]]:
    """Start the node processes, play the bag into them and record their outputs to ``out``.

    Playback starts once the pipeline subscribes to the camera topics and the recorder has found
    every output topic's publisher; the run ends when the bag is played out and no output has
    arrived for ``quiet_s``. Returns the player, the (closed) recorder and the nodes' exit codes.
    """
    topics = list(topics)
    ctx = Context()
    rclpy.init(args=[], context=ctx, domain_id=domain_id)
    executor = SingleThreadedExecutor(context=ctx)
    recorder = player = None
    t0 = time.monotonic()
    try:
        recorder = BagRecorder(out, topics=topics, context=ctx)
        executor.add_node(recorder)
        # The player's publishers exist before the nodes start, so each node's camera readers find
        # them in the first discovery exchange rather than racing the first (best-effort) frame.
        player = player_factory(ctx)
        executor.add_node(player)
        pipe.start()

        def spin() -> None:
            executor.spin_once(timeout_sec=0.05)
            dead = pipe.dead()
            if dead:
                raise ReplayError(f"node exited early: {dead} (logs in {pipe.log_dir})")
            if time.monotonic() - t0 > timeout:
                raise ReplayError(f"the bag was not played out within {timeout:.0f} s (logs in {pipe.log_dir})")

        while not (player.subscribed() and recorder.matched(topics)):
            spin()
        wait_nodes_answer(recorder, [n for n in pipe.nodes], spin)
        player.start()
        while not (player.done.is_set() and time.monotonic() - max(recorder.last_message, _done_at(player)) > quiet_s):
            spin()
    finally:
        codes = stop_run(pipe, executor, ctx, recorder, player)
    return player, recorder, codes


def _done_at(player: BagPlayer) -> float:
    if not hasattr(player, "_done_at"):
        player._done_at = time.monotonic()
    return player._done_at
