"""Process entry point shared by the nodes: init, spin, clean shutdown on SIGINT or external shutdown.

A node that cannot start (``MineblError`` from its construction: parameter values it refuses, a
device or file it cannot open) exits 2 with one line naming the fault, so a supervisor's log says
why; anything raised while spinning is a fault of the node and keeps its traceback.
"""

from __future__ import annotations

import os
import queue
import signal
import sys
import threading
from collections.abc import Callable, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from minebl_ros.core.errors import MineblError

LAST_POSE_TOPIC = "minebl/pose/latest"
"""The pose solver's latest pose, latched (transient local, depth 1): what a restarted node resumes from."""

SUPERVISOR_PID_ENV = "MINEBL_SUPERVISOR_PID"
"""Set by Pipeline for its node processes: the pid of the process that started them."""


def die_with_supervisor() -> None:
    """Ask Linux for SIGTERM when the process that started us dies, so no node outlives `minebl run`.

    Only when MINEBL_SUPERVISOR_PID names the parent; exits at once if that parent is already gone.
    """
    pid = os.environ.get(SUPERVISOR_PID_ENV)
    if not pid or not sys.platform.startswith("linux"):
        return
    import ctypes

    pr_set_pdeathsig = 1
    try:
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):
        return
    if os.getppid() != int(pid):
        sys.exit(0)


class BackgroundPublisher:
    """Runs slow message building (a 10,000-anchor map and its markers) off the executor, in order.

    One daemon thread takes jobs in the order given; ``submit`` returns at once, so a parameter call
    that changes the map returns before its messages are built. ``idle()`` is True when nothing waits.
    """

    def __init__(self, name: str = "minebl_background") -> None:
        self._jobs: queue.Queue[Callable[[], None] | None] = queue.Queue()
        self._busy = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            try:
                job()
            except Exception as exc:  # noqa: BLE001 - a node being destroyed under a publish; say so, go on
                print(f"background publishing failed: {exc}", file=sys.stderr)
            finally:
                if self._jobs.empty():
                    self._busy.clear()

    def submit(self, job: Callable[[], None]) -> None:
        self._busy.set()
        self._jobs.put(job)

    def idle(self) -> bool:
        return not self._busy.is_set()

    def stop(self, timeout: float = 5.0) -> None:
        self._jobs.put(None)
        self._thread.join(timeout)


_placeholder: Node | None = None


def hold_participant(args: Sequence[str]) -> None:
    """rclpy.init with the node's arguments and a hidden placeholder node: the DDS participant exists
    (and is discovered by the others) before the real node is created in it (minebl_ros.launch.warm's spares)."""
    global _placeholder
    rclpy.init(args=list(args))
    _placeholder = Node(
        f"_minebl_spare_{os.getpid()}",
        start_parameter_services=False,
        enable_rosout=False,
        parameter_overrides=[],
        automatically_declare_parameters_from_overrides=False,
    )


def release_participant(shutdown: bool = False) -> None:
    """Destroy the placeholder (the real node now holds the participant), or shut rclpy down with it."""
    global _placeholder
    if _placeholder is not None:
        _placeholder.destroy_node()
        _placeholder = None
    if shutdown:
        rclpy.try_shutdown()


SHUTDOWN_RACE_S = 1.0
"""How long after a failed take the context may still report the SIGINT that caused it."""


def spin_node(factory: Callable[[], Node], args: Sequence[str] | None = None) -> int:
    """Create the node after rclpy.init, spin it, and shut down cleanly; returns the exit code (0, or
    2 with one line on stderr when the node cannot start: a MineblError from its construction).

    In a warm spare rclpy is initialised already (hold_participant): the node joins that participant.
    """
    die_with_supervisor()
    if _placeholder is None:
        rclpy.init(args=list(args) if args is not None else sys.argv)
    node = None
    shut_down = threading.Event()
    try:
        try:
            node = factory()
        except MineblError as exc:
            print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
            return 2
        node.context.on_shutdown(shut_down.set)
        release_participant()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # SIGINT shuts the context down from rclpy's signal-handling thread; a message being taken at
        # that instant fails inside rclpy (ros/joint_state_publisher#117), sometimes just before the
        # context reports the shutdown. Only a shutdown within a second of the failure is a clean exit.
        if not shut_down.wait(SHUTDOWN_RACE_S):
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
