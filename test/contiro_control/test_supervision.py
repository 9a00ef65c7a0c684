"""InputLossSupervisor: commands stop after input_loss_stop_s in an input-loss hold, resume
(with a restart of the law) once the inputs are back; OutputGate; TakeUpTimer: the take-up
after a restart of the output, per ramp, bounded. Injected clock, no ROS."""

from __future__ import annotations

import pytest

from contiro_control.supervision import InputLossSupervisor, OutputGate, PendingPlan, TakeUpTimer


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def run(sup: InputLossSupervisor, clock: Clock, reason: str, seconds: float) -> list[bool]:
    """``reason`` for ``seconds`` of 10 ms cycles: the publish verdicts."""
    out = []
    for _ in range(round(seconds / 0.01)):
        out.append(sup.update(reason).publish)
        clock.t += 0.01
    return out


def test_commands_stop_after_the_bound_and_name_the_input() -> None:
    clock = Clock()
    sup = InputLossSupervisor(0.5, clock)
    assert all(run(sup, clock, '', 1.0))
    verdicts = run(sup, clock, 'stale_state', 1.0)
    # 0.00 .. 0.49 s of hold publish (50 cycles), from 0.50 s on nothing
    assert verdicts[:50] == [True] * 50 and not any(verdicts[50:]), verdicts.index(False)
    assert sup.stopped and sup.stops == 1 and sup.lost_inputs == '/arm/state'
    assert sup.held_s() == pytest.approx(1.0)


def test_the_time_runs_on_while_the_lost_input_changes() -> None:
    clock = Clock()
    sup = InputLossSupervisor(0.5, clock)
    run(sup, clock, 'stale_state', 0.3)
    # the state is back but the plan is stale: still the same episode, stops at 0.5 s
    verdicts = run(sup, clock, 'stale_reference', 0.3)
    assert verdicts.index(False) == 20
    assert sup.lost_inputs == '/arm/state, /planner/reference'


def test_short_holds_and_other_reasons_never_stop() -> None:
    clock = Clock()
    sup = InputLossSupervisor(0.5, clock)
    for _ in range(5):
        assert all(run(sup, clock, 'state_age', 0.4))
        assert all(run(sup, clock, '', 0.05))  # a fresh sample between two holds
    # not an input loss: the planner sends plans, they are bad; the hold keeps commanding
    assert all(run(sup, clock, 'invalid_reference', 3.0))
    assert all(run(sup, clock, 'control_fault', 3.0))
    assert sup.stops == 0


def test_resume_after_a_stop_asks_for_a_restart_once() -> None:
    clock = Clock()
    sup = InputLossSupervisor(0.2, clock)
    run(sup, clock, 'stale_reference', 0.5)
    assert sup.stopped
    first = sup.update('')
    assert first.publish and first.restart
    second = sup.update('')
    assert second.publish and not second.restart
    assert not sup.stopped and sup.lost_inputs == '' and sup.held_s() == 0.0
    # a resume without a stop before it is not a restart
    run(sup, clock, 'stale_state', 0.1)
    assert not sup.update('').restart


def test_live_bound_change_and_zero() -> None:
    clock = Clock()
    sup = InputLossSupervisor(5.0, clock)
    assert all(run(sup, clock, 'stale_state', 1.0))
    sup.stop_after_s = 0.5  # the episode is already 1 s old: stops on the next cycle
    assert not sup.update('stale_state').publish
    sup.stop_after_s = 10.0  # a longer bound does not restart commands, fresh inputs do
    assert not sup.update('stale_state').publish
    immediate = InputLossSupervisor(0.0, clock)
    assert not immediate.update('stale_state').publish


@pytest.mark.parametrize('bad', [-0.1, float('nan'), float('inf')])
def test_bad_bounds_are_refused(bad: float) -> None:
    with pytest.raises(ValueError, match='input_loss_stop_s'):
        InputLossSupervisor(bad, Clock())
    sup = InputLossSupervisor(1.0, Clock())
    with pytest.raises(ValueError, match='input_loss_stop_s'):
        sup.stop_after_s = bad
    assert sup.stop_after_s == 1.0


# ------------------------------------------------------------------ OutputGate
def gate_run(gate: OutputGate, clock: Clock, seconds: float) -> list[tuple[bool, bool]]:
    """``seconds`` of 10 ms cycles: the (gated, restart) verdicts."""
    out = []
    for _ in range(round(seconds / 0.01)):
        d = gate.update()
        out.append((d.gated, d.restart))
        clock.t += 0.01
    return out


def test_unknown_output_is_not_gated_and_true_from_unknown_does_not_restart() -> None:
    clock = Clock()
    gate = OutputGate(clock)
    assert not gate.known and gate.state_text == 'unknown'
    assert gate_run(gate, clock, 0.5) == [(False, False)] * 50  # no bridge: runs as before
    gate.set_output(True)
    assert gate_run(gate, clock, 0.5) == [(False, False)] * 50
    assert gate.restarts == 0 and gate.off_for_s() == 0.0


