"""declare_node_parameters: start-up refusals naming the parameter, and live changes that are
either applied or refused with a reason (never accepted and ignored)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
import rclpy
from rclpy.parameter import Parameter

from contiro_ros_common.node_main import StartupError
from contiro_ros_common.params import ParamSpec, _refuse_dropped_overrides, declare_node_parameters

SPECS = (
    ParamSpec('port', '/dev/ttyUSB0', 'serial device', required=True),
    ParamSpec('gain', 2.0, 'a gain [1/s]', 0.0, 10.0, live=True),
    ParamSpec('rate_hz', 100.0, 'a rate fixed at start [Hz]', 1.0, 500.0),
    ParamSpec('mode', 'a', 'a mode', choices=('a', 'b'), live=True),
)


@pytest.fixture
def make_node() -> Iterator[Any]:
    contexts: list[Any] = []
    nodes: list[Any] = []

    def make(*overrides: str) -> Any:
        context = rclpy.Context()
        args = ['--ros-args', *(x for o in overrides for x in ('-p', o))]
        rclpy.init(args=args, context=context)
        contexts.append(context)
        node = rclpy.create_node('params_under_test', context=context)
        nodes.append(node)
        return node

    yield make
    for node in nodes:
        node.destroy_node()
    for context in contexts:
        rclpy.try_shutdown(context=context)


def test_values_come_back_typed_and_checked(make_node: Any) -> None:
    node = make_node('port:=/dev/ttyACM3', 'gain:=3.5')
    values = declare_node_parameters(node, SPECS, apply=lambda changed: None)
    assert values == {'port': '/dev/ttyACM3', 'gain': 3.5, 'rate_hz': 100.0, 'mode': 'a'}


@pytest.mark.parametrize(
    ('overrides', 'named', 'why'),
    [
        (('gain:=1.0',), 'port', 'is required'),
        (('port:=/dev/x', 'gain:=hello'), 'gain', 'wrong type'),
        (('port:=/dev/x', 'rate_hz:=100'), 'rate_hz', 'wrong type'),  # int for a float
        (('port:=/dev/x', 'gain:=11.0'), 'gain', 'out of range'),
        (('port:=/dev/x', 'mode:=c'), 'mode', 'not one of'),
        (('port:=/dev/x', 'gian:=1.0'), 'gian', 'unknown parameter'),
    ],
)
def test_a_bad_start_up_value_is_refused_naming_the_parameter(
    make_node: Any, overrides: tuple[str, ...], named: str, why: str
) -> None:
    node = make_node(*overrides)
    with pytest.raises(StartupError) as refused:
        declare_node_parameters(node, SPECS, apply=lambda changed: None)
    assert named in str(refused.value) and why in str(refused.value)


def test_live_parameters_need_an_apply(make_node: Any) -> None:
    with pytest.raises(TypeError, match='gain'):
        declare_node_parameters(make_node('port:=/dev/x'), SPECS)


def test_a_live_change_is_applied_and_others_are_refused_with_the_reason(make_node: Any) -> None:
    node = make_node('port:=/dev/x')
    applied: list[dict[str, Any]] = []
    declare_node_parameters(
        node,
        SPECS,
        apply=applied.append,
        check=lambda changed: 'mode b needs gain > 1' if changed.get('mode') == 'b' else None,
    )
    assert node.set_parameters([Parameter('gain', value=4.0)])[0].successful
    assert applied == [{'gain': 4.0}]
    for parameter, reason in (
        (Parameter('rate_hz', value=50.0), 'read-only'),
        (Parameter('port', value='/dev/y'), 'read-only'),
        (Parameter('gain', value=-1.0), 'out of range'),
        (Parameter('gain', value=float('nan')), 'nan'),
        (Parameter('mode', value='b'), 'needs gain'),
    ):
        result = node.set_parameters([parameter])[0]
        assert not result.successful and reason in result.reason, (parameter.name, result)
    assert applied == [{'gain': 4.0}]
    assert node.get_parameter('rate_hz').value == 100.0
    assert node.get_parameter('gain').value == 4.0


def test_live_and_read_only_exclude_each_other() -> None:
    with pytest.raises(ValueError, match='exclude'):
        ParamSpec('x', 1.0, 'x', live=True, read_only=True)


def test_a_value_that_ros_would_drop_is_refused(make_node: Any, tmp_path: Any) -> None:
    """rcl keeps the first value when a later params file gives one of another type."""
    first = tmp_path / 'first.yaml'
    first.write_text('params_under_test:\n  ros__parameters:\n    port: /dev/a\n    gain: 0.2\n')
    later = tmp_path / 'later.yaml'
    later.write_text('/**:\n  ros__parameters:\n    gain: fast\n')
    for argv, named in (
        (['node', '--ros-args', '--params-file', str(first), '--params-file', str(later)], 'gain'),
        (['node', '--ros-args', '--params-file', str(first), '-p', 'port:=/dev/b'], 'port'),
    ):
        node = make_node()
        node.declare_parameter('gain', 0.2)
        node.declare_parameter('port', '/dev/a')
        with pytest.raises(StartupError, match=named):
            _refuse_dropped_overrides(node, argv)
    node = make_node()
    node.declare_parameter('gain', 0.2)
    node.declare_parameter('port', '/dev/a')
    _refuse_dropped_overrides(node, ['node', '--ros-args', '--params-file', str(first)])
