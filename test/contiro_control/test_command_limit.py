"""ServoCommandLimiter (ROS-free): the encoder-range clamp and the slew limit of /servo/command."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contiro_control.command_limit import (
    POSITION_MAX_RAD,
    POSITION_MIN_RAD,
    RESTART_GAP_S,
    ServoCommandLimiter,
    limit_commands_into,
)
from contiro_drivers import dynamixel_units as du

DT = 0.01
angle = st.floats(-4.0, 4.0, allow_nan=False)
targets = st.lists(st.lists(angle, min_size=4, max_size=4), min_size=1, max_size=60)


def _run(limiter: ServoCommandLimiter, sequence: list[list[float]], t0: float = 10.0) -> np.ndarray:
    out = []
    for k, target in enumerate(sequence):
        command = np.array(target, dtype=np.float64)
        limiter.apply(command, t0 + k * DT)
        out.append(command.copy())
    return np.array(out)


def test_the_range_is_inside_what_the_bridge_encodes() -> None:
    """Both Dynamixel protocols' Goal Position conversions (strict: they raise outside 0..4095)
    take the clamped extremes; pi itself they do not."""
    for convert in (du.p1_rad_to_goal_position_raw, du.p2_rad_to_goal_position_raw):
        raw = convert(np.array([POSITION_MIN_RAD, POSITION_MAX_RAD]))
        assert int(raw.min()) >= 0 and int(raw.max()) <= 4095
        with pytest.raises(ValueError):
            convert(np.array([math.pi]))


@settings(max_examples=200, deadline=None)
@given(
    sequence=targets,
    present=st.lists(st.floats(-math.pi, math.pi - 1e-3), min_size=4, max_size=4),
    slew=st.floats(0.1, 20.0),
)
def test_never_faster_than_the_limit_inside_the_range_from_the_present_angle(
    sequence: list[list[float]], present: list[float], slew: float
) -> None:
    limiter = ServoCommandLimiter(4, slew, DT)
    limiter.set_present(np.array(present), 10.0)
    out = _run(limiter, sequence, t0=10.0)
    start = np.clip(present, POSITION_MIN_RAD, POSITION_MAX_RAD)
    # the first command is one step (one period) from the present angle
    assert np.all(np.abs(out[0] - start) <= slew * DT + 1e-12)
    assert np.all(np.abs(np.diff(out, axis=0)) <= slew * DT + 1e-12)
    assert np.all(out >= POSITION_MIN_RAD) and np.all(out <= POSITION_MAX_RAD)
    assert limiter.started_from_present


@settings(max_examples=100, deadline=None)
@given(
    target=st.lists(angle, min_size=4, max_size=4),
    present=st.lists(st.floats(-math.pi, math.pi - 1e-3), min_size=4, max_size=4),
    slew=st.floats(0.5, 10.0),
)
def test_reaches_a_constant_target_in_distance_over_the_limit(
    target: list[float], present: list[float], slew: float
) -> None:
    limiter = ServoCommandLimiter(4, slew, DT)
    limiter.set_present(np.array(present), 10.0)
    goal = np.clip(target, POSITION_MIN_RAD, POSITION_MAX_RAD)
    start = np.clip(present, POSITION_MIN_RAD, POSITION_MAX_RAD)
    cycles = math.ceil(float(np.max(np.abs(goal - start))) / (slew * DT) + 1e-9)
    out = _run(limiter, [target] * (cycles + 1))
    np.testing.assert_allclose(out[max(cycles - 1, 0)], goal, atol=1e-9)
    np.testing.assert_allclose(out[-1], goal, atol=1e-12)
    if cycles > 2:  # it did not get there earlier than the limit allows
        assert float(np.max(np.abs(out[cycles - 3] - goal))) > 0.0


def test_without_present_angles_it_starts_at_the_first_target_then_slews() -> None:
    limiter = ServoCommandLimiter(4, 4.0, DT)
    hold = np.array([0.3, -0.2, 3.5, -3.5])
    out = _run(limiter, [hold.tolist(), [0.8, -0.2, 3.5, -3.5]])
    np.testing.assert_allclose(out[0], np.clip(hold, POSITION_MIN_RAD, POSITION_MAX_RAD))
    assert not limiter.started_from_present
    assert out[1][0] == pytest.approx(0.3 + 4.0 * DT)
    assert limiter.clamped == 2 and limiter.slewed == 1 and limiter.commands == 2


def test_stale_present_angles_are_not_used() -> None:
    limiter = ServoCommandLimiter(4, 4.0, DT, present_timeout_s=0.1)
    limiter.set_present(np.full(4, 1.0), 10.0)
    command = np.zeros(4)
    limiter.apply(command, 10.2)
    assert not limiter.started_from_present
    np.testing.assert_array_equal(command, np.zeros(4))
    # a non-finite or mis-sized reading is ignored
    limiter.set_present(np.array([0.5, math.nan, 0.0, 0.0]), 10.2)
    limiter.set_present(np.zeros(3), 10.2)
    assert limiter.present_s == 10.0


def test_restart_and_a_gap_start_from_the_present_angles_again() -> None:
    limiter = ServoCommandLimiter(4, 2.0, DT)
    limiter.set_present(np.zeros(4), 10.0)
    out = _run(limiter, [[1.0] * 4] * 10, t0=10.0)
    assert out[-1][0] == pytest.approx(10 * 2.0 * DT)
    # the output restarts (gate, input loss): from the present angles, not the last command
    limiter.restart()
    limiter.set_present(np.full(4, -0.5), 10.1)
    command = np.full(4, 1.0)
    limiter.apply(command, 10.1)
    np.testing.assert_allclose(command, -0.5 + 2.0 * DT)
    assert limiter.starts == 2
    # nothing sent for longer than RESTART_GAP_S (e-stop, inputs lost): a restart too
    t = 10.1 + RESTART_GAP_S + 0.05
    limiter.set_present(np.full(4, 0.7), t)
    command = np.full(4, 1.0)
    limiter.apply(command, t)
    np.testing.assert_allclose(command, 0.7 + 2.0 * DT)
    assert limiter.starts == 3
    # a repeated time moves nothing
    command = np.full(4, 1.0)
    limiter.apply(command, t)
    np.testing.assert_allclose(command, 0.7 + 2.0 * DT)


def test_a_live_limit_change_applies_to_the_next_step_and_bad_values_are_refused() -> None:
    limiter = ServoCommandLimiter(1, 1.0, DT)
    limiter.set_present(np.zeros(1), 0.0)
    _run(limiter, [[1.0]], t0=0.0)
    limiter.slew_rad_s = 3.0
    limiter.restart_slew_rad_s = 3.0  # still catching up after the start: that rate applies
    command = np.ones(1)
    limiter.apply(command, DT)
    assert command[0] == pytest.approx(1.0 * DT + 3.0 * DT)
    for bad in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError):
            limiter.slew_rad_s = bad
        with pytest.raises(ValueError):
            limiter.restart_slew_rad_s = bad
    with pytest.raises(ValueError):
        ServoCommandLimiter(0, 1.0, DT)
    with pytest.raises(ValueError):
        ServoCommandLimiter(4, 1.0, 0.0)
    with pytest.raises(ValueError):
        ServoCommandLimiter(4, 1.0, DT, lower_rad=1.0, upper_rad=-1.0)


def test_the_kernel_flags_and_works_in_place() -> None:
    command = np.array([5.0, 0.1, -5.0, 0.0])
    last = np.zeros(4)
    flags = limit_commands_into(command, last, 0.05, -1.0, 1.0)
    assert flags == 3
    np.testing.assert_allclose(command, [0.05, 0.05, -0.05, 0.0])
    np.testing.assert_array_equal(command, last)
    command = np.array([0.06, 0.06, -0.06, 0.0])
    assert limit_commands_into(command, last, 0.05, -1.0, 1.0) == 0


def test_after_a_restart_the_gentle_rate_holds_until_the_target_is_reached() -> None:
    """Slack taken up at ``restart_slew_rad_s``; once caught up, tracking at ``slew_rad_s``."""
    limiter = ServoCommandLimiter(1, 6.0, DT, restart_slew_rad_s=1.0)
    limiter.set_present(np.zeros(1), 0.0)
    outputs = []
    for k in range(60):  # target 0.3 rad away: 0.3 s at 1 rad/s
        command = np.array([0.3])
        limiter.apply(command, k * DT)
        outputs.append(command[0])
    steps = np.diff([0.0, *outputs])
    assert np.max(steps) <= 1.0 * DT + 1e-12
    assert outputs[-1] == pytest.approx(0.3)
    reached = int(np.argmax(np.isclose(outputs, 0.3)))
    assert reached == pytest.approx(0.3 / (1.0 * DT) - 1, abs=1)
    assert not limiter.catching_up
    command = np.array([1.0])  # a tracking step: the fast limit now
    limiter.apply(command, 60 * DT)
    assert command[0] == pytest.approx(0.3 + 6.0 * DT)
    limiter.restart()  # and gentle again after the next restart
    limiter.set_present(np.array([0.0]), 61 * DT)
    command = np.array([1.0])
    limiter.apply(command, 61 * DT)
    assert command[0] == pytest.approx(1.0 * DT)
