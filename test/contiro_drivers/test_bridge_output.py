"""contiro_drivers.bridge_output: the bridge's output rules on a fake clock (no ROS, no bus)."""

from __future__ import annotations

import itertools

import pytest

from contiro_drivers.bridge_output import Action, BridgeOutput, OutputInputs, decide

TIMEOUT_S = 0.1


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> float:
        self.t += dt
        return self.t


@pytest.fixture
def clock() -> Clock:
    return Clock()


def armed(clock: Clock, **kwargs: object) -> BridgeOutput:
    out = BridgeOutput(command_timeout_s=TIMEOUT_S, clock=clock, **kwargs)  # type: ignore[arg-type]
    out.set_connected(True)
    clock.advance(0.001)
    return out


def test_a_fresh_command_is_written_and_times_out_into_the_safe_state(clock: Clock) -> None:
    out = armed(clock)
    decision = out.decide(None, torque_on=False)
    assert decision.action is Action.TORQUE_OFF and decision.reason == 'no command'
    t_cmd = clock.advance(0.001)
    assert out.decide(t_cmd, torque_on=False).action is Action.WRITE
    clock.advance(TIMEOUT_S)  # exactly the timeout: still fresh
    assert out.decide(t_cmd, torque_on=True).action is Action.WRITE
    clock.advance(1e-6)
    decision = out.decide(t_cmd, torque_on=True)
    assert decision.action is Action.TORQUE_OFF and decision.reason == 'timeout'


def test_a_command_gap_keeps_the_last_goal_before_the_safe_state(clock: Clock) -> None:
    """Rule 3: goals being written (position actuation), torque on: after the timeout the last
    goal is kept for keep_last_goal_s, then the safe state; a fresh command writes at once."""
    keep_s = 0.4
    out = armed(clock, keep_last_goal_s=keep_s)
    t_cmd = clock.advance(0.001)
    assert out.decide(t_cmd, torque_on=True, writing_positions=True).action is Action.WRITE
    clock.advance(TIMEOUT_S + 1e-6)
    kept = out.decide(t_cmd, torque_on=True, writing_positions=True)
    assert kept.action is Action.KEEP and kept.reason == 'command gap'
    # no keep stage when no goal of the controller's is in force, or the servos are off
    assert out.decide(t_cmd, torque_on=True, writing_positions=False).action is Action.TORQUE_OFF
    assert out.decide(t_cmd, torque_on=False, writing_positions=True).action is Action.TORQUE_OFF
    t_new = clock.advance(0.2)
    assert out.decide(t_new, torque_on=True, writing_positions=True).action is Action.WRITE
    clock.advance(TIMEOUT_S + keep_s)  # exactly the end of the keep stage: still kept
    assert out.decide(t_new, torque_on=True, writing_positions=True).action is Action.KEEP
    clock.advance(1e-6)
    decision = out.decide(t_new, torque_on=True, writing_positions=True)
    assert decision.action is Action.TORQUE_OFF and decision.reason == 'timeout'
    assert out.safe_after_s(True) == pytest.approx(TIMEOUT_S + keep_s)
    assert out.safe_after_s(False) == pytest.approx(TIMEOUT_S)


def test_an_estop_or_a_fault_ends_the_keep_stage_at_once(clock: Clock) -> None:
    out = armed(clock, keep_last_goal_s=1.0)
    t_cmd = clock.advance(0.001)
    clock.advance(2 * TIMEOUT_S)
    assert out.decide(t_cmd, torque_on=True, writing_positions=True).action is Action.KEEP
    out.set_fault()
    assert out.decide(t_cmd, torque_on=True, writing_positions=True).reason == 'fault latched'
    out.clear_fault()
    out.set_estop(True)
    assert out.decide(t_cmd, torque_on=True, writing_positions=True).reason == 'estop'


def test_keep_last_goal_zero_is_the_safe_state_at_the_timeout(clock: Clock) -> None:
    out = armed(clock, keep_last_goal_s=0.0)
    t_cmd = clock.advance(0.001)
    clock.advance(TIMEOUT_S + 1e-6)
    assert out.decide(t_cmd, torque_on=True, writing_positions=True).action is Action.TORQUE_OFF
    with pytest.raises(ValueError, match='keep_last_goal_s'):
        out.keep_last_goal_s = -0.1


def test_hold_only_for_servos_that_are_on(clock: Clock) -> None:
    out = armed(clock, safe_state='hold')
    t_cmd = clock.advance(0.001)
    clock.advance(2 * TIMEOUT_S)
    assert out.decide(t_cmd, torque_on=True).action is Action.HOLD
    assert out.decide(t_cmd, torque_on=False).action is Action.TORQUE_OFF
    out.safe_state = 'torque_off'  # a live change acts on the next decision
    assert out.decide(t_cmd, torque_on=True).action is Action.TORQUE_OFF
    with pytest.raises(ValueError, match='safe_state'):
        out.safe_state = 'limp'