def test_off_gates_every_cycle_and_the_first_active_cycle_restarts_once() -> None:
    clock = Clock()
    gate = OutputGate(clock)
    gate.set_output(False)  # the bridge's latched start value
    assert gate_run(gate, clock, 3.0) == [(True, False)] * 300
    assert gate.off_for_s() == pytest.approx(3.0)
    gate.set_output(False)  # a repeat changes nothing
    assert gate.off_for_s() == pytest.approx(3.0)
    gate.set_output(True)
    verdicts = gate_run(gate, clock, 1.0)
    assert verdicts[0] == (False, True) and verdicts[1:] == [(False, False)] * 99
    assert gate.restarts == 1 and gate.last_off_s == pytest.approx(3.0)
    assert gate.state_text == 'active' and gate.off_for_s() == 0.0


def test_a_drop_between_two_cycles_still_restarts() -> None:
    clock = Clock()
    gate = OutputGate(clock)
    gate.set_output(True)
    gate_run(gate, clock, 0.1)
    # off and on again within one control period (e.g. a bus read failure and a reconnect):
    # no cycle was gated, but the servos were not commanded meanwhile
    gate.set_output(False)
    clock.t += 0.004
    gate.set_output(True)
    assert gate_run(gate, clock, 0.03) == [(False, True), (False, False), (False, False)]
    assert gate.restarts == 1 and gate.last_off_s == pytest.approx(0.004)


def test_every_off_period_restarts_after_it() -> None:
    clock = Clock()
    gate = OutputGate(clock)
    for k in range(3):
        gate.set_output(False)
        assert all(v == (True, False) for v in gate_run(gate, clock, 0.2))
        gate.set_output(True)
        assert gate_run(gate, clock, 0.02)[0] == (False, True)
        assert gate.restarts == k + 1


def test_take_up_holds_while_the_ramp_catches_up_then_lets_the_law_run() -> None:
    timer = TakeUpTimer(max_s=2.0)
    assert timer.holds(0.0, primed=False, catching_up=False, ramp=0)  # waiting: hold, untimed
    assert timer.taken_up == 0
    assert timer.holds(0.5, primed=True, catching_up=True, ramp=1)
    assert timer.holds(1.0, primed=True, catching_up=True, ramp=1)
    assert not timer.holds(1.1, primed=True, catching_up=False, ramp=1)  # caught up
    assert (timer.taken_up, timer.timed_out) == (1, 0)


def test_each_ramp_is_timed_on_its_own() -> None:
    """An output-off spell between two take-ups: the second ramp gets its full bound."""
    timer = TakeUpTimer(max_s=2.0)
    assert timer.holds(0.0, primed=True, catching_up=True, ramp=1)
    assert timer.holds(1.9, primed=True, catching_up=True, ramp=2)  # a new ramp at 1.9 s
    assert timer.holds(3.8, primed=True, catching_up=True, ramp=2)  # 1.9 s into it
    assert timer.taken_up == 2


def test_a_take_up_that_times_out_lets_the_law_run_for_the_rest_of_that_ramp() -> None:
    timer = TakeUpTimer(max_s=2.0)
    assert timer.holds(0.0, primed=True, catching_up=True, ramp=1)
    assert not timer.holds(2.01, primed=True, catching_up=True, ramp=1)
    assert timer.timed_out == 1
    for t in (2.02, 3.0, 5.0):  # still catching up: not taken up again
        assert not timer.holds(t, primed=True, catching_up=True, ramp=1)
    assert timer.taken_up == 1
    assert timer.holds(6.0, primed=True, catching_up=True, ramp=2)  # the next ramp is


def test_take_up_bound_must_be_positive() -> None:
    with pytest.raises(ValueError, match='max_s'):
        TakeUpTimer(max_s=0.0)


def test_a_plan_that_starts_later_waits_for_its_start() -> None:
    pending: PendingPlan[str] = PendingPlan()
    assert pending.offer('a', start_s=1.0, now_s=1.0) == 'a'  # starts now: used at once
    assert pending.offer('b', start_s=1.5, now_s=1.1) is None  # later: kept
    assert pending.waiting and pending.due(1.49) is None
    assert pending.offer('c', start_s=1.6, now_s=1.2) is None  # a newer one replaces it
    assert pending.due(1.55) is None
    assert pending.due(1.6) == 'c' and not pending.waiting
    assert pending.due(2.0) is None  # handed out once
    assert pending.deferred == 2


def test_a_plan_that_starts_now_drops_the_one_waiting() -> None:
    pending: PendingPlan[str] = PendingPlan()
    assert pending.offer('late', start_s=5.0, now_s=1.0) is None
    assert pending.offer('now', start_s=1.0, now_s=1.0) == 'now'
    assert pending.due(10.0) is None
