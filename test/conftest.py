"""Shared fixtures: ROS domain ids leased per run, an rclpy Context per test (in-process node tests)
and bounded spinning.

Domain ids (``minebl_ros.ros.domains``): the session leases one id for its in-process nodes (held
until pytest exits) and every multi-process test leases a fresh one of its own (fixture
``domain_id``), so neither two sessions on one machine nor a test's node processes and another
test's leftovers ever share a domain. ``MINEBL_TEST_DOMAIN_ID=N`` (what ``make test
ROS_DOMAIN_ID=N`` sets) pins the session's id, and the session stops with an error if another run
holds it; without it the id is leased automatically, whatever ROS_DOMAIN_ID the shell exports (CI
jobs and developers share shells' defaults; a lease cannot collide).
"""

from __future__ import annotations

import gc
import os
import time
from collections.abc import Callable, Iterator

import pytest

from minebl_ros.launch.pipeline import apply_local_dds_defaults
from minebl_ros.ros import domains

apply_local_dds_defaults(os.environ)


SESSION_DOMAIN: domains.DomainLease | None = None
"""The session's lease: taken in pytest_configure (before any test module starts rclpy), held until
the session's process exits."""


def pytest_configure(config) -> None:
    global SESSION_DOMAIN
    if SESSION_DOMAIN is not None:
        return
    pinned = os.environ.get("MINEBL_TEST_DOMAIN_ID", "auto").strip() or "auto"
    try:
        SESSION_DOMAIN = domains.lease(None if pinned == "auto" else int(pinned))
    except (domains.DomainError, ValueError) as e:
        raise pytest.UsageError(f"MINEBL_TEST_DOMAIN_ID={pinned}: {e}") from None
    os.environ["ROS_DOMAIN_ID"] = str(SESSION_DOMAIN.id)


# Every Python process the tests start dumps its stacks on a fatal signal (a hung node gets SIGABRT
# at its shutdown deadline: see minebl_ros.launch.pipeline.Pipeline.stop).
os.environ.setdefault("PYTHONFAULTHANDLER", "1")


def lease_domain() -> domains.DomainLease:
    """A domain id of its own for a multi-process run (release it when the processes have exited)."""
    return domains.lease(exclude=[SESSION_DOMAIN.id] if SESSION_DOMAIN else [])


@pytest.fixture
def domain_id() -> Iterator[int]:
    """A fresh leased ROS domain id for this test's node processes, released after the test."""
    with lease_domain() as got:
        yield got.id


# `make test` sets this: there a missing rclpy or minebl_msgs is a failure, not a skip.
REQUIRE_ROS = os.environ.get("MINEBL_REQUIRE_ROS") == "1"


ROS_TESTS = ["test_ros_*.py", "test_nodes_*.py", "test_e2e_*.py"]


def _ros_available() -> bool:
    try:
        import rclpy  # noqa: F401

        import minebl_msgs.msg  # noqa: F401
    except ImportError:
        return False
    return True


def pytest_report_header(config) -> str:
    return f"ROS_DOMAIN_ID {SESSION_DOMAIN.id} (leased: {SESSION_DOMAIN.path}); multi-process tests lease their own"


# Without a ROS environment the pure-algorithm tests still run with plain pytest.
collect_ignore_glob = [] if REQUIRE_ROS or _ros_available() else ROS_TESTS


@pytest.fixture
def ros() -> Iterator[RosHarness]:
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    ctx = Context()
    rclpy.init(context=ctx)
    harness = RosHarness(ctx, SingleThreadedExecutor(context=ctx))
    try:
        yield harness
    finally:
        for n in harness.nodes:
            harness.executor.remove_node(n)
            n.destroy_node()
        harness.executor.shutdown()
        rclpy.try_shutdown(context=ctx)
        # rclpy defers destroying a node's handle while anything still refers to it, and until then the
        # node stays in the ROS graph (a later test then sees several nodes of one name): drop the
        # harness's references and collect the cycles now, so each test starts from an empty graph.
        harness.nodes.clear()
        del harness
        gc.collect()


class RosHarness:
    """Nodes of one test on one executor; spin_until spins until a condition holds or a deadline.

    The deadline is generous (30 s by default) because it only bounds a wait for an event that is
    due: on a loaded machine DDS discovery alone can take seconds, and a passing test never waits it out."""

    def __init__(self, context, executor) -> None:
        self.context = context
        self.executor = executor
        self.nodes: list = []

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def spin_until(self, cond: Callable[[], bool], timeout: float = 30.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if cond():
                return True
            self.executor.spin_once(timeout_sec=0.05)
        return cond()
