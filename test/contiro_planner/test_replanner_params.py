"""replanner_node parameters (issue 13, case 7).

In-process (nodes in a private rclpy context, nothing spinning): every live parameter set to a
new valid value is accepted and the value the running planner, budget or timer uses changes
(read from them: STO-MPC's kernel parameter vector and noise arrays, the anytime budget's
config, the timer period, the per-cycle values the node reads); every other parameter is
refused with a reason; unusable values are refused with the reason. Process level: a params
YAML with a wrong type, a missing required value or an out-of-range value makes the node exit 2
naming the parameter; live rate and budget changes are seen on /planner/reference and
/planner/stats.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from contiro_model.rig import read_ros_params_yaml
from contiro_planner import kernels as kn
from contiro_planner.problem import chance_quantile
from contiro_ros_common.process import wait_until

CONFIG = Path(__file__).resolve().parents[2] / 'config'
RIG = CONFIG / 'rig.yaml'
REPLANNER = CONFIG / 'replanner.yaml'

pytestmark = pytest.mark.ros


@pytest.fixture(scope='module')
def nodes() -> Iterator[dict[str, Any]]:
    import rclpy
    from rclpy.parameter import Parameter

    from contiro_planner.replanner_node import ReplannerNode
    from contiro_ros_common.process import reserve_domain_id

    # A domain of their own: the process-level tests below start a node of the same name.
    domain = reserve_domain_id()
    context = rclpy.Context()
    rclpy.init(context=context, args=[], domain_id=domain.domain_id)
    base = ['--ros-args', '--params-file', str(RIG), '--params-file', str(REPLANNER)]
    made = {
        kind: ReplannerNode(
            context=context,
            cli_args=base,
            parameter_overrides=[Parameter('planner', value=kind)],
        )
        for kind in ('sto_mpc', 'apf_mpc')
    }
    yield made
    for node in made.values():
        node.destroy_node()
    rclpy.try_shutdown(context=context)
    domain.release()


def _noise_std(node: Any) -> float:
    planner = node.planner
    mask = np.abs(planner._filter) > 1e-12
    ratio = planner._filter64[mask] / planner._filter[mask]
    ratio32 = planner._filter32[mask] / planner._filter[mask]
    assert np.allclose(ratio, ratio[0]) and np.allclose(ratio32, ratio[0], rtol=1e-5)
    return float(ratio[0])


Reader = Callable[[Any], object]
# name -> (new value, what the running node uses)
LIVE: dict[str, tuple[object, Reader]] = {
    'replan_rate_hz': (40.0, lambda n: 1e9 / n._timer.timer_period_ns),
    'state_timeout_s': (0.5, lambda n: n.p['state_timeout_s']),  # read by each tick
    'clock_skew_warn_s': (0.05, lambda n: n.p['clock_skew_warn_s']),  # read by each check
    'rejoin_gap_s': (1.0, lambda n: n.rejoin.gap_s),
    'obstacle_timeout_s': (2.0, lambda n: n.p['obstacle_timeout_s']),  # read by each solve
    'obstacles.cylinder_height_m': (0.4, lambda n: n.p['obstacles.cylinder_height_m']),
    'anchor_tolerance_rad': (0.1, lambda n: n.p['anchor_tolerance_rad']),
    'min_samples': (256, lambda n: n.budget.config.min_samples),
    'solve_budget_fraction': (0.3, lambda n: n.budget.config.target_fraction),
    'confidence': (0.99, lambda n: n.planner._kparams[kn.P_Z]),
    'safety_distance_m': (0.02, lambda n: n.planner._kparams[kn.P_SAFETY]),
    'joint_speed_limit_rad_s': (0.5, lambda n: n.planner._kparams[kn.P_SPEED_LIMIT]),
    'noise_std_rad_s2': (2.0, _noise_std),
    'tip_accel_limit_m_s2': (1.5, lambda n: n.planner._kparams[kn.P_ACC_LIMIT]),
}
# what the reader returns for a value (the z quantile for a confidence level)
EXPECTED: dict[str, Callable[[Any], float]] = {'confidence': chance_quantile}

INVALID = [
    ('sto_mpc', 'min_samples', 4096, 'nominal_samples'),
    ('sto_mpc', 'replan_rate_hz', 5.0, 'range'),
    ('sto_mpc', 'confidence', 1.0, 'range'),
    ('sto_mpc', 'noise_std_rad_s2', math.inf, 'range'),
    ('sto_mpc', 'safety_distance_m', -0.01, 'range'),
    ('apf_mpc', 'confidence', 0.99, 'sto_mpc'),
    ('apf_mpc', 'min_samples', 256, 'sto_mpc'),
]


def _set(node: Any, name: str, value: object) -> Any:
    from rclpy.parameter import Parameter

    return node.set_parameters([Parameter(name, value=value)])[0]


def test_every_live_parameter_has_a_case() -> None:
    from contiro_planner.replanner_node import PARAMS

    live = {spec.name for spec in PARAMS if spec.live}
    assert live == set(LIVE), f'untested live: {live - set(LIVE)}, stale: {set(LIVE) - live}'


@pytest.mark.parametrize('name', sorted(LIVE))
def test_a_live_change_reaches_the_running_planner(nodes: dict[str, Any], name: str) -> None:
    node = nodes['sto_mpc']
    value, used = LIVE[name]
    expected = EXPECTED.get(name, lambda v: v)(value)
    assert used(node) != pytest.approx(expected), f'{name}: pick a value that differs'
    result = _set(node, name, value)
    assert result.successful, result.reason
    assert used(node) == pytest.approx(expected), f'{name}: set but not used'


def test_the_rate_reaches_the_budget_and_zero_speed_means_the_servo_limit(
    nodes: dict[str, Any],
) -> None:
    node = nodes['sto_mpc']
    assert _set(node, 'replan_rate_hz', 25.0).successful
    assert node.budget.config.period_s == pytest.approx(0.04)
    assert _set(node, 'joint_speed_limit_rad_s', 0.0).successful
    rig = node.rig
    servo = 0.5 * rig.servo_max_speed_rad_s * rig.pulley_radius_m / rig.cable_hole_radius_m
    assert node.planner._kparams[kn.P_SPEED_LIMIT] == pytest.approx(servo)
    buffers = node.planner._kparams, node.planner._filter32, node.planner._xi_flat
    assert _set(node, 'noise_std_rad_s2', 1.5).successful
    same = node.planner._kparams, node.planner._filter32, node.planner._xi_flat
    assert all(a is b for a, b in zip(buffers, same, strict=True)), 'buffers are kept'


def test_every_other_parameter_is_refused_with_a_reason(nodes: dict[str, Any]) -> None:
    from contiro_planner.replanner_node import PARAMS

    node = nodes['sto_mpc']
    fixed = [spec for spec in PARAMS if not spec.live]
    assert len(fixed) >= 10
    for spec in fixed:
        result = _set(node, spec.name, node.get_parameter(spec.name).value)
        assert not result.successful, f'{spec.name} accepted a live change'
        assert 'read-only' in result.reason and spec.name in result.reason, result.reason


@pytest.mark.parametrize(('key', 'name', 'value', 'why'), INVALID)
def test_an_unusable_value_is_refused_with_the_reason(
    nodes: dict[str, Any], key: str, name: str, value: object, why: str
) -> None:
    node = nodes[key]
    before = node.get_parameter(name).value
    kparams = node.planner._kparams.copy() if key == 'sto_mpc' else None
    result = _set(node, name, value)
    assert not result.successful, f'{name} = {value!r} accepted'
    assert why in result.reason, result.reason
    assert node.get_parameter(name).value == before
    if kparams is not None:
        assert np.array_equal(node.planner._kparams, kparams), 'a refused change applies nothing'


# ---------------------------------------------------------------- process level
def _params_file(tmp_path: Path, edit: Callable[[dict[str, Any]], None]) -> Path:
    doc = yaml.safe_load(REPLANNER.read_text(encoding='utf-8'))
    edit(doc['replanner']['ros__parameters'])
    path = tmp_path / 'replanner.yaml'
    path.write_text(yaml.safe_dump(doc), encoding='utf-8')
    return path


def _drop_task_kind(p: dict[str, Any]) -> None:
    del p['task']['kind']


def _wrong_type(p: dict[str, Any]) -> None:
    p['samples'] = 'many'


def _out_of_range(p: dict[str, Any]) -> None:
    p['replan_rate_hz'] = 500.0


@pytest.mark.parametrize(
    ('edit', 'named'),
    [(_wrong_type, 'samples'), (_drop_task_kind, 'task.kind'), (_out_of_range, 'replan_rate_hz')],
    ids=['wrong_type', 'missing_required', 'out_of_range'],
)
def test_a_bad_params_file_exits_2_naming_the_parameter(
    launcher: Any, tmp_path: Path, edit: Callable[[dict[str, Any]], None], named: str
) -> None:
    params = _params_file(tmp_path, edit)
    process = launcher.start('replanner', 'replanner_node', (RIG, params))
    code = process.wait(timeout_s=60.0)
    output = process.output()
    print(f'\n{named}: exit {code}: {output.strip().splitlines()[-1] if output else ""}')
    assert code == 2, output[-2000:]
    assert named in output, output[-2000:]


def test_live_rate_and_budget_changes_are_seen_on_the_outputs(launcher: Any, probe: Any) -> None:
    """replan_rate_hz 20 -> 10 Hz halves the /planner/reference rate; min_samples = samples
    pins the anytime budget at the nominal K (1024 in config/replanner.yaml), as /planner/stats
    shows."""
    from builtin_interfaces.msg import Time
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from trajectory_msgs.msg import JointTrajectory

    from contiro_planner.replanner_node import STATS_LAYOUT

    launcher.start('replanner', 'replanner_node', (RIG, REPLANNER))
    references = probe.record('/planner/reference', JointTrajectory)
    stats = probe.record('/planner/stats', Float64MultiArray)
    state = probe.publisher('/arm/state', JointState)
    assert wait_until(lambda: probe.node.count_subscribers('/arm/state') > 0, timeout_s=60.0), (
        'the replanner must subscribe to /arm/state'
    )
    clock = probe.node.get_clock()

    def feed(duration_s: float, until: Callable[[], bool] | None = None) -> None:
        """A still arm at u = (0.2, 0) rad, 100 Hz, stamped now (for ``duration_s`` or until
        ``until()`` holds)."""
        end = time.monotonic() + duration_s
        next_step = time.monotonic()
        while time.monotonic() < end and not (until is not None and until()):
            t = clock.now().nanoseconds * 1e-9
            message = JointState(name=['bend_x', 'bend_y'], position=[0.2, 0.0])
            message.velocity = [0.0, 0.0]
            sec = math.floor(t)
            message.header.stamp = Time(sec=sec, nanosec=int((t - sec) * 1e9))
            state.publish(message)
            next_step += 0.01
            time.sleep(max(0.0, next_step - time.monotonic()))

    def rate_hz(since: float) -> float:
        _, times = references.snapshot()
        t = np.array([r for r in times if r >= since])
        return (t.size - 1) / (t[-1] - t[0]) if t.size > 2 else 0.0

    def column(name: str, since: float) -> np.ndarray:
        messages, times = stats.snapshot()
        i = STATS_LAYOUT.index(name)
        return np.array([m.data[i] for m, r in zip(messages, times, strict=True) if r >= since])

    node_params = read_ros_params_yaml(REPLANNER)
    nominal, floor = int(node_params['samples']), int(node_params['min_samples'])
    feed(30.0, until=lambda: references.count() > 10)
    assert references.count() > 10, 'the replanner must plan on a fresh state'
    start = time.monotonic()
    feed(3.0)
    fast = rate_hz(start)
    result = probe.set_parameter('replanner', 'replan_rate_hz', 10.0)
    assert result.successful, result.reason
    feed(0.3)
    start = time.monotonic()
    feed(3.0)
    slow = rate_hz(start)
    floor_before = column('min_samples', 0.0)
    result = probe.set_parameter('replanner', 'min_samples', nominal)
    assert result.successful, result.reason
    feed(0.3)
    start = time.monotonic()
    feed(2.0)
    floor_after = column('min_samples', start)
    samples_after = column('samples', start)
    refused = probe.set_parameter('replanner', 'min_samples', 4096)
    print(
        f'\n/planner/reference {fast:.1f} Hz at 20 Hz, {slow:.1f} Hz at 10 Hz; stats min_samples '
        f'{sorted(set(floor_before))} -> {sorted(set(floor_after))}, samples after '
        f'{sorted(set(samples_after))}; min_samples 4096: {refused.reason}'
    )
    # generous: a loaded machine slows the timer; the change itself is 2x
    assert fast > 14.0, f'{fast:.1f} Hz at replan_rate_hz 20'
    assert 6.0 < slow < 12.0, f'{slow:.1f} Hz at replan_rate_hz 10'
    assert set(floor_before) == {float(floor)}
    assert floor_after.size >= 5 and set(floor_after) == {float(nominal)}
    assert set(samples_after) == {float(nominal)}, 'the budget may not go below its new floor'
    assert not refused.successful and 'nominal_samples' in refused.reason


def test_every_live_parameter_refuses_a_value_out_of_its_bounds(nodes: dict[str, Any]) -> None:
    from contiro_planner.replanner_node import PARAMS

    node = nodes['sto_mpc']
    for spec in (s for s in PARAMS if s.live):
        before = LIVE[spec.name][1](node)
        bad = spec.maximum * 10.0 + 1.0
        value = int(bad) if isinstance(spec.default, int) else float(bad)
        result = _set(node, spec.name, value)
        assert not result.successful, f'{spec.name} = {value!r} accepted'
        assert result.reason, f'{spec.name}: refused without a reason'
        assert LIVE[spec.name][1](node) == pytest.approx(before), f'{spec.name}: half-applied'
