"""observer_node parameters (issue 13, case 7).

In-process (nodes in a private rclpy context, nothing spinning, no processes): every live
parameter set to a new valid value is accepted and the value the running estimators, selector
or timers use changes (read from them, not from the parameter store); every other parameter is
refused with a reason; invalid values are refused with a reason. Process level: a params YAML
with a wrong type, a missing required value or an out-of-range value makes the node exit 2
naming the parameter; a live rate change is seen on /obstacles/odom.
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

from contiro_ros_common.process import wait_until

CONFIG = Path(__file__).resolve().parents[2] / 'config'
RIG = CONFIG / 'rig.yaml'
OBSERVER = CONFIG / 'observer.yaml'

pytestmark = pytest.mark.ros


@pytest.fixture(scope='module')
def nodes() -> Iterator[dict[str, Any]]:
    """One observer per configuration the live parameters need (each kind, the blend)."""
    import rclpy
    from rclpy.parameter import Parameter

    from contiro_perception.observer_node import ObserverNode
    from contiro_ros_common.process import reserve_domain_id

    # A domain of their own: the process-level tests below start a node of the same name.
    domain = reserve_domain_id()
    context = rclpy.Context()
    rclpy.init(context=context, args=[], domain_id=domain.domain_id)
    made: dict[str, Any] = {}
    base = ['--ros-args', '--params-file', str(RIG), '--params-file', str(OBSERVER)]
    for key, name, value in (
        ('super_twisting', 'estimator', 'super_twisting'),
        ('kalman', 'estimator', 'kalman'),
        ('finite_difference', 'estimator', 'finite_difference'),
        ('blend', 'arm.source', 'blend'),
    ):
        made[key] = ObserverNode(
            context=context,
            cli_args=base,
            parameter_overrides=[Parameter(name, value=value)],
        )
        assert made[key].get_parameter(name).value == value
    yield made
    for node in made.values():
        node.destroy_node()
    rclpy.try_shutdown(context=context)
    domain.release()


def _static(node: Any) -> Any:
    return next(t.estimator for t in node.tracks if t.rail is None)


def _dynamic(node: Any) -> Any:
    return next(t.estimator for t in node.tracks if t.rail is not None)


def _period_hz(timer: Any) -> float:
    return 1e9 / timer.timer_period_ns


# name -> (node key, new value, what the running node uses)
Reader = Callable[[Any], object]
LIVE: dict[str, tuple[str, object, Reader]] = {
    'publish_rate_hz': ('super_twisting', 25.0, lambda n: _period_hz(n._timer)),
    'markers_rate_hz': ('super_twisting', 2.0, lambda n: _period_hz(n._markers_timer)),
    'stale_timeout_s': ('super_twisting', 0.3, lambda n: n._stale_timeout_s),
    'max_future_s': ('super_twisting', 0.05, lambda n: n._max_future_s),
    'obstacle_timeout_s': ('super_twisting', 1.0, lambda n: n._obstacle_timeout_s),
    'input_timeout_s': ('super_twisting', 0.4, lambda n: n.watch.timeout_s),
    'obstacles.cylinder_height_m': ('super_twisting', 0.4, lambda n: n._cylinder_height_m),
    'camera.noise_m': (
        'super_twisting',
        0.005,
        lambda n: math.sqrt(n.tracks[0].camera_var_m2[0]),
    ),
    'sonar.association_gate_chi2': ('super_twisting', 9.0, lambda n: n._association_gate),
    'gate_chi2': ('super_twisting', 16.0, lambda n: _dynamic(n).gate_chi2),
    'max_consecutive_rejections': (
        'super_twisting',
        3,
        lambda n: _static(n).max_consecutive_rejections,
    ),
    'initial_velocity_std_m_s': (
        'super_twisting',
        0.2,
        lambda n: _dynamic(n)._residuals.initial_velocity_std_m_s,
    ),
    'max_coast_s': ('super_twisting', 10.0, lambda n: _dynamic(n).max_coast_s),
    'coast_accel_psd_m2_s3': ('super_twisting', 1e-3, lambda n: _static(n).accel_psd_m2_s3),
    'residual_tau_s': ('finite_difference', 0.2, lambda n: _dynamic(n)._residuals.tau_s),
    'velocity_std_floor_m_s': (
        'super_twisting',
        1e-3,
        lambda n: _dynamic(n)._residuals.velocity_std_floor_m_s,
    ),
    'super_twisting.lipschitz_bound_m_s2': (
        'super_twisting',
        0.5,
        lambda n: _dynamic(n).differentiator.lambda2[0] / 1.1,
    ),
    'super_twisting.static_lipschitz_bound_m_s2': (
        'super_twisting',
        0.05,
        lambda n: _static(n).differentiator.lambda2[0] / 1.1,
    ),
    'kalman.accel_psd_m2_s3': ('kalman', 2e-3, lambda n: _dynamic(n).accel_psd_m2_s3),
    'kalman.static_accel_psd_m2_s3': ('kalman', 2e-6, lambda n: _static(n).accel_psd_m2_s3),
    'finite_difference.cutoff_hz': ('finite_difference', 2.0, lambda n: _dynamic(n).cutoff_hz),
    'finite_difference.static_cutoff_hz': (
        'finite_difference',
        0.2,
        lambda n: _static(n).cutoff_hz,
    ),
    'arm.encoder_weight': ('blend', 0.8, lambda n: n.arm.encoder_weight),
    'arm.imu_weight': ('super_twisting', 0.1, lambda n: n.arm.imu_weight),
    'arm.lipschitz_bound_rad_s2': (
        'super_twisting',
        10.0,
        lambda n: n.arm.lipschitz_gains[1][0] / 1.1,
    ),
    'arm.encoder_pulley_radius_m': (
        'super_twisting',
        0.02,
        lambda n: n.arm.encoder_scale * n.rig.pulley_radius_m,
    ),
    'arm.encoder_offsets_rad': (
        'super_twisting',
        [0.01, 0.0, -0.01, 0.0],
        lambda n: list(n.arm.encoder_offsets_rad),
    ),
    'arm.max_source_age_s': ('super_twisting', 0.1, lambda n: n.arm.max_source_age_s),
    'arm.fallback_timeout_s': ('super_twisting', 0.2, lambda n: n.selector.fallback_timeout_s),
    'arm.max_coast_s': ('super_twisting', 0.1, lambda n: n.arm.max_coast_s),
    'arm.max_publish_coast_s': ('super_twisting', 0.3, lambda n: n._max_publish_coast_s),
}

# live values the node cannot use: (node key, name, value, words of the reason)
INVALID = [
    ('super_twisting', 'publish_rate_hz', 0.5, 'range'),
    ('super_twisting', 'gate_chi2', math.nan, 'range'),
    ('super_twisting', 'camera.noise_m', 2.0, 'range'),
    ('super_twisting', 'arm.encoder_offsets_rad', [0.0, 0.0], '4 values'),
    ('super_twisting', 'arm.encoder_offsets_rad', [0.0, math.inf, 0.0, 0.0], 'finite'),
    ('super_twisting', 'kalman.accel_psd_m2_s3', 1e-3, 'runs super_twisting'),
    ('kalman', 'super_twisting.lipschitz_bound_m_s2', 0.5, 'runs kalman'),
    ('kalman', 'coast_accel_psd_m2_s3', 1e-3, 'runs kalman'),
    ('super_twisting', 'finite_difference.cutoff_hz', 2.0, 'runs super_twisting'),
    ('super_twisting', 'arm.encoder_weight', 0.5, 'blend'),
]


def _set(node: Any, name: str, value: object) -> Any:
    from rclpy.parameter import Parameter

    return node.set_parameters([Parameter(name, value=value)])[0]


def test_every_live_parameter_has_a_case() -> None:
    from contiro_perception.observer_node import PARAMS

    live = {spec.name for spec in PARAMS if spec.live}
    assert live == set(LIVE), f'untested live: {live - set(LIVE)}, stale: {set(LIVE) - live}'


@pytest.mark.parametrize('name', sorted(LIVE))
def test_a_live_change_reaches_the_running_core(nodes: dict[str, Any], name: str) -> None:
    key, value, used = LIVE[name]
    node = nodes[key]
    before = used(node)
    assert before != pytest.approx(value), f'{name}: pick a value that differs'
    result = _set(node, name, value)
    assert result.successful, result.reason
    assert used(node) == pytest.approx(value), f'{name}: set but not used'
    assert node.get_parameter(name).value == pytest.approx(value)


def test_a_live_change_keeps_the_estimates(nodes: dict[str, Any]) -> None:
    node = nodes['kalman']
    est = _dynamic(node)
    for k in range(5):
        est.update(0.1 * k, np.array([0.1, 0.01 * k, 0.55]), np.full(3, 1e-6))
    before = est.state
    assert _set(node, 'gate_chi2', 12.0).successful
    after = est.state
    assert np.array_equal(before.position_m, after.position_m)
    assert est.stats.accepted == 5 and est.gate_chi2 == 12.0
    assert node._imu_subscription is None or node.arm.imu_weight > 0.0


def test_imu_weight_above_zero_subscribes_to_the_imu(nodes: dict[str, Any]) -> None:
    node = nodes['finite_difference']
    assert node._imu_subscription is None
    assert _set(node, 'arm.imu_weight', 0.2).successful
    assert node._imu_subscription is not None and node.arm.imu_weight == 0.2


def test_every_other_parameter_is_refused_with_a_reason(nodes: dict[str, Any]) -> None:
    from contiro_perception.observer_node import PARAMS

    node = nodes['super_twisting']
    fixed = [spec for spec in PARAMS if not spec.live]
    assert len(fixed) >= 10
    for spec in fixed:
        before = node.get_parameter(spec.name).value
        result = _set(node, spec.name, before)
        assert not result.successful, f'{spec.name} accepted a live change'
        assert 'read-only' in result.reason and spec.name in result.reason, result.reason
    assert node.kind == 'super_twisting'


@pytest.mark.parametrize(('key', 'name', 'value', 'why'), INVALID)
def test_an_unusable_value_is_refused_with_the_reason(
    nodes: dict[str, Any], key: str, name: str, value: object, why: str
) -> None:
    node = nodes[key]
    before = node.get_parameter(name).value
    result = _set(node, name, value)
    assert not result.successful, f'{name} = {value!r} accepted'
    assert why in result.reason, result.reason
    assert node.get_parameter(name).value == before


# ---------------------------------------------------------------- process level
def _params_file(tmp_path: Path, edit: Callable[[dict[str, Any]], None]) -> Path:
    doc = yaml.safe_load(OBSERVER.read_text(encoding='utf-8'))
    edit(doc['observer']['ros__parameters'])
    path = tmp_path / 'observer.yaml'
    path.write_text(yaml.safe_dump(doc), encoding='utf-8')
    return path


def _drop_ids(p: dict[str, Any]) -> None:
    del p['obstacles']['ids']


def _wrong_type(p: dict[str, Any]) -> None:
    p['gate_chi2'] = 'wide'


def _out_of_range(p: dict[str, Any]) -> None:
    p['publish_rate_hz'] = 1000.0


@pytest.mark.parametrize(
    ('edit', 'named'),
    [
        (_wrong_type, 'gate_chi2'),
        (_drop_ids, 'obstacles.ids'),
        (_out_of_range, 'publish_rate_hz'),
    ],
    ids=['wrong_type', 'missing_required', 'out_of_range'],
)
def test_a_bad_params_file_exits_2_naming_the_parameter(
    launcher: Any, tmp_path: Path, edit: Callable[[dict[str, Any]], None], named: str
) -> None:
    params = _params_file(tmp_path, edit)
    process = launcher.start('observer', 'observer_node', (RIG, params))
    code = process.wait(timeout_s=60.0)
    output = process.output()
    print(f'\n{named}: exit {code}: {output.strip().splitlines()[-1] if output else ""}')
    assert code == 2, output[-2000:]
    assert named in output, output[-2000:]


def _stamp(t_s: float) -> Any:
    from builtin_interfaces.msg import Time

    sec = math.floor(t_s)
    return Time(sec=sec, nanosec=int((t_s - sec) * 1e9))


def test_a_live_rate_and_gate_change_is_seen_on_the_output(launcher: Any, probe: Any) -> None:
    """publish_rate_hz 50 -> 10 Hz changes the /obstacles/odom rate; a tight gate_chi2 makes
    the same camera jitter count as gate rejections."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import TransformStamped
    from nav_msgs.msg import Odometry

    from contiro_ros_common.conversions import obstacle_detection

    launcher.start('observer', 'observer_node', (RIG, OBSERVER))
    odom = probe.record('/obstacles/odom', Odometry)
    diagnostics = probe.record('/diagnostics', DiagnosticArray)
    cam = probe.publisher('/camera/obstacles', TransformStamped)
    assert wait_until(
        lambda: probe.node.count_subscribers('/camera/obstacles') > 0, timeout_s=30.0
    ), 'the observer must subscribe to the camera'
    clock = probe.node.get_clock()
    rng = np.random.default_rng(1)

    def feed(duration_s: float) -> None:
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            centre = [0.26 + float(v) for v in rng.normal(0.0, 0.002, 3)]
            cam.publish(
                obstacle_detection(_stamp(clock.now().nanoseconds * 1e-9), 'static_0', centre)
            )
            time.sleep(1.0 / 30.0)

    def rate_hz(since: float) -> float:
        _, times = odom.snapshot()
        t = np.array([r for r in times if r >= since])
        return (t.size - 1) / (t[-1] - t[0]) if t.size > 2 else 0.0

    def gate_rejections() -> int:
        for array in reversed(diagnostics.snapshot()[0]):
            for status in array.status:
                if status.hardware_id == 'observer':
                    values = {kv.key: kv.value for kv in status.values}
                    return int(values.get('camera_rejected_gate', '0'))
        return 0

    feed(2.0)
    start = time.monotonic()
    feed(3.0)
    fast = rate_hz(start)
    result = probe.set_parameter('observer', 'publish_rate_hz', 10.0)
    assert result.successful, result.reason
    time.sleep(0.2)
    start = time.monotonic()
    feed(3.0)
    slow = rate_hz(start)
    before = gate_rejections()
    result = probe.set_parameter('observer', 'gate_chi2', 0.1)  # a 0.2-sigma gate: most rejected
    assert result.successful, result.reason
    feed(2.5)
    after = gate_rejections()
    refused = probe.set_parameter('observer', 'estimator', 'kalman')
    print(
        f'\n/obstacles/odom static_0 {fast:.1f} Hz at 50 Hz, {slow:.1f} Hz at 10 Hz; '
        f'gate rejections {before} -> {after}; estimator change: {refused.reason}'
    )
    # generous: a loaded machine slows the 50 Hz timer; the change itself is 5x
    assert fast > 25.0, f'{fast:.1f} Hz at publish_rate_hz 50'
    assert 6.0 < slow < 13.0, f'{slow:.1f} Hz at publish_rate_hz 10'
    assert after >= before + 10, f'a tight gate must reject: {before} -> {after}'
    assert not refused.successful and 'read-only' in refused.reason


def _beyond(spec: Any) -> object:
    """A value of the right type outside the spec's bounds (or of the wrong length)."""
    if isinstance(spec.default, list):
        return spec.default[:-1]
    bad = spec.maximum * 10.0 + 1.0
    return int(bad) if isinstance(spec.default, int) else float(bad)


def test_every_live_parameter_refuses_a_value_out_of_its_bounds(nodes: dict[str, Any]) -> None:
    from contiro_perception.observer_node import PARAMS

    for spec in (s for s in PARAMS if s.live):
        key = LIVE[spec.name][0]
        node = nodes[key]
        before = LIVE[spec.name][2](node)
        value = _beyond(spec)
        result = _set(node, spec.name, value)
        assert not result.successful, f'{spec.name} = {value!r} accepted'
        assert result.reason, f'{spec.name}: refused without a reason'
        assert LIVE[spec.name][2](node) == pytest.approx(before), f'{spec.name}: half-applied'
