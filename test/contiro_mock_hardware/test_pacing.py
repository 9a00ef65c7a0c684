"""SimPacer: the mock's sim clock against an injected wall clock (no real time is measured).

A "machine" here is a fake clock that the test moves: by the loop's sleep on a fast machine,
by a multiple of the sim time done on a slow one, by a jump for a stall.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from contiro_mock_hardware.mock_rig import MockRig, Scenario
from contiro_mock_hardware.pacing import LockstepPacer, SimPacer
from contiro_model.rig import load_rig


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0  # an arbitrary monotonic origin

    def __call__(self) -> float:
        return self.t


def test_fast_machine_follows_the_wall_clock() -> None:
    clock = FakeClock()
    pacer = SimPacer(clock, max_step_s=0.01)
    for _ in range(3000):
        clock.t += 0.001
        pacer.target()
    assert pacer.sim_time_s == pytest.approx(3.0, abs=1e-9)
    assert pacer.measured_real_time_factor == pytest.approx(1.0, abs=1e-6)
    assert pacer.dropped_s == pytest.approx(0.0, abs=1e-9)
    assert not pacer.slow and not pacer.take_transition()


def test_configured_factor_scales_the_sim_clock() -> None:
    clock = FakeClock()
    pacer = SimPacer(clock, real_time_factor=0.5)
    for _ in range(2000):
        clock.t += 0.001
        pacer.target()
    assert pacer.sim_time_s == pytest.approx(1.0, abs=1e-9)
    assert pacer.measured_real_time_factor == pytest.approx(0.5, abs=1e-6)
    assert not pacer.slow  # 0.5 is what was asked for
    assert pacer.wall_until(pacer.sim_time_s + 0.001) == pytest.approx(0.002)


def test_a_stall_is_not_caught_up_in_a_burst() -> None:
    clock = FakeClock()
    pacer = SimPacer(clock, max_step_s=0.01)
    clock.t += 0.5
    before = pacer.sim_time_s
    clock.t += 2.0  # the process did not run for 2 s
    after = pacer.target()
    assert after - before == pytest.approx(0.01)  # at most max_step_s of sim per pass
    assert pacer.dropped_s == pytest.approx(2.49)
    assert pacer.capped_passes == 1
    for _ in range(100):  # then it follows the wall clock again, without catching up
        clock.t += 0.001
        pacer.target()
    assert pacer.sim_time_s == pytest.approx(after + 0.1)


def test_slow_machine_reports_its_factor_and_recovers_with_hysteresis() -> None:
    clock = FakeClock()
    pacer = SimPacer(clock, max_step_s=0.004, window_s=1.0, slow_below=0.9, recover_above=0.95)
    sim = pacer.sim_time_s
    for _ in range(2000):  # the physics of a pass costs 3x its sim time + a 0.5 ms sleep
        target = pacer.target()
        assert target - sim <= 0.004 + 1e-12
        clock.t += 3.0 * (target - sim) + 0.0005
        sim = target
    assert pacer.slow
    assert pacer.take_transition() and not pacer.take_transition()  # reported once
    # the factor reached: a pass of s sim seconds takes 3 s + 0.5 ms wall, s capped at 4 ms
    assert pacer.measured_real_time_factor == pytest.approx(0.004 / 0.0125, rel=0.02)
    for _ in range(3000):  # fast again
        clock.t += 0.001
        pacer.target()
    assert not pacer.slow and pacer.take_transition()
    assert pacer.measured_real_time_factor == pytest.approx(1.0, abs=1e-6)


def test_bad_parameters_are_refused() -> None:
    for kwargs in (
        {'real_time_factor': 0.0},
        {'max_step_s': -1.0},
        {'window_s': math.nan},
        {'slow_below': 0.96, 'recover_above': 0.95},
    ):
        with pytest.raises(ValueError):
            SimPacer(FakeClock(), **kwargs)  # type: ignore[arg-type]


def test_slow_machine_keeps_every_sensor_frame_due_on_the_sim_clock(tmp_path: Path) -> None:
    """The mock on a machine 3x too slow: RTF ~1/3 reported, and each emulator still serves one
    frame per sim period (IMU 100 Hz, boards 100 Hz / 16.7 Hz) over 2 s of sim time."""
    rig = load_rig()
    mock = MockRig(rig, Scenario(), serial=True, device_dir=tmp_path / 'dev')
    try:
        clock = FakeClock()
        pacer = SimPacer(clock, max_step_s=0.02, window_s=0.5)
        assert mock.emulators is not None
        imu = mock.emulators.imu_emulator
        encoders = mock.emulators.encoder_emulator
        sonar = mock.emulators.sonar_emulator
        sim = 0.0
        while sim < 2.0:
            target = pacer.target()
            mock.advance_to(target)
            clock.t += 3.0 * (target - sim) + 0.002  # physics 3x slower than real time
            sim = target
        assert pacer.slow
        assert pacer.measured_real_time_factor < 0.4
        sim = mock.plant.time_s
        periods = {
            'gy95t': 1.0 / imu.rate_hz,
            'encoders': encoders.period_s,
            'sonar': sonar.period_s,
        }
        for name, period in periods.items():
            expected = sim / period
            assert abs(mock.frames_served[name] - expected) <= 1.5, (name, expected)
        # and the emulator's own schedule turned every serve into a frame on the wire
        assert abs(imu.frames_sent - sim * imu.rate_hz) <= 1.5
    finally:
        mock.close()


# ---------------------------------------------------------------------------- lockstep


def _lockstep(clock: FakeClock, timeout_s: float = 10.0) -> LockstepPacer:
    return LockstepPacer(
        clock, SimPacer(clock, max_step_s=0.05), period_s=0.01, timeout_s=timeout_s
    )


def test_lockstep_runs_free_until_the_first_host_cycle() -> None:
    clock = FakeClock()
    lockstep = _lockstep(clock)
    for _ in range(250):
        clock.t += 0.001
        assert lockstep.target(0) is not None
    assert not lockstep.locked
    assert lockstep.sim_time_s == pytest.approx(0.25, abs=1e-9)


def test_lockstep_steps_one_period_per_cycle_and_waits_between() -> None:
    clock = FakeClock()
    lockstep = _lockstep(clock)
    clock.t += 0.0234
    lockstep.target(0)  # free-running to 23.4 ms
    # the first cycle finishes the period the sim clock is in, each later one a whole period
    assert lockstep.target(1) == pytest.approx(0.03, abs=1e-12)
    assert lockstep.locked
    for cycle in range(2, 50):
        clock.t += 0.2  # a slow stack: 200 ms of wall time per control period
        assert lockstep.target(cycle - 1) is None  # nothing new: wait
        assert lockstep.target(cycle) == pytest.approx(0.01 * (cycle + 2), abs=1e-9)
    assert lockstep.locked_steps == 49 and lockstep.timeouts == 0
    # 10 ms of sim per 200 ms of wall
    assert lockstep.measured_real_time_factor == pytest.approx(0.05, rel=0.05)


def test_lockstep_runs_faster_than_real_time_when_the_stack_does() -> None:
    clock = FakeClock()
    lockstep = _lockstep(clock)
    for cycle in range(1, 1001):
        clock.t += 0.002  # 2 ms per cycle
        lockstep.target(cycle)
    assert lockstep.sim_time_s == pytest.approx(10.0, abs=1e-6)
    assert lockstep.measured_real_time_factor == pytest.approx(5.0, rel=0.01)


def test_lockstep_steps_once_per_timeout_without_a_cycle_and_stays_locked() -> None:
    clock = FakeClock()
    lockstep = _lockstep(clock, timeout_s=0.5)
    lockstep.target(1)
    assert lockstep.locked and lockstep.sim_time_s == pytest.approx(0.01)
    clock.t += 0.3
    assert lockstep.target(1) is None
    assert lockstep.wait_s() == pytest.approx(0.2, abs=1e-9)
    clock.t += 0.2
    # no cycle for the timeout: one period anyway, and the wait starts again
    assert lockstep.target(1) == pytest.approx(0.02, abs=1e-9)
    assert lockstep.locked and lockstep.timeouts == 1
    assert lockstep.target(1) is None
    assert lockstep.wait_s() == pytest.approx(0.5, abs=1e-9)
    assert lockstep.target(2) == pytest.approx(0.03, abs=1e-9)  # the next cycle: a step
    assert lockstep.timeouts == 1 and lockstep.locked_steps == 2


def test_lockstep_runs_free_after_two_timeouts_in_a_row_until_the_next_cycle() -> None:
    clock = FakeClock()
    lockstep = _lockstep(clock, timeout_s=0.5)
    lockstep.target(1)  # 0.01
    clock.t += 0.5
    assert lockstep.target(1) == pytest.approx(0.02, abs=1e-9)  # first timeout: one step
    clock.t += 0.5
    assert lockstep.target(1) == pytest.approx(0.02, abs=1e-9)  # second: free from here
    assert not lockstep.locked and lockstep.timeouts == 2
    for _ in range(10):
        clock.t += 0.01
        free = lockstep.target(1)
    assert free == pytest.approx(0.12, abs=1e-9)  # wall-paced
    assert lockstep.target(2) == pytest.approx(0.13, abs=1e-9)  # a cycle locks it again
    assert lockstep.locked
    clock.t += 0.5
    assert lockstep.target(2) == pytest.approx(0.14, abs=1e-9)  # the count restarted
    assert lockstep.locked


@pytest.mark.parametrize(
    ('name', 'value'), [('period_s', 0.0), ('timeout_s', math.nan), ('free_after_timeouts', 0)]
)
def test_lockstep_rejects_bad_settings(name: str, value: float) -> None:
    clock = FakeClock()
    settings = {'period_s': 0.01, 'timeout_s': 0.5, 'free_after_timeouts': 2, name: value}
    with pytest.raises(ValueError, match=name):
        LockstepPacer(clock, SimPacer(clock), **settings)
