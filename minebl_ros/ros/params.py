"""Declared parameters with descriptors, validated as a whole, read into frozen snapshots.

A node lists its parameters as ``ParamSpec``s and supplies ``build(values) -> snapshot``, which
raises ValueError naming the fault. ``ParamBinding`` declares them, rejects any set that would make
``build`` fail (the reason goes back to the caller of set_parameters), and after an accepted set
hands the node the new snapshot, so nothing else calls get_parameter. Values the node starts with
that ``build`` refuses raise ``ParamError``: the node cannot run, and ``ros.runtime.spin_node``
exits with one line naming the fault.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import numpy as np
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter

from minebl_ros.core.errors import MineblError

S = TypeVar("S")


class ParamError(MineblError, ValueError):
    """Parameter values a node cannot start with (or a spec that cannot be declared)."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name, default (its type fixes the ROS type), description, optional range."""

    name: str
    default: Any
    description: str
    range: tuple[float, float] | None = None
    read_only: bool = False

    def descriptor(self) -> ParameterDescriptor:
        d = ParameterDescriptor(description=self.description, read_only=self.read_only)
        if self.range is not None:
            lo, hi = self.range
            if isinstance(self.default, bool):
                pass
            elif isinstance(self.default, int):
                d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
            elif isinstance(self.default, float):
                d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
        return d

    def param_type(self) -> Parameter.Type:
        if isinstance(self.default, (list, tuple)) and not self.default:
            raise ParamError(f"parameter '{self.name}': an empty list default needs an explicit type")
        return Parameter.Type.from_parameter_value(self.default)


@dataclass(frozen=True)
class TypedEmpty:
    """Default for a list parameter that starts empty: ``TypedEmpty(Parameter.Type.STRING_ARRAY)``."""

    type: Parameter.Type


class ParamBinding(Generic[S]):
    """Owns a node's declared parameters and its current snapshot."""

    def __init__(
        self,
        node: Node,
        specs: Sequence[ParamSpec],
        build: Callable[[dict[str, Any]], S],
        on_change: Callable[[S], None] | None = None,
    ) -> None:
        self._node = node
        self._specs = {s.name: s for s in specs}
        self._build = build
        self._on_change = on_change
        for s in specs:
            if isinstance(s.default, TypedEmpty):
                node.declare_parameter(s.name, s.default.type, s.descriptor())
            else:
                node.declare_parameter(s.name, s.default, s.descriptor())
        self._values = {name: self._initial(name) for name in self._specs}
        try:
            self.snapshot: S = build(dict(self._values))
        except ValueError as exc:
            raise ParamError(f"{node.get_name()}: {exc}") from exc
        node.add_on_set_parameters_callback(self._validate)
        node.add_post_set_parameters_callback(self._apply)

    def _initial(self, name: str) -> Any:
        """Declared value; a typed list parameter nobody set reads as an empty list."""
        try:
            return self._value(self._node.get_parameter(name))
        except ParameterUninitializedException:
            return []

    @staticmethod
    def _value(p: Parameter) -> Any:
        v = p.value
        return list(v) if isinstance(v, (list, tuple)) or hasattr(v, "tolist") else v

    def _candidate(self, params: list[Parameter]) -> dict[str, Any]:
        values = dict(self._values)
        for p in params:
            if p.name in self._specs:
                values[p.name] = self._value(p)
        return values

    def _validate(self, params: list[Parameter]) -> SetParametersResult:
        try:
            self._build(self._candidate(params))
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply(self, params: list[Parameter]) -> None:
        values = self._candidate(params)
        snapshot = self._build(values)
        self._values = values
        self.snapshot = snapshot
        if self._on_change is not None:
            self._on_change(snapshot)


DEFAULT_CAMERA_IN_BASE = [0.2, 0.0, 0.5, -0.4777144, 0.4777144, -0.5213338, 0.5213338]
"""Camera optical frame in base_link: 0.2 m forward, 0.5 m up, looking along x pitched up 5 degrees."""

CAMERA_IN_BASE_SPEC = ParamSpec(
    "camera_in_base", DEFAULT_CAMERA_IN_BASE, "Camera optical frame in base_link: x y z qx qy qz qw."
)


def workspace_from(lo: list, hi: list) -> tuple[np.ndarray, np.ndarray] | None:
    """The working volume from two 3-vectors, or None when both are empty."""
    if not lo and not hi:
        return None
    if len(lo) != 3 or len(hi) != 3:
        raise ParamError(f"workspace_min and workspace_max need 3 values each, got {len(lo)} and {len(hi)}")
    a, b = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.all(a < b)):
        raise ParamError(f"workspace_min {a.tolist()} must be finite and below workspace_max {b.tolist()}")
    return a, b
