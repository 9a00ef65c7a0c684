"""Replay regression on the shipped mock bag (test/data/replay_bag, scripts/make_replay_bag.py).

The observer, replanner and controller run as real processes on the bag's sensor topics (sim
time from the bag); their outputs must reproduce the recorded ones within the tolerances of
contiro_bringup.replay.Tolerances. A wrong observer gain and a wrong controller parameter must
make the comparison fail. Regenerate the bag (scripts/make_replay_bag.py) after an intended
change of the nodes' behaviour or of their config YAMLs.
"""

from __future__ import annotations

from pathlib import Path

import pytest

BAG = Path(__file__).resolve().parents[1] / 'data' / 'replay_bag'


def test_shipped_bag_has_inputs_and_outputs() -> None:
    from contiro_bringup.bag import bag_info
    from contiro_bringup.replay import INPUT_TOPICS, OUTPUT_TOPICS

    info = bag_info(BAG)
    assert set(info['topics']) == set(INPUT_TOPICS) | set(OUTPUT_TOPICS)
    assert all(topic.count > 0 for topic in info['topics'].values())
    assert 5.0 < info['duration_s'] < 12.0
    assert sum(p.stat().st_size for p in BAG.iterdir()) < 1_000_000


def test_node_topics_plays_only_what_the_set_does_not_produce() -> None:
    from contiro_bringup.replay import node_topics

    inputs, outputs = node_topics(('observer', 'replanner', 'controller'))
    assert '/arm/state' not in inputs and '/arm/state' in outputs
    assert '/tip/imu' in inputs and '/servo/command' in outputs
    inputs, outputs = node_topics(('controller',))
    assert set(inputs) == {'/arm/state', '/planner/reference', '/tip/imu', '/servo/joint_states'}
    assert outputs == ('/servo/command',)
    with pytest.raises(ValueError, match='subset'):
        node_topics(('mock_hardware',))


# The observer and the planner + controller are replayed separately: each replay then has the
# CPU to itself (on a loaded machine the observer otherwise loses best-effort sensor samples),
# and the replanner and controller see exactly the recorded /arm/state and /obstacles/odom.
@pytest.mark.ros
def test_observer_reproduces_recorded_estimates(tmp_path: Path) -> None:
    from contiro_bringup.replay import replay_regression

    report = replay_regression(BAG, nodes=('observer',), work_dir=tmp_path)
    print(report.summary())
    assert set(report.comparisons) == {
        '/arm/state position',
        '/arm/state velocity',
        '/obstacles/odom position',
        '/obstacles/odom velocity',
    }
    assert report.passed, report.summary()
    # the observer's arm state is reproduced bit for bit where it saw the same samples
    assert report.comparisons['/arm/state position'].exact_fraction >= 0.9


@pytest.mark.ros
def test_planner_and_controller_reproduce_recorded_outputs(tmp_path: Path) -> None:
    from contiro_bringup.replay import replay_regression

    report = replay_regression(BAG, nodes=('replanner', 'controller'), work_dir=tmp_path)
    print(report.summary())
    assert set(report.comparisons) == {'/planner/reference', '/servo/command position'}
    assert report.passed, report.summary()


@pytest.mark.ros
def test_wrong_observer_gain_fails_the_comparison(tmp_path: Path) -> None:
    from contiro_bringup.replay import replay_regression

    report = replay_regression(
        BAG,
        nodes=('observer',),
        overrides={'observer': {'arm.lipschitz_bound_rad_s2': 80.0}},  # config: 20
        work_dir=tmp_path,
        duration_s=4.0,  # hold, then the blend onto the task: the arm moves from 1 s on
    )
    print(report.summary())
    assert not report.passed
    assert '/arm/state velocity' in report.failures()
    # only the states at rest (before the task starts) stay equal
    assert report.comparisons['/arm/state velocity'].exact_fraction < 0.9


@pytest.mark.ros
def test_wrong_controller_parameter_fails_the_comparison(tmp_path: Path) -> None:
    """The controller alone on the recorded /arm/state, /planner/reference and /tip/imu."""
    from contiro_bringup.replay import replay_regression

    # the commands are compared up to 1.0 s (Tolerances.command_until_s): replay 1.3 s
    report = replay_regression(
        BAG,
        nodes=('controller',),
        overrides={'controller': {'cables_preloaded': False}},  # config: true (the mock's cables)
        work_dir=tmp_path,
        duration_s=1.3,
    )
    print(report.summary())
    assert report.failures() == ['/servo/command position']
