"""replanner_node as a real process against the mock (topic interface): plans at the replanning
rate, well-formed references, bad inputs refused and counted, an impossible task refused."""

from __future__ import annotations

import itertools
import math
import time
from pathlib import Path

import numpy as np
import pytest

from contiro_model.rig import load_rig, read_ros_params_yaml
from contiro_ros_common.process import wait_until

CONFIG = Path(__file__).resolve().parents[2] / 'config'


def diagnostics_value(recording, name: str, key: str) -> str | None:
    for message in reversed(recording.snapshot()[0]):
        for status in message.status:
            if name in status.name:
                for kv in status.values:
                    if kv.key == key:
                        return kv.value
    return None


def _start_the_mock_as_the_planners_inputs(launcher, probe, tmp_path, relay):  # type: ignore[no-untyped-def]
    """The topic-mode mock, its truth relayed as the planner's inputs: /mock/arm_state as
    /arm/state while ``relay['on']``, /mock/obstacles as /obstacles/odom. Returns the
    /arm/state publisher (for the test's own messages)."""
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState

    state_out = probe.publisher('/arm/state', JointState)
    obstacles_out = probe.publisher('/obstacles/odom', Odometry)

    def forward_state(message: JointState) -> None:
        if relay['on']:
            state_out.publish(message)

    probe.node.create_subscription(JointState, '/mock/arm_state', forward_state, 10)
    probe.node.create_subscription(Odometry, '/mock/obstacles', obstacles_out.publish, 10)
    launcher.start(
        'mock_hardware',
        'mock_hardware_node',
        (CONFIG / 'rig.yaml', CONFIG / 'mock_hardware.yaml'),
        {'interface': 'topics', 'device_dir': str(tmp_path / 'dev')},
    )
    return state_out


@pytest.mark.ros
def test_replanner_plans_and_refuses_bad_input(launcher, probe, tmp_path: Path) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from trajectory_msgs.msg import JointTrajectory

    relay = {'on': True}
    references = probe.record('/planner/reference', JointTrajectory)
    stats = probe.record('/planner/stats', Float64MultiArray)
    diagnostics = probe.record('/diagnostics', DiagnosticArray)
    state_out = _start_the_mock_as_the_planners_inputs(launcher, probe, tmp_path, relay)
    launcher.start('replanner', 'replanner_node', (CONFIG / 'rig.yaml', CONFIG / 'replanner.yaml'))
    assert wait_until(lambda: references.count() >= 40, timeout_s=60.0)
    messages, times = references.snapshot()
    recent = times[-30:]
    assert (len(recent) - 1) / (recent[-1] - recent[0]) >= 10.0, 'replanning below 10 Hz'
    # N and dt as the node resolves them: its YAML, else the rig's paper values
    values = read_ros_params_yaml(CONFIG / 'replanner.yaml')
    rig = load_rig()
    steps = int(values.get('horizon_steps', 0)) or rig.mpc_horizon_steps
    horizon_s = steps * (float(values.get('step_s', 0.0)) or rig.mpc_step_s)
    spans = []
    for message in messages:
        assert message.joint_names == ['bend_x', 'bend_y']
        offsets = [p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in message.points]
        assert 2 <= len(offsets) <= steps + 1  # at most N + 1 knots
        assert offsets[0] == pytest.approx(0.0, abs=1e-6), 'every plan starts now'
        assert all(b > a for a, b in itertools.pairwise(offsets))
        assert offsets[-1] <= horizon_s + 1e-6  # N dt
        spans.append(offsets[-1])
        for point in message.points:
            values = list(point.positions) + list(point.velocities) + list(point.accelerations)
            assert len(values) == 6 and all(math.isfinite(v) for v in values)
            assert math.hypot(*point.positions) <= math.pi / 2
    # Plans are published from their publish time on: a fresh solve loses only its solve time.
    assert sorted(spans)[len(spans) // 2] > 0.7 * horizon_s, (
        'plans should cover most of the horizon'
    )
    stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in messages]
    assert all(b >= a for a, b in itertools.pairwise(stamps)), 'references never go back in time'
    last = stats.last()
    assert last.data[4] == 1.0, 'the plan should be feasible'
    # the layout travels with the message; the anytime budget of the solve is within its limits
    from contiro_planner.replanner_node import STATS_LAYOUT

    layout = dict(zip(STATS_LAYOUT, last.data, strict=True))
    assert last.layout.dim[0].label == ','.join(STATS_LAYOUT)
    node_params = read_ros_params_yaml(CONFIG / 'replanner.yaml')
    nominal = int(node_params.get('samples', 1024))
    floor = int(node_params.get('min_samples', 128))
    assert layout['min_samples'] == floor
    assert floor <= layout['samples'] <= nominal
    assert layout['iterations'] >= 1

    # Non-finite state: refused and counted. (The relay pauses: /arm/state is keep-last-1, so a
    # bad sample interleaved with 100 Hz good ones may be superseded before delivery.)
    relay['on'] = False
    bad = JointState(name=['bend_x', 'bend_y'], position=[math.nan, 0.0], velocity=[0.0, 0.0])
    for _ in range(3):
        state_out.publish(bad)
        time.sleep(0.1)
    assert wait_until(
        lambda: int(diagnostics_value(diagnostics, 'replanner', 'state_rejected') or 0) >= 3,
        timeout_s=10.0,
    )
    # Without fresh state the planner stops planning (the controller then holds).
    time.sleep(0.5)
    count = references.count()
    time.sleep(0.5)
    assert references.count() == count, 'no plans from a stale state'


@pytest.mark.ros
def test_a_task_outside_the_workspace_is_refused_at_start(launcher) -> None:
    process = launcher.start(
        'replanner',
        'replanner_node',
        (CONFIG / 'rig.yaml', CONFIG / 'replanner.yaml'),
        {'task.o_radius_m': 0.4},
    )
    assert process.wait(timeout_s=30.0) == 2
    assert 'task reference refused' in process.output()


@pytest.mark.ros
@pytest.mark.slow
def test_a_fixed_plan_stamp_charges_each_plan_its_solve_time(launcher, probe, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """plan_stamp fixed: each plan is stamped its cycle's start + fixed_solve_time_s, ahead of
    when it is published (the controller follows the previous plan until then)."""
    from trajectory_msgs.msg import JointTrajectory

    charge_s = 0.2
    references = probe.record('/planner/reference', JointTrajectory)
    _start_the_mock_as_the_planners_inputs(launcher, probe, tmp_path, {'on': True})
    launcher.start(
        'replanner',
        'replanner_node',
        (CONFIG / 'rig.yaml', CONFIG / 'replanner.yaml'),
        {'plan_stamp': 'fixed', 'fixed_solve_time_s': charge_s},
    )
    assert wait_until(lambda: references.count() >= 30, timeout_s=60.0)
    messages, times = references.snapshot()
    to_system_s = time.time() - time.monotonic()  # the probe's receipt times are monotonic
    stamps = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in messages])
    ahead = (stamps - (np.array(times) + to_system_s))[5:]
    print(f'stamp - receipt: {ahead.min():.3f} .. {ahead.max():.3f} s (charge {charge_s} s)')
    # ahead by the charge less the solve and the delivery (a few ms), never by more
    assert np.all(ahead <= charge_s + 0.005), ahead
    assert np.median(ahead) >= charge_s - 0.05, ahead
