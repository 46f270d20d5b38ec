"""Process entry point shared by the nodes: init, spin, clean shutdown on SIGINT or external shutdown."""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Callable, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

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


def spin_node(factory: Callable[[], Node], args: Sequence[str] | None = None) -> int:
    """Create the node after rclpy.init, spin it, and shut down without a traceback."""
    die_with_supervisor()
    rclpy.init(args=list(args) if args is not None else sys.argv)
    node = None
    code = 0
    try:
        node = factory()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # SIGINT shuts the context down from the signal handler; a message being taken at that
        # instant fails inside rclpy (ros/joint_state_publisher#117). Only then is it a clean exit.
        if rclpy.ok():
            raise
    except ValueError as exc:
        # A parameter file that fails validation at start-up: say why, exit non-zero.
        print(f"error: {exc}", file=sys.stderr)
        code = 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code
