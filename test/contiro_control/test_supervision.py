"""InputLossSupervisor: commands stop after input_loss_stop_s in an input-loss hold, resume
(with a restart of the law) once the inputs are back. Injected clock, no ROS."""

from __future__ import annotations

import pytest

from contiro_control.supervision import InputLossSupervisor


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
