"""The GY-95T calibration gate: frames are admitted only when the stream proves the module's
calibration finished, whenever the host reads them.

The stream tests run the byte-level emulator and the driver's parser in simulated time, with the
host reading late (stalls) and the emulator polled late, and compare the gate with the rule it
replaced (a host-clock window from the echo's receipt), which lets a biased frame through.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pytest

from contiro_drivers.gy95t_calibration import (
    MODULE_RATE_TOLERANCE,
    CalibrationGate,
    CalibrationState,
    frames_required,
)
from contiro_drivers.gy95t_protocol import (
    CMD_CALIBRATE_ACCEL_GYRO,
    CommandEcho,
    Gy95tParser,
    is_echo_of,
)
from contiro_mock_hardware.gy95t_emulator import Gy95tConfig, Gy95tEmulator, ImuPhysicalState
from contiro_model.rig import load_rig

RIG = load_rig()
RATE_HZ = 100.0
CALIBRATION_S = 0.302  # a frame falls in the last 2 ms of the window (10 ms frame period)
BIAS_M_S2 = 0.5  # 26 LSB at the factory +-16 g: a biased frame is told apart exactly
REST = ImuPhysicalState()
UNBIASED_RAW_Z = 2048  # 1 g at +-16 g


def test_frames_required() -> None:
    assert frames_required(0.3, 100.0, 0.0) == 30
    assert frames_required(0.3, 100.0, 0.05) == 32  # 31.5
    assert frames_required(7.0, 100.0, 0.05) == 735
    assert frames_required(0.0, 200.0, 0.05) == 0
    for bad in ((-1.0, 100.0, 0.0), (1.0, 0.0, 0.0), (1.0, 100.0, 1.0), (math.nan, 100.0, 0.0)):
        with pytest.raises(ValueError):
            frames_required(*bad)


def test_gate_states() -> None:
    gate = CalibrationGate(0.05, 100.0, 0.0)  # 5 frames
    assert gate.admit(0.0) and not gate.active  # nothing requested: frames pass
    gate.request()
    assert gate.active and gate.frames_remaining == 5
    assert not any(gate.admit(1.0 + k) for k in range(100))  # not taken yet: all withheld
    gate.start(10.0)
    assert [gate.admit(10.1) for _ in range(6)] == [False] * 5 + [True]
    assert gate.state is CalibrationState.DONE and gate.admit(10.1)
    # Enough frames but not yet the host time since the echo: withheld until it has passed.
    gate.request()
    gate.start(20.0)
    assert [gate.admit(20.01) for _ in range(8)] == [False] * 8
    assert not gate.admit(20.049) and gate.admit(20.05)
    # A second echo (the module restarted on a re-sent command): the count starts over.
    gate.request()
    gate.start(30.0)
    assert [gate.admit(31.0) for _ in range(3)] == [False] * 3
    gate.request()
    gate.start(31.0)
    assert gate.frames_remaining == 5
    assert [gate.admit(32.0) for _ in range(6)] == [False] * 5 + [True]
    gate.reset()
    assert gate.state is CalibrationState.NONE and gate.admit(0.0)


@dataclass
class Outcome:
    """Raw accel z of the frames each rule admitted, in stream order."""

    gate: list[int] = field(default_factory=list)
    receipt_window: list[int] = field(default_factory=list)
    gate_first_s: float = math.inf  # host time of the gate's first admitted frame
    echo_read_s: float = math.nan


def simulate(
    emulator_polls_s: Sequence[float], host_reads_s: Sequence[float], command_s: float
) -> Outcome:
    """Emulator polls and host reads merged in time; the host sends the calibrate command at
    ``command_s`` (taken at the next poll) and reads everything sent so far at each read."""
    emulator = Gy95tEmulator(
        RIG,
        config=Gy95tConfig(rate_code=2),  # 100 Hz, factory +-16 g
        accel_noise_m_s2=0.0,
        gyro_noise_rad_s=0.0,
        accel_bias_m_s2=(0.0, 0.0, BIAS_M_S2),
        calibration_duration_s=CALIBRATION_S,
    )
    gate = CalibrationGate(CALIBRATION_S, RATE_HZ, MODULE_RATE_TOLERANCE)
    gate.request()
    parser = Gy95tParser()
    window_end_s = math.inf  # the replaced rule: host receipt of the echo + duration
    wire = bytearray()
    sent = False
    out = Outcome()
    events = sorted([(t, 0) for t in emulator_polls_s] + [(t, 1) for t in host_reads_s])
    for t, kind in events:
        if kind == 0:
            if not sent and t >= command_s:
                emulator.feed(CMD_CALIBRATE_ACCEL_GYRO)
                sent = True
            wire += emulator.produce(t, REST)
            continue
        for item in parser.feed(bytes(wire)):
            if isinstance(item, CommandEcho):
                assert is_echo_of(item, CMD_CALIBRATE_ACCEL_GYRO)
                gate.start(t)
                window_end_s = t + CALIBRATION_S
                out.echo_read_s = t
                continue
            (raw_z,) = struct.unpack_from('<h', item.data, 4)
            if gate.admit(t):
                out.gate.append(raw_z)
                out.gate_first_s = min(out.gate_first_s, t)
            if t >= window_end_s:
                out.receipt_window.append(raw_z)
        wire.clear()
    assert sent and not emulator.calibrating
    return out


def test_a_host_stall_at_the_window_end_does_not_let_a_biased_frame_through() -> None:
    # Polls every 1 ms; the command is taken at 51 ms, the window ends at 353 ms; the frame due
    # at 350 ms is biased. The host reads 0.3 ms after each poll but stalls 349-356 ms.
    polls = [k * 1e-3 for k in range(1000)]
    reads = [t + 3e-4 for t in polls if not 0.349 <= t + 3e-4 < 0.356]
    out = simulate(polls, reads, command_s=0.0505)
    assert out.receipt_window[0] != UNBIASED_RAW_Z  # the replaced rule: the biased frame
    assert out.gate and set(out.gate) == {UNBIASED_RAW_Z}
    # 32 frames withheld after the echo (due 60..370 ms), the next one (380 ms) admitted
    assert out.gate_first_s == pytest.approx(0.3803)


def random_schedule(seed: int) -> tuple[list[float], list[float], float]:
    """Emulator polls every 1 ms with random lags (up to 15 ms), host reads every 0.1-1.2 ms with
    random stalls (up to 40 ms), and the time the command is sent."""
    rng = np.random.default_rng(seed)
    polls: list[float] = []
    t = 0.0
    while t < 1.2:
        polls.append(t)
        t += 1e-3 + (rng.uniform(0.0, 0.015) if rng.random() < 0.03 else 0.0)
    reads: list[float] = []
    t = 0.0
    while t < 1.2:
        reads.append(t)
        t += rng.uniform(1e-4, 1.2e-3) + (rng.uniform(0.0, 0.04) if rng.random() < 0.02 else 0.0)
    return polls, reads, float(rng.uniform(0.02, 0.2))


SEEDS = range(30)


@pytest.mark.parametrize('seed', SEEDS)
def test_late_reads_and_late_polls_never_let_a_biased_frame_through(seed: int) -> None:
    out = simulate(*random_schedule(seed))
    assert out.gate and set(out.gate) == {UNBIASED_RAW_Z}
    # Not held back much longer than needed: the withheld frames span 0.32 s of module time,
    # plus up to 40 ms of stall before the read and one 10 ms frame.
    assert out.gate_first_s - out.echo_read_s <= 0.32 + 0.04 + 0.01 + 1e-9


def test_the_random_schedules_do_hit_the_replaced_rule() -> None:
    """The random cases above exercise the failure (else they would prove nothing)."""
    leaked = [
        simulate(*random_schedule(seed)).receipt_window[0] != UNBIASED_RAW_Z for seed in SEEDS
    ]
    assert sum(leaked) >= 1
