"""One anchor map in force: the pose solver's parameter map is the source, other /minebl/anchors are checked.

The ranging node takes its map from /minebl/anchors. While only the source node (``pose_solver_node``)
publishes there, every map received is the source's and is adopted. When another node also publishes
(``minebl play`` of a bag that carries the topic, a stray tool), a message cannot be told apart by its
publisher (rclpy's message info has no publisher GID in Jazzy), so the source's map is read from its
parameters (anchor_ids, anchor_positions, anchor_radius, over its get_parameters service) and a
received map that differs from it (by :attr:`AnchorMap.map_id`, a hash of ids, positions and radius)
is reported as a conflict and not adopted. With no source node in the graph, the latest map is used.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from rcl_interfaces.srv import GetParameters
from rclpy.node import Node

from minebl_ros.core.anchors import AnchorMap, AnchorMapError

ANCHOR_PARAMS = ("anchor_ids", "anchor_positions", "anchor_radius")


@dataclass(frozen=True)
class MapConflict:
    """A map received on the topic that differs from the source's, and who was publishing then."""

    received: AnchorMap
    in_force: AnchorMap | None
    publishers: tuple[str, ...]

    def message(self, source: str) -> str:
        keep = (
            f"the {source} map in force ({len(self.in_force)} anchors, id {self.in_force.map_id}) is kept"
            if self.in_force is not None
            else f"waiting for {source}'s map"
        )
        return (
            f"conflicting anchor map on /minebl/anchors ({len(self.received)} anchors, id {self.received.map_id}) "
            f"while {', '.join(self.publishers)} publish there: not adopted, {keep}"
        )


class AnchorMapSource:
    """Decides which /minebl/anchors map a node uses; ``adopt(map)`` is called for each one taken."""

    def __init__(
        self,
        node: Node,
        adopt: Callable[[AnchorMap], None],
        source: str = "pose_solver_node",
        topic: str = "/minebl/anchors",
    ) -> None:
        self._node = node
        self._adopt = adopt
        self.source = source
        self.topic = topic
        self.in_force: AnchorMap | None = None
        self.conflict: MapConflict | None = None
        self._pending: list[AnchorMap] = []
        self._client = None
        self._client_name = ""

    def _publishers(self) -> tuple[list[str], list[str]]:
        """(source node names as namespace/name, every other publisher's) on the topic now."""
        src, other = [], []
        for info in self._node.get_publishers_info_by_topic(self.topic):
            fq = f"{info.node_namespace.rstrip('/')}/{info.node_name}"
            (src if info.node_name == self.source else other).append(fq)
        return src, other

    def check(self) -> MapConflict | None:
        """The conflict in force, cleared once no node but the source publishes on the topic."""
        if self.conflict is not None and not self._publishers()[1]:
            self.conflict = None
        return self.conflict

    def received(self, amap: AnchorMap) -> None:
        """A map arrived on the topic."""
        src, other = self._publishers()
        if not other or not src:
            # Only the source publishes (or nobody else could have sent it): it is the source's map,
            # or there is no source running and this map is all there is.
            self._take(amap)
            return
        if self.in_force is not None and amap.map_id == self.in_force.map_id:
            return
        self._pending.append(amap)
        self._ask_source(src[0], tuple(sorted(src + other)))

    def _take(self, amap: AnchorMap) -> None:
        if self.in_force is not None and amap.map_id == self.in_force.map_id:
            return
        self.in_force = amap
        self.conflict = None
        self._adopt(amap)

    def _ask_source(self, fq_name: str, publishers: tuple[str, ...]) -> None:
        service = f"{fq_name}/get_parameters"
        if self._client is None or self._client_name != service:
            if self._client is not None:
                self._node.destroy_client(self._client)
            self._client = self._node.create_client(GetParameters, service)
            self._client_name = service
        future = self._client.call_async(GetParameters.Request(names=list(ANCHOR_PARAMS)))
        future.add_done_callback(lambda f: self._answered(f, publishers))

    def _answered(self, future, publishers: tuple[str, ...]) -> None:
        pending, self._pending = self._pending, []
        try:
            values = future.result().values
            ids = list(values[0].string_array_value)
            flat = list(values[1].double_array_value)
            if not ids and not flat and pending:  # the source has no map: the latest received one is all there is
                self._node.get_logger().warning(f"{self.source} has no anchor map: using the one on {self.topic}")
                self._take(pending[-1])
                return
            truth = AnchorMap.from_flat(ids, flat, radius=float(values[2].double_value))
        except (AttributeError, IndexError, AnchorMapError, TypeError) as exc:
            self._node.get_logger().error(f"the {self.source} anchor map could not be read: {exc}")
            return
        self._take(truth)
        for amap in pending:
            if amap.map_id != truth.map_id:
                self.conflict = MapConflict(amap, truth, publishers)
