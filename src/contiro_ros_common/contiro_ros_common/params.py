"""Parameter declaration with descriptors, ranges and validation, shared by every node.

Rig constants (``rig.*``) come from config/rig.yaml and are declared read-only; a node's own
parameters are described by :class:`ParamSpec`. At start-up a value of the wrong type, out of
range, a required parameter without a value, or a parameter the node does not have (a typo in
a YAML file) makes the node refuse to start: ``run_node`` turns that into exit code 2 and one
line naming the parameter.

Live changes (``ros2 param set``, ``set_parameters``): a parameter is either ``live`` -- the
node applies a new value at once through the ``apply`` callback it passes to
:func:`declare_node_parameters` -- or read-only, and rclpy refuses the change with the reason.
No parameter is accepted and then ignored. A live change is first checked against its spec
and by the node's optional ``check`` (e.g. building the new controller gains), so a value the
node cannot use is refused, not half-applied.
"""

from __future__ import annotations

import itertools
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import yaml
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy import exceptions as rclpy_exceptions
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
    #: Redundant since every parameter that is not ``live`` is read-only; kept as the spec's
    #: statement that a change would need a restart (structure fixed at start-up).
    read_only: bool = False
    choices: tuple[str, ...] = field(default_factory=tuple)
    #: The node applies a live change at once (see the module docstring); all other
    #: parameters are read-only while the node runs.
    live: bool = False
    #: No usable default: the value must come from a params file or ``-p``. ``default`` still
    #: gives the type (and is what the docs suggest).
    required: bool = False

    def __post_init__(self) -> None:
        if self.live and self.read_only:
            raise ValueError(f'parameter {self.name}: live and read_only exclude each other')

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
        descriptor = ParameterDescriptor(description=text, read_only=not self.live)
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
                minimum=None if spec.kind is str else spec.minimum,
                maximum=None if spec.kind is str else spec.maximum,
                read_only=True,
                choices=spec.choices,
            )
        )
    return specs


def declare_rig_parameters(node: Node) -> RigParameters:
    """Declare every ``rig.*`` parameter (read-only) and return the validated rig.

    Defaults are the repository's config/rig.yaml, so a node started without the rig params file
    still runs on the documented rig; values from ``--params-file config/rig.yaml`` override them.
    """
    values = {spec.name: _declare(node, spec) for spec in _rig_specs(load_rig())}
    try:
        return rig_from_mapping(values)
    except ValueError as error:
        raise StartupError(str(error)) from None


#: Parameters every rclpy node has, which a params file may set.
_BUILTIN_PARAMETERS = ('use_sim_time', 'start_type_description_service')
_BUILTIN_PREFIXES = ('qos_overrides.',)

_ROS_TYPE = {
    bool: Parameter.Type.BOOL,
    int: Parameter.Type.INTEGER,
    float: Parameter.Type.DOUBLE,
    str: Parameter.Type.STRING,
}
_ROS_ARRAY_TYPE = {
    bool: Parameter.Type.BOOL_ARRAY,
    int: Parameter.Type.INTEGER_ARRAY,
    float: Parameter.Type.DOUBLE_ARRAY,
    str: Parameter.Type.STRING_ARRAY,
}


def _ros_type(spec: ParamSpec) -> Parameter.Type:
    default = spec.default
    if isinstance(default, list | tuple):
        if not default:
            raise ValueError(f'parameter {spec.name}: a required list needs a typed example')
        return _ROS_ARRAY_TYPE[type(default[0])]
    return _ROS_TYPE[type(default)]


def _declare(node: Node, spec: ParamSpec) -> Any:
    """Declare one parameter; its value, or a StartupError naming it."""
    try:
        if spec.required:
            parameter = node.declare_parameter(spec.name, _ros_type(spec), spec.descriptor())
        else:
            parameter = node.declare_parameter(spec.name, spec.default, spec.descriptor())
    except rclpy_exceptions.InvalidParameterTypeException:
        expected = _ros_type(spec)
        hint = ' (floats need a dot in YAML)' if expected == Parameter.Type.DOUBLE else ''
        raise StartupError(
            f'parameter {spec.name} has the wrong type: expected {expected.name} '
            f'like {spec.default!r}{hint}'
        ) from None
    except rclpy_exceptions.InvalidParameterValueException as error:
        reason = str(error).split('Reason: ', 1)[-1]
        raise StartupError(f'parameter {spec.name} is invalid: {reason}') from None
    value = parameter.value
    if spec.required and value is None:
        raise StartupError(
            f'parameter {spec.name} is required ({spec.description}; e.g. {spec.default!r})'
        )
    problem = spec.check(value)
    if problem is not None:
        raise StartupError(f'parameter {problem}')
    return value