def test_a_live_timeout_change_acts_at_once(clock: Clock) -> None:
    out = armed(clock)
    t_cmd = clock.advance(0.001)
    clock.advance(0.05)
    assert out.decide(t_cmd, torque_on=True).action is Action.WRITE
    out.command_timeout_s = 0.02
    assert out.decide(t_cmd, torque_on=True).reason == 'timeout'
    with pytest.raises(ValueError):
        out.command_timeout_s = 0.0


def test_estop_disarms_and_release_does_not_rearm(clock: Clock) -> None:
    out = armed(clock)
    t_cmd = clock.advance(0.001)
    assert out.decide(t_cmd, torque_on=False).action is Action.WRITE
    out.set_estop(True)
    assert out.decide(t_cmd, torque_on=True).reason == 'estop'
    # commands keep coming while engaged: still off; an enable is refused
    assert 'e-stop' in out.set_enabled(True)
    assert not out.enabled
    out.set_estop(False)
    for _ in range(5):
        t_cmd = clock.advance(0.01)
        decision = out.decide(t_cmd, torque_on=False)
        assert decision.action is Action.TORQUE_OFF and decision.reason == 'disabled'
    assert out.set_enabled(True) == ''
    # the command received before the enable does not count; the next one does
    assert out.decide(t_cmd, torque_on=False).reason == 'no command'
    t_new = clock.advance(0.001)
    assert out.decide(t_new, torque_on=False).action is Action.WRITE


def test_fault_latches_until_cleared_then_needs_a_fresh_command(clock: Clock) -> None:
    out = armed(clock)
    t_cmd = clock.advance(0.001)
    out.set_fault()
    assert out.decide(t_cmd, torque_on=True).reason == 'fault latched'
    assert 'fault' in out.set_enabled(True)
    out.clear_fault()
    assert out.decide(t_cmd, torque_on=False).reason == 'no command'
    assert out.decide(clock.advance(0.001), torque_on=False).action is Action.WRITE


def test_bus_loss_writes_nothing_and_a_reconnect_needs_a_fresh_command(clock: Clock) -> None:
    out = armed(clock)
    t_cmd = clock.advance(0.001)
    out.set_connected(False)
    decision = out.decide(t_cmd, torque_on=True)
    assert decision.action is Action.IDLE
    assert out.blocked_reason() == 'disconnected'
    clock.advance(0.5)
    out.set_connected(True)
    # the last command from before the loss (even if within the timeout) never acts
    assert out.decide(clock.t - 0.001, torque_on=False).reason == 'no command'
    assert out.decide(clock.advance(0.001), torque_on=False).action is Action.WRITE


def test_disable_then_enable(clock: Clock) -> None:
    out = armed(clock)
    t_cmd = clock.advance(0.001)
    assert out.set_enabled(False) == ''
    assert out.decide(t_cmd, torque_on=True).reason == 'disabled'
    assert out.set_enabled(True) == ''
    assert out.decide(t_cmd, torque_on=False).reason == 'no command'


@pytest.mark.parametrize(
    ('estop', 'enabled', 'fault', 'connected'),
    list(itertools.product((False, True), repeat=4)),
)
def test_write_only_when_every_condition_holds(
    estop: bool, enabled: bool, fault: bool, connected: bool
) -> None:
    """Exhaustive over the flags: WRITE iff connected, enabled, no fault, no e-stop (with a
    fresh command); IDLE exactly when disconnected; otherwise torque off."""
    decision = decide(
        OutputInputs(
            estop=estop,
            enabled=enabled,
            fault_latched=fault,
            connected=connected,
            command_time_s=10.0,
            fresh_after_s=9.0,
            now_s=10.01,
            command_timeout_s=TIMEOUT_S,
            safe_state='hold',
            torque_on=True,
        )
    )
    if not connected:
        assert decision.action is Action.IDLE
    elif estop or fault or not enabled:
        assert decision.action is Action.TORQUE_OFF  # never HOLD: a blocked output is limp
    else:
        assert decision.action is Action.WRITE


def test_a_command_at_the_fresh_after_instant_is_not_fresh() -> None:
    base = dict(
        estop=False,
        enabled=True,
        fault_latched=False,
        connected=True,
        fresh_after_s=5.0,
        now_s=5.01,
        command_timeout_s=TIMEOUT_S,
    )
    assert decide(OutputInputs(command_time_s=5.0, **base)).reason == 'no command'  # type: ignore[arg-type]
    assert decide(OutputInputs(command_time_s=5.0001, **base)).action is Action.WRITE  # type: ignore[arg-type]
