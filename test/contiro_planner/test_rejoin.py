"""The replanner's rejoin after a planning gap (tasks.rejoin_reference, ReplannerNode._tick).

ROS-free: the rejoined reference starts at the given pose at rest, equals the task from the end
of the blend on and follows the task's phase (not its start). In-process node on a fake clock
(not spun; the test calls ``_on_state`` and ``_tick`` and joins the solve): a state gap longer
than ``rejoin_gap_s`` makes the next plan approach the task again from the measured pose; a
shorter one does not; /servo/output_active off after on makes the plans rejoin every 0.25 s
until it is back, and once more then.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from contiro_model.references import min_jerk
from contiro_model.rig import load_rig
from contiro_planner.tasks import ShiftedReference, rejoin_reference, task_reference

CONFIG = Path(__file__).resolve().parents[2] / 'config'
RIG = load_rig()
TASK = task_reference({'task.kind': 'o'}, RIG)


def test_rejoin_starts_at_the_pose_at_rest_and_ends_on_the_task_at_its_phase() -> None:
    base = ShiftedReference(TASK, 100.0)  # the task started at t = 100 s
    u_start = np.array([0.02, -0.01])
    rejoined = rejoin_reference(base, u_start, 107.0, 3.0, RIG)
    u, du, ddu = rejoined.sample(np.array([107.0]))
    np.testing.assert_allclose(u[0], u_start, atol=1e-12)
    np.testing.assert_allclose(du[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(ddu[0], 0.0, atol=1e-12)
    later = np.linspace(110.0, 115.0, 11)
    for got, want in zip(rejoined.sample(later), base.sample(later), strict=True):
        np.testing.assert_allclose(got, want, atol=1e-12)
    # half way: the min-jerk weight of the gap between the pose and the task's present point
    w = float(min_jerk(np.array(0.5))[0])
    u_mid = rejoined.sample(np.array([108.5]))[0][0]
    task_mid = base.sample(np.array([108.5]))[0][0]
    np.testing.assert_allclose(u_mid, u_start + w * (task_mid - u_start), atol=1e-12)


def test_a_rejoin_outside_the_bending_limit_is_refused() -> None:
    with pytest.raises(ValueError):
        rejoin_reference(ShiftedReference(TASK, 0.0), np.array([2.0, 0.0]), 1.0, 3.0, RIG)


@pytest.fixture
def node() -> Iterator[Any]:
    rclpy = pytest.importorskip('rclpy')
    from rclpy.parameter import Parameter

    from contiro_planner.replanner_node import ReplannerNode
    from contiro_ros_common.process import reserve_domain_id

    domain = reserve_domain_id()
    context = rclpy.Context()
    rclpy.init(context=context, args=[], domain_id=domain.domain_id)
    args = ['--ros-args', '--params-file', str(CONFIG / 'rig.yaml')]
    args += ['--params-file', str(CONFIG / 'replanner.yaml')]
    made = ReplannerNode(
        context=context,
        cli_args=args,
        parameter_overrides=[
            Parameter('start_delay_s', value=0.0),
            Parameter('obstacles.ids', value=['none']),
            Parameter('obstacles.radii_m', value=[0.025]),
            Parameter('obstacles.kinds', value=['sphere']),
        ],
    )
    yield made
    made.destroy_node()
    rclpy.try_shutdown(context=context)
    domain.release()


class Clock:
    def __init__(self, node: Any) -> None:
        self.node = node
        self.t = 1000.0
        node._now_s = lambda: self.t
        self.published: list[tuple[float, np.ndarray]] = []
        publish = node._publish_reference

        def spy(times: np.ndarray, u: np.ndarray, du: np.ndarray, ddu: np.ndarray) -> None:
            self.published.append((self.t, np.array(u[0])))
            publish(times, u, du, ddu)

        node._publish_reference = spy

    def state(self, u: Any) -> None:
        from sensor_msgs.msg import JointState

        message = JointState()
        message.name = ['bend_x', 'bend_y']
        message.position = [float(x) for x in u]
        message.velocity = [0.0, 0.0]
        message.header.stamp.sec, message.header.stamp.nanosec = divmod(
            round(self.t * 1e9), 1_000_000_000
        )
        self.node._on_state(message)

    def cycle(self, u: Any, dt_s: float = 0.05) -> None:
        """One replanning period: the state ``u``, a tick, the solve joined."""
        self.state(u)
        self.node._tick()
        worker = self.node._worker
        if worker is not None:
            worker.join(timeout=30.0)
            assert not worker.is_alive()
        self.t += dt_s


@pytest.mark.ros
@pytest.mark.parametrize('gap_s', [0.3, 1.5])
def test_planning_resumed_after_a_gap_rejoins_the_task_from_the_measured_pose(
    node: Any, gap_s: float
) -> None:
    clock = Clock(node)
    for _ in range(40):  # 2 s on the start-up approach from the straight pose
        clock.cycle([0.0, 0.0])
    base = node._base_reference
    assert base is not None and node._reference is base
    clock.t += gap_s  # no state meanwhile (an observer killed)
    sprung_back = np.array([0.01, 0.0])  # the limp arm sprang back meanwhile
    resumed = clock.t
    clock.cycle(sprung_back)
    rejoins = node.diagnostics.counters['rejoins']
    task_now = base.sample(np.array([resumed]))[0][0]
    if gap_s < node.p['rejoin_gap_s']:
        assert rejoins == 0
        assert node._reference is base
        return
    assert rejoins == 1
    assert node._reference is not base
    # the new reference starts where the arm is, at rest; the plan starts there too
    np.testing.assert_allclose(node._reference.sample(np.array([resumed]))[0][0], sprung_back)
    assert np.linalg.norm(task_now - sprung_back) > 0.2  # far from the task's present point
    assert np.linalg.norm(clock.published[-1][1] - sprung_back) < 1e-3
    # and it is the task itself again after blend_s
    after = resumed + node.p['blend_s'] + 0.5
    np.testing.assert_allclose(
        node._reference.sample(np.array([after]))[0], base.sample(np.array([after]))[0]
    )


def _output(node: Any, active: bool) -> None:
    from std_msgs.msg import Bool

    node._on_output_active(Bool(data=active))


@pytest.mark.ros
def test_plans_rejoin_while_the_servo_output_is_off_and_once_it_is_back(node: Any) -> None:
    clock = Clock(node)
    _output(node, False)  # the bridge's latched false at start: not a loss
    for _ in range(10):
        clock.cycle([0.0, 0.0])
    _output(node, True)
    for _ in range(30):
        clock.cycle([0.0, 0.0])
    base = node._base_reference
    assert node.diagnostics.counters['rejoins'] == 0 and node._reference is base
    _output(node, False)  # e-stop, command timeout: the limp arm springs back
    rejoined_at = []
    for k in range(20):  # 1 s off: a rejoin every REJOIN_OFF_PERIOD_S (0.25 s), from the pose
        u = np.array([0.01 * k, 0.0])
        before = node.diagnostics.counters['rejoins']
        clock.cycle(u)
        if node.diagnostics.counters['rejoins'] > before:
            rejoined_at.append(k)
            assert np.linalg.norm(clock.published[-1][1] - u) < 1e-3
    assert rejoined_at[0] == 0 and len(rejoined_at) in (3, 4), rejoined_at
    assert all(5 <= b - a <= 6 for a, b in itertools.pairwise(rejoined_at)), rejoined_at
    _output(node, True)
    back = np.array([0.05, 0.01])
    count = node.diagnostics.counters['rejoins']
    clock.cycle(back)  # the first plan after it is back rejoins from the pose then
    assert node.diagnostics.counters['rejoins'] == count + 1
    assert np.linalg.norm(clock.published[-1][1] - back) < 1e-3
    for _ in range(5):
        clock.cycle(back)
    assert node.diagnostics.counters['rejoins'] == count + 1
    rejoined = node._reference
    after = clock.t + node.p['blend_s']
    np.testing.assert_allclose(
        rejoined.sample(np.array([after]))[0], base.sample(np.array([after]))[0]
    )


def _stamped(message: Any, t_s: float) -> Any:
    message.header.stamp.sec, message.header.stamp.nanosec = divmod(round(t_s * 1e9), 1_000_000_000)
    return message


@pytest.mark.ros
def test_an_older_state_or_obstacle_estimate_never_replaces_the_newer_one(node: Any) -> None:
    """A late copy (the flood case) of an older /arm/state or of one obstacle's older estimate is
    dropped unparsed; another obstacle's estimates are judged on their own."""
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState

    clock = Clock(node)

    def state(u: tuple[float, float], t_s: float) -> None:
        message = JointState(name=['bend_x', 'bend_y'], position=list(u), velocity=[0.0, 0.0])
        node._on_state(_stamped(message, t_s))

    def obstacle(name: str, x_m: float, t_s: float) -> None:
        message = Odometry(child_frame_id=name)
        message.pose.pose.position.x, message.pose.pose.position.z = x_m, 0.5
        node._on_obstacle(_stamped(message, t_s))

    state((0.1, 0.0), clock.t)
    state((0.5, 0.0), clock.t - 0.1)  # overtaken in delivery
    state((0.5, 0.0), clock.t)  # a duplicate stamp
    np.testing.assert_allclose(node._state[1], [0.1, 0.0])
    assert node.diagnostics.counters['state_not_newer'] == 2
    obstacle('slider_0', 0.1, clock.t)
    obstacle('slider_0', 0.3, clock.t - 0.1)
    obstacle('camera_0', 0.2, clock.t - 0.1)  # its own first estimate: taken
    assert node._obstacles['slider_0'][1].position_m[0] == pytest.approx(0.1)
    assert node._obstacles['camera_0'][1].position_m[0] == pytest.approx(0.2)
    assert node.diagnostics.counters['obstacle_not_newer'] == 1
    state((0.2, 0.0), clock.t - 5.0)  # a new time base (a looping bag): taken
    np.testing.assert_allclose(node._state[1], [0.2, 0.0])