def declare_node_parameters(
    node: Node,
    specs: Sequence[ParamSpec],
    apply: Callable[[dict[str, Any]], None] | None = None,
    check: Callable[[dict[str, Any]], str | None] | None = None,
) -> dict[str, Any]:
    """Declare a node's own parameters, validate them, and wire live changes.

    Returns ``{name: value}`` of ``specs``. Call it after :func:`declare_rig_parameters`: it
    then also refuses a params-file entry that names no declared parameter. ``apply(changed)``
    is called after a successful live change with the new values of the live parameters in it;
    ``check(changed)`` may refuse a change by returning the reason. A node with ``live`` specs
    must pass ``apply``.
    """
    spec_list = list(specs)
    live = {spec.name for spec in spec_list if spec.live}
    if live and apply is None:
        raise TypeError(f'{node.get_name()}: live parameters {sorted(live)} need an apply')
    values = {spec.name: _declare(node, spec) for spec in spec_list}
    _refuse_dropped_overrides(node, sys.argv)
    unknown = sorted(
        name
        for name in node._parameter_overrides  # rclpy has no public accessor
        if not node.has_parameter(name)
        and name not in _BUILTIN_PARAMETERS
        and not name.startswith(_BUILTIN_PREFIXES)
    )
    if unknown:
        raise StartupError(
            f'unknown parameter {unknown[0]} for node {node.get_name()} (a typo in a params '
            'file?)' + (f'; also {", ".join(unknown[1:])}' if unknown[1:] else '')
        )
    by_name = {spec.name: spec for spec in spec_list}

    def validate(parameters: list[Parameter]) -> SetParametersResult:
        changed: dict[str, Any] = {}
        for parameter in parameters:
            spec = by_name.get(parameter.name)
            if spec is None:
                continue
            problem = spec.check(parameter.value)
            if problem is not None:
                return SetParametersResult(successful=False, reason=problem)
            if spec.live:
                changed[spec.name] = parameter.value
        if changed and check is not None:
            problem = check(changed)
            if problem is not None:
                return SetParametersResult(successful=False, reason=problem)
        return SetParametersResult(successful=True)

    def post(parameters: list[Parameter]) -> None:
        changed = {p.name: p.value for p in parameters if p.name in live}
        if changed and apply is not None:
            apply(changed)

    node.add_on_set_parameters_callback(validate)
    node.add_post_set_parameters_callback(post)
    return values


def _given_values(node: Node, argv: Sequence[str]) -> dict[str, tuple[Any, str]]:
    """``{name: (value, source)}``: the last value the command line gives each parameter of
    ``node`` (params files and ``-p`` rules in their order), as the user wrote it."""
    if '--ros-args' not in argv:
        return {}
    names = {'/**', node.get_name(), '/' + node.get_name(), node.get_fully_qualified_name()}
    given: dict[str, tuple[Any, str]] = {}

    def walk(prefix: str, tree: dict[str, Any], source: str) -> None:
        for key, value in tree.items():
            if isinstance(value, dict):
                walk(f'{prefix}{key}.', value, source)
            else:
                given[prefix + key] = (value, source)

    args = list(argv[argv.index('--ros-args') + 1 :])
    for flag, value in itertools.pairwise(args):
        if flag == '--params-file':
            try:
                with open(value, encoding='utf-8') as stream:
                    document = yaml.safe_load(stream) or {}
            except (OSError, yaml.YAMLError):
                continue  # rcl reports an unreadable file itself
            for section, body in document.items() if isinstance(document, dict) else ():
                if section in names and isinstance(body, dict):
                    walk('', body.get('ros__parameters') or {}, value)
        elif flag in ('-p', '--param') and ':=' in value:
            rule, literal = value.split(':=', 1)
            scope, _, name = rule.rpartition(':')
            if scope in ('', *names):
                try:
                    given[name] = (yaml.safe_load(literal), f'-p {value}')
                except yaml.YAMLError:
                    continue
    return given


def _refuse_dropped_overrides(node: Node, argv: Sequence[str]) -> None:
    """rcl keeps an earlier value when a later params file or ``-p`` gives one of another type
    (and says nothing): a value the user gave and the node did not get is refused here."""
    for name, (value, source) in _given_values(node, argv).items():
        if not node.has_parameter(name):
            continue  # unknown names are refused by the caller
        got = node.get_parameter(name).value
        same = got == value or (
            isinstance(got, list | tuple) and isinstance(value, list) and list(got) == value
        )
        if not same:
            raise StartupError(
                f'parameter {name}: {source} gives {value!r}, but the node got {got!r} (ROS '
                'drops a later value of another type; give one value, of the right type)'
            )
