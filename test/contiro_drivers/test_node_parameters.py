"""Parameters of the bridge and the three serial drivers (issue 13, case 7).

In this process (one node at a time, no executor): every live parameter changes the value the
node actually uses; every other parameter is refused with a reason; a live value out of range,
or one the node cannot combine with the others, is refused and changes nothing.

As processes: a params file with a wrong type, a missing required value (``port``) or a value
out of range makes each node exit 2 with a line naming the parameter.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import rclpy
import yaml
from rclpy.parameter import Parameter

from contiro_mock_hardware.dynamixel_bus import DynamixelBus, DynamixelBusEmulator
from contiro_mock_hardware.pty_device import PtyDevice

CONFIG = Path(__file__).resolve().parents[2] / 'config'
NODES = ('dynamixel_bridge', 'gy95t', 'hcsr04', 'encoder')
EXECUTABLE = {
    'dynamixel_bridge': 'dynamixel_bridge',
    'gy95t': 'gy95t_node',
    'hcsr04': 'hcsr04_node',
    'encoder': 'encoder_node',
}


@contextlib.contextmanager
def in_process(name: str, tmp_path: Path) -> Iterator[Any]:
    """The node ``name`` on a pty (the bridge: on the bus emulator), with its config YAML."""
    from rclpy.signals import SignalHandlerOptions

    emulator = None
    device = None
    if name == 'dynamixel_bridge':
        bus = DynamixelBus(model_number=311, ids=(1, 2, 3, 4), return_delay_time=0, baud_rate=3)
        emulator = DynamixelBusEmulator(bus, PtyDevice('dynamixel', tmp_path)).start()
        port = emulator.link_path
    else:
        device = PtyDevice(name, tmp_path).open()  # a silent device: enough for parameters
        port = device.link_path
    args = ['test', '--ros-args']
    for file in ('rig.yaml', f'{name}.yaml'):
        args += ['--params-file', str(CONFIG / file)]
    args += ['-p', f'{name}:port:={port}']
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        node = _node_class(name)()
        yield node
    finally:
        if node is not None:
            node.shutdown()
            node.destroy_node()
        rclpy.try_shutdown()
        if emulator is not None:
            emulator.close()
        if device is not None:
            device.close()


def _node_class(name: str) -> Callable[[], Any]:
    if name == 'dynamixel_bridge':
        from contiro_drivers.dynamixel_bridge_node import DynamixelBridgeNode

        return DynamixelBridgeNode
    if name == 'gy95t':
        from contiro_drivers.gy95t_node import Gy95tNode

        return Gy95tNode
    if name == 'hcsr04':
        from contiro_drivers.hcsr04_node import Hcsr04Node

        return Hcsr04Node
    from contiro_drivers.encoder_node import EncoderNode

    return EncoderNode


def _specs(name: str) -> list[Any]:
    import importlib

    if name == 'dynamixel_bridge':
        from contiro_drivers.dynamixel_bridge_node import PARAMS

        return list(PARAMS)
    module = importlib.import_module(f'contiro_drivers.{name}_node')
    return list(module.parameter_specs(60) if name == 'hcsr04' else module.parameter_specs())


# (parameter, new value, what the node uses now): one entry per live parameter.
_SERIAL_LIVE: list[tuple[str, Any, Callable[[Any], Any]]] = [
    ('read_rate_hz', 20.0, lambda n: n._read_timer.timer_period_ns),  # 20 Hz < 25 Hz cap
    ('reconnect_min_backoff_s', 0.2, lambda n: n._link.reconnect_min_s),
    ('reconnect_max_backoff_s', 2.0, lambda n: n._link.reconnect_max_s),
    ('stale_timeout_s', 0.9, lambda n: n._health.stale_timeout_s),
]
LIVE: dict[str, list[tuple[str, Any, Callable[[Any], Any]]]] = {
    'dynamixel_bridge': [
        ('command_timeout_s', 0.35, lambda n: n.output.command_timeout_s),
        ('keep_last_goal_s', 0.25, lambda n: n.output.keep_last_goal_s),
        ('safe_state', 'hold', lambda n: n.output.safe_state),
        ('bus_error_tolerance_s', 0.7, lambda n: n.budget.tolerance_s),
        ('reconnect_period_s', 0.6, lambda n: n.reconnect_period_s),
    ],
    'gy95t': [
        *_SERIAL_LIVE,
        ('config_timeout_s', 1.5, lambda n: n._config_timeout_s),
        ('quaternion_tolerance', 0.2, lambda n: n._q_tolerance),
        ('orientation_stddev_rad', 0.1, lambda n: float(n._orientation_cov[0])),
    ],
    'hcsr04': list(_SERIAL_LIVE),
    'encoder': list(_SERIAL_LIVE),
}
EXPECTED = {  # the effective value when it is not the parameter value itself
    'read_rate_hz': round(1e9 / 20.0),
    'orientation_stddev_rad': 0.1**2,
}


@pytest.mark.parametrize('name', NODES)
def test_live_parameters_act_and_the_others_are_refused(name: str, tmp_path: Path) -> None:
    specs = _specs(name)
    live = {spec.name for spec in specs if spec.live}
    assert live == {entry[0] for entry in LIVE[name]}, 'every live parameter is tested'
    with in_process(name, tmp_path) as node:
        for parameter, value, effective in LIVE[name]:
            before = effective(node)
            result = node.set_parameters([Parameter(parameter, value=value)])[0]
            assert result.successful, (parameter, result.reason)
            after = effective(node)
            want = EXPECTED.get(parameter, value)
            assert after == pytest.approx(want) if isinstance(want, float) else after == want
            assert after != before, f'{parameter}: accepted but nothing changed'
        for spec in specs:
            if spec.live:
                continue
            result = node.set_parameters([Parameter(spec.name, value=spec.default)])[0]
            assert not result.successful, f'{spec.name} is not live but was accepted'
            assert 'read-only' in result.reason or 'read only' in result.reason, result.reason
        # out of range: refused with the reason, the effective value unchanged
        parameter, _value, effective = LIVE[name][0]
        spec = next(s for s in specs if s.name == parameter)
        before = effective(node)
        bad = spec.maximum * 10.0 if spec.maximum is not None else 'nonsense'
        result = node.set_parameters([Parameter(parameter, value=bad)])[0]
        assert not result.successful and parameter in result.reason, result.reason
        assert effective(node) == before


@pytest.mark.parametrize('name', ['gy95t', 'hcsr04', 'encoder'])
def test_a_live_change_the_node_cannot_combine_is_refused(name: str, tmp_path: Path) -> None:
    with in_process(name, tmp_path) as node:
        result = node.set_parameters([Parameter('reconnect_min_backoff_s', value=5.0)])[0]
        assert not result.successful and 'reconnect_min_backoff_s' in result.reason
        assert node._link.reconnect_min_s == 0.05
        if name != 'gy95t':  # staleness must exceed two measurement periods
            result = node.set_parameters([Parameter('stale_timeout_s', value=0.01)])[0]
            assert not result.successful and 'period' in result.reason, result.reason


def test_the_bridge_config_sets_every_parameter_but_the_port() -> None:
    document = yaml.safe_load((CONFIG / 'dynamixel_bridge.yaml').read_text())
    params = document['dynamixel_bridge']['ros__parameters']
    specs = _specs('dynamixel_bridge')
    assert set(params) == {spec.name for spec in specs if not spec.required}
    assert [spec.name for spec in specs if spec.required] == ['port']
    assert 'mode' not in params, 'what /servo/command carries is rig.servo_actuation'
    for spec in specs:
        if spec.name in params:
            assert type(params[spec.name]) is type(spec.default), spec.name
            assert spec.check(params[spec.name]) is None


# ------------------------------------------------------------------------------- processes
# (case, the parameter the YAML gets wrong, how): a float where an int goes, out of range, and
# no port at all (the YAMLs do not set it: it is required).
BAD = {
    'dynamixel_bridge': {
        'wrong_type': ('cycle_rate_hz', 'fast'),
        'out_of_range': ('command_timeout_s', 50.0),
    },
    'gy95t': {'wrong_type': ('stale_timeout_s', 1), 'out_of_range': ('baud_rate', 10)},
    'hcsr04': {'wrong_type': ('period_ms', 60.5), 'out_of_range': ('period_ms', 20)},
    'encoder': {
        'wrong_type': ('directions', 'up'),
        'out_of_range': ('offset_counts', [0, 0, 0, 5000]),
    },
}


@pytest.mark.ros
@pytest.mark.parametrize('case', ['wrong_type', 'out_of_range', 'missing_required'])
@pytest.mark.parametrize('name', NODES)
def test_a_bad_params_file_exits_2_naming_the_parameter(
    name: str, case: str, launcher: Any, tmp_path: Path
) -> None:
    """The node's own config YAML with one value broken (not a second file layered on top:
    rcl silently keeps the first file's value when a later file gives another type)."""
    document = yaml.safe_load((CONFIG / f'{name}.yaml').read_text())
    values = document[name]['ros__parameters']
    if case == 'missing_required':
        named = 'port'
        assert 'port' not in values
    else:
        named, value = BAD[name][case]
        values.update({'port': str(tmp_path / 'no-such-device'), named: value})
    bad = tmp_path / f'{name}_{case}.yaml'
    bad.write_text(yaml.safe_dump(document))
    process = launcher.start(name, EXECUTABLE[name], params_files=(CONFIG / 'rig.yaml', bad))
    assert process.wait(timeout_s=30.0) == 2, process.output()
    lines = [line for line in process.output().splitlines() if named in line]
    assert lines, process.output()
    print(f'\n[{name} {case}] exit 2: {lines[-1].strip()}')
