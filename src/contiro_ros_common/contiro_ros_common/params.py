"""Parameter declaration with descriptors, ranges and validation, shared by every node.

Rig constants (``rig.*``) come from config/rig.yaml and are declared read-only; a node's own
parameters are described by :class:`ParamSpec`. An invalid value makes ``declare`` raise, which
``run_node`` turns into exit code 2 with a message naming the parameter and its allowed range.
Live changes are checked by a side-effect-free on-set callback against the same specs.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.node import Node
from rclpy.parameter import Parameter

from contiro_model.rig import RIG_FIELD_SPECS, RIG_PREFIX, RigParameters, load_rig, rig_from_mapping
from contiro_ros_common.node_main import StartupError


@dataclass(frozen=True)
class ParamSpec:
    """One node parameter: default (its type fixes the ROS type), bounds, description."""

    name: str
    default: Any
    description: str
    minimum: float | None = None
    maximum: float | None = None
    read_only: bool = False
    choices: tuple[str, ...] = field(default_factory=tuple)

    def check(self, value: Any) -> str | None:
        """Why ``value`` is not acceptable for this parameter, or None if it is."""
        items = value if isinstance(value, list | tuple) else [value]
        for item in items:
            if isinstance(item, float) and not math.isfinite(item):
                return f'{self.name} must be finite, got {item!r}'
            if isinstance(item, int | float) and not isinstance(item, bool):
                if self.minimum is not None and item < self.minimum:
                    return f'{self.name} = {item!r} is below the minimum {self.minimum}'
                if self.maximum is not None and item > self.maximum:
                    return f'{self.name} = {item!r} is above the maximum {self.maximum}'
        if self.choices and value not in self.choices:
            return f'{self.name} = {value!r} is not one of {", ".join(self.choices)}'
        return None

    def descriptor(self) -> ParameterDescriptor:
        text = self.description
        if self.choices:
            text += ' (one of: ' + ', '.join(self.choices) + ')'
        descriptor = ParameterDescriptor(description=text, read_only=self.read_only)
        scalar = self.default
        if isinstance(scalar, bool) or self.minimum is None or self.maximum is None:
            return descriptor
        if isinstance(scalar, float):
            descriptor.floating_point_range = [
                FloatingPointRange(from_value=float(self.minimum), to_value=float(self.maximum))
            ]
        elif isinstance(scalar, int):
            descriptor.integer_range = [
                IntegerRange(from_value=int(self.minimum), to_value=int(self.maximum))
            ]
        return descriptor


def _rig_specs(defaults: RigParameters) -> list[ParamSpec]:
    specs = []
    for spec in RIG_FIELD_SPECS:
        default = getattr(defaults, spec.name)
        if isinstance(default, tuple):
            default = list(default)
        specs.append(
            ParamSpec(
                name=RIG_PREFIX + spec.name,
                default=default,
                description=spec.description,
                minimum=spec.minimum,
                maximum=spec.maximum,
                read_only=True,
            )
        )
    return specs


def declare_rig_parameters(node: Node) -> RigParameters:
    """Declare every ``rig.*`` parameter (read-only) and return the validated rig.

    Defaults are the repository's config/rig.yaml, so a node started without the rig params file
    still runs on the documented rig; values from ``--params-file config/rig.yaml`` override them.
    """
    values = declare_parameters(node, _rig_specs(load_rig()))
    try:
        return rig_from_mapping(values)
    except ValueError as error:
        raise StartupError(str(error)) from None


def declare_parameters(node: Node, specs: Iterable[ParamSpec]) -> dict[str, Any]:
    """Declare ``specs`` on ``node``, check their values, and return ``{name: value}``."""
    values: dict[str, Any] = {}
    spec_list = list(specs)
    for spec in spec_list:
        parameter = node.declare_parameter(spec.name, spec.default, spec.descriptor())
        value = parameter.value
        problem = spec.check(value)
        if problem is not None:
            raise StartupError(f'parameter {problem}')
        values[spec.name] = value
    return values


def add_validation(node: Node, specs: Sequence[ParamSpec]) -> None:
    """Refuse live changes that break a spec (the callback has no side effects, per rclpy)."""
    by_name = {spec.name: spec for spec in specs}

    def validate(parameters: list[Parameter]) -> SetParametersResult:
        for parameter in parameters:
            spec = by_name.get(parameter.name)
            if spec is None:
                continue
            problem = spec.check(parameter.value)
            if problem is not None:
                return SetParametersResult(successful=False, reason=problem)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(validate)


def on_parameters_set(node: Node, apply: Callable[[dict[str, Any]], None]) -> None:
    """Call ``apply`` with the new values after a successful live change."""

    def post(parameters: list[Parameter]) -> None:
        apply({p.name: p.value for p in parameters})

    node.add_post_set_parameters_callback(post)
