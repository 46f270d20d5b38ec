"""pose_solver_node as a managed node: ChangeState/GetState driven by rclpy clients, as
nav2_lifecycle_manager would; no pose and no anchor map before activation or after deactivation."""

from __future__ import annotations

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.node import Node
from rclpy.parameter import Parameter
from test_nodes_pose_solver import CAMERA_IN_BASE, IDS, POS, synthetic_ranges

from minebl_msgs.msg import AnchorMap, RangeArray
from minebl_ros.core.transforms import Transform
from minebl_ros.nodes.pose_solver_node import PoseSolverNode
from minebl_ros.ros import qos
from minebl_ros.ros.convert import ns_to_stamp

NAME = "pose_solver_node"


class Manager:
    """The lifecycle services of pose_solver_node, called like a lifecycle manager does."""

    def __init__(self, ros, probe: Node) -> None:
        self.ros = ros
        self.change = probe.create_client(ChangeState, f"/{NAME}/change_state")
        self.get = probe.create_client(GetState, f"/{NAME}/get_state")
        assert ros.spin_until(lambda: self.change.service_is_ready() and self.get.service_is_ready())

    def _call(self, client, request):
        future = client.call_async(request)
        assert self.ros.spin_until(future.done), "lifecycle service did not answer"
        return future.result()

    def state(self) -> int:
        return self._call(self.get, GetState.Request()).current_state.id

    def transition(self, transition_id: int) -> bool:
        return self._call(self.change, ChangeState.Request(transition=Transition(id=transition_id))).success


def _node(ros) -> PoseSolverNode:
    overrides = [
        Parameter("anchor_ids", value=IDS),
        Parameter("anchor_positions", value=[float(x) for x in POS]),
        Parameter("camera_in_base", value=CAMERA_IN_BASE),
    ]
    return ros.add(PoseSolverNode(context=ros.context, parameter_overrides=overrides))


def test_lifecycle_transitions_gate_the_outputs(ros) -> None:
    node = _node(ros)
    probe = ros.add(Node("probe_lifecycle", context=ros.context))
    poses: list[PoseWithCovarianceStamped] = []
    maps: list[AnchorMap] = []
    diags: list[str] = []
    probe.create_subscription(PoseWithCovarianceStamped, "/minebl/pose", poses.append, qos.RELIABLE)
    probe.create_subscription(AnchorMap, "/minebl/anchors", maps.append, qos.LATCHED)
    probe.create_subscription(
        DiagnosticArray,
        "/diagnostics",
        lambda m: diags.extend(s.message for s in m.status if s.name == f"{NAME}: pose"),
        qos.RELIABLE,
    )
    pub = probe.create_publisher(RangeArray, "/minebl/ranges", qos.RELIABLE)
    mgr = Manager(ros, probe)

    def send() -> None:
        msg = synthetic_ranges(Transform.identity(), np.array([5.0, 0, 1]), 0.01, np.random.default_rng(3))
        msg.header.stamp = ns_to_stamp(node.get_clock().now().nanoseconds)
        pub.publish(msg)

    # Unconfigured: nothing to subscribe to, no publisher of poses.
    assert mgr.state() == State.PRIMARY_STATE_UNCONFIGURED
    assert probe.count_publishers("/minebl/pose") == 0
    assert not mgr.transition(Transition.TRANSITION_ACTIVATE)  # not a transition from unconfigured

    # Inactive: ranges are taken, nothing is published, diagnostics say why.
    assert mgr.transition(Transition.TRANSITION_CONFIGURE)
    assert mgr.state() == State.PRIMARY_STATE_INACTIVE
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0)
    diags.clear()
    send()
    assert ros.spin_until(lambda: any("inactive" in d for d in diags)), diags[-3:]
    assert not poses and not maps

    # Active: the anchor map is latched and ranges give poses.
    assert mgr.transition(Transition.TRANSITION_ACTIVATE)
    assert mgr.state() == State.PRIMARY_STATE_ACTIVE
    assert ros.spin_until(lambda: bool(maps))
    assert [a.id for a in maps[-1].anchors] == IDS
    send()
    assert ros.spin_until(lambda: bool(poses))

    # Deactivated: ranges again give nothing.
    assert mgr.transition(Transition.TRANSITION_DEACTIVATE)
    assert mgr.state() == State.PRIMARY_STATE_INACTIVE
    n, diags[:] = len(poses), []
    send()
    assert ros.spin_until(lambda: any("inactive" in d for d in diags))
    assert len(poses) == n

    # Cleanup destroys the publishers; shutdown finalizes.
    assert mgr.transition(Transition.TRANSITION_CLEANUP)
    assert mgr.state() == State.PRIMARY_STATE_UNCONFIGURED
    assert ros.spin_until(lambda: probe.count_publishers("/minebl/pose") == 0)
    assert mgr.transition(Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)
    assert mgr.state() == State.PRIMARY_STATE_FINALIZED


def test_autostart_activates_without_a_manager(ros) -> None:
    overrides = [
        Parameter("anchor_ids", value=IDS),
        Parameter("anchor_positions", value=[float(x) for x in POS]),
        Parameter("autostart", value=True),
    ]
    ros.add(PoseSolverNode(context=ros.context, parameter_overrides=overrides))
    probe = ros.add(Node("probe_autostart", context=ros.context))
    assert Manager(ros, probe).state() == State.PRIMARY_STATE_ACTIVE
