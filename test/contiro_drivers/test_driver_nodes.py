"""The three serial drivers as real processes against the byte-level emulators on ptys.

A background thread steps the emulators at ~1 kHz with a known physical state; each driver is
started with its config YAML and ``port`` pointing at the emulator's pty symlink. The tests
check the published values against that truth, survive injected garbage (counted on
/diagnostics), and ride through an unplug/replug without a restart (same pid). Everything waits
on conditions with timeouts; the only deadlines are the driver contract's (fault on
/diagnostics within 0.5 s of the unplug, published on the status change; data again within 1 s
of the replug or of the end of a burst of random bytes at the full line rate).
"""

from __future__ import annotations

import itertools
import math
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from sensor_msgs.msg import Imu, JointState, Range

from contiro_mock_hardware.gy95t_emulator import (
    Gy95tEmulator,
    ImuPhysicalState,
    range_register,
)
from contiro_mock_hardware.pty_device import FaultConfig, PtyDevice
from contiro_mock_hardware.sensor_board_emulator import (
    EmulatorBinding,
    EncoderBoardEmulator,
    EncoderPhysicalState,
    SonarBoardEmulator,
    SonarPhysicalState,
)
from contiro_model.rig import load_rig
from contiro_ros_common.process import wait_until

pytestmark = pytest.mark.ros

CONFIG = Path(__file__).resolve().parents[2] / 'config'
RIG = load_rig()
TWO_PI = 2.0 * math.pi
RAD_PER_COUNT = TWO_PI / 4096

SONAR_TRUTH = SonarPhysicalState(distance_m=0.8, air_temperature_degc=20.0)
_Q = np.array([0.9, 0.1, -0.3, 0.2])
IMU_TRUTH = ImuPhysicalState(
    specific_force_m_s2=(0.5, -1.0, 9.7),
    angular_rate_rad_s=(0.1, -0.2, 0.05),
    orientation_wxyz=tuple(float(v) for v in _Q / np.linalg.norm(_Q)),
)
ENCODER_OFFSETS = (100, 2000, 4000, 0)
ENCODER_DIRECTIONS = (1, -1, 1, 1)
ENCODER_TRUTH = EncoderPhysicalState(angles_rad=(0.3, -1.2, 2.5, -3.0))
ACCEL_LSB_M_S2 = 4.0 * 9.80665 / 32768  # gy95t.yaml: accel_range_idx 1 (+-4 g)
GYRO_LSB_RAD_S = math.radians(500.0 * 2 / 65536)  # gyro_range_idx 1 (+-500 deg/s)


# ------------------------------------------------------------------------------- emulators
class Emulators:
    """The three devices on ptys in ``link_dir``, stepped by one thread at ~1 kHz."""

    def __init__(self, link_dir: Path, **imu_options: Any) -> None:
        self._lock = threading.Lock()
        self.devices: dict[str, PtyDevice] = {}
        self.bindings: dict[str, EmulatorBinding[Any]] = {}
        self.states: dict[str, Any] = {}
        self.sonar = SonarBoardEmulator(RIG, seed=11, period_ms=200)  # the driver sets 60 ms
        # Factory reg 0x07 = 0x8F (+-16 g, +-2000 deg/s): the driver must change it.
        self.imu = Gy95tEmulator(RIG, seed=12, **imu_options)
        self.encoders = EncoderBoardEmulator(
            RIG, zero_offset_counts=ENCODER_OFFSETS, period_ms=50
        )  # the driver sets 10 ms
        for name, emulator, state in (
            ('sonar', self.sonar, SONAR_TRUTH),
            ('gy95t', self.imu, IMU_TRUTH),
            ('encoders', self.encoders, ENCODER_TRUTH),
        ):
            device = PtyDevice(name, link_dir).open()
            self.devices[name] = device
            self.bindings[name] = EmulatorBinding(device, emulator)
            self.states[name] = state
        self.paused: set[str] = set()  # devices whose emulator is not stepped
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='emulators', daemon=True)
        self._thread.start()

    def port(self, name: str) -> str:
        return str(self.devices[name].link_path)

    def _run(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                now = time.monotonic()
                for name, binding in self.bindings.items():
                    if name not in self.paused:
                        binding.step(now, self.states[name])
            self._stop.wait(0.001)

    def set_state(self, name: str, state: Any) -> None:
        with self._lock:
            self.states[name] = state

    def call(self, action: Callable[[], object]) -> None:
        """Run ``action`` between two emulator steps."""
        with self._lock:
            action()

    def pause(self, name: str, paused: bool) -> None:
        """Stop (or resume) the device's emulator: the line carries only what the test
        writes."""
        with self._lock:
            if paused:
                self.paused.add(name)
            else:
                self.paused.discard(name)

    def unplug(self, name: str) -> None:
        self.call(self.bindings[name].unplug)

    def replug(self, name: str) -> None:
        self.call(self.bindings[name].replug)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        for device in self.devices.values():
            device.close()


@pytest.fixture
def emulators(tmp_path: Path) -> Iterator[Emulators]:
    running = Emulators(tmp_path / 'dev')
    yield running
    running.close()


# ------------------------------------------------------------------------------- helpers
@dataclass(frozen=True)
class Driver:
    node: str  # node name = executable stem = YAML scope
    device: str  # emulator name
    topic: str
    message_type: Any
    parse_error_key: str  # /diagnostics counter of rejected frames


DRIVERS = {
    'hcsr04': Driver('hcsr04', 'sonar', '/tip/range', Range, 'crc_errors'),
    'gy95t': Driver('gy95t', 'gy95t', '/tip/imu', Imu, 'checksum_errors'),
    'encoder': Driver('encoder', 'encoders', '/encoders/joint_states', JointState, 'crc_errors'),
}
ENCODER_PARAMS = {'offset_counts': list(ENCODER_OFFSETS), 'directions': list(ENCODER_DIRECTIONS)}


def start(launcher: Any, driver: Driver, emulators: Emulators, **parameters: object) -> Any:
    return launcher.start(
        driver.node,
        f'{driver.node}_node',
        params_files=(CONFIG / 'rig.yaml', CONFIG / f'{driver.node}.yaml'),
        # A faster /diagnostics period only shortens the waits for the periodic reports.
        parameters={'port': emulators.port(driver.device), 'diagnostics_period_s': 0.25}
        | parameters,
    )


def wait_for(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    assert wait_until(predicate, timeout_s, poll_s=0.01), f'timed out waiting for {what}'


def after(recording: Any, t0_s: float) -> list[tuple[float, Any]]:
    """(receive time, message) of everything received after ``t0_s`` (time.monotonic)."""
    messages, times = recording.snapshot()
    return [(t, m) for t, m in zip(times, messages, strict=True) if t > t0_s]


def fresh(recording: Any, t0_s: float, n: int, timeout_s: float, skip: int = 2) -> list[Any]:
    """``n`` messages received after ``t0_s``, skipping ``skip`` that may predate it."""
    wait_for(lambda: len(after(recording, t0_s)) >= n + skip, timeout_s, f'{n} messages')
    return [m for _t, m in after(recording, t0_s)[skip : skip + n]]


def statuses(recording: Any, node: str) -> list[tuple[float, DiagnosticStatus]]:
    messages, times = recording.snapshot()
    return [
        (t, s)
        for t, array in zip(times, messages, strict=True)
        for s in array.status
        if s.name == f'/{node}'
    ]


def values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def first_status(
    recording: Any, node: str, t0_s: float, accept: Callable[[DiagnosticStatus], bool]
) -> tuple[float, DiagnosticStatus] | None:
    for t, status in statuses(recording, node):
        if t > t0_s and accept(status):
            return t, status
    return None


def wait_status(
    recording: Any,
    node: str,
    t0_s: float,
    accept: Callable[[DiagnosticStatus], bool],
    timeout_s: float,
    what: str,
) -> tuple[float, DiagnosticStatus]:
    wait_for(lambda: first_status(recording, node, t0_s, accept) is not None, timeout_s, what)
    found = first_status(recording, node, t0_s, accept)
    assert found is not None
    return found


def message_values(message: Any) -> list[float]:
    """Every float a driver put in a message (to check for NaN/inf)."""
    if isinstance(message, Range):
        return [message.range, message.variance, message.min_range, message.max_range]
    if isinstance(message, Imu):
        out = [getattr(message.orientation, k) for k in 'wxyz']
        for vector in (message.linear_acceleration, message.angular_velocity):
            out += [vector.x, vector.y, vector.z]
        out += list(message.orientation_covariance)
        out += list(message.linear_acceleration_covariance)
        out += list(message.angular_velocity_covariance)
        return [float(v) for v in out]
    return [float(v) for v in message.position]


def assert_never_nan(recording: Any) -> None:
    messages, _ = recording.snapshot()
    assert messages
    for message in messages:
        numbers = message_values(message)
        assert not any(math.isnan(v) for v in numbers), message
        if not isinstance(message, Range):  # Range: +-inf are REP 117 values, checked apart
            assert all(math.isfinite(v) for v in numbers), message


def stamps_ns(messages: Sequence[Any]) -> list[int]:
    return [m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for m in messages]


def expected_encoder_angles(angles: Sequence[float]) -> np.ndarray:
    counts = np.round(np.asarray(angles) / RAD_PER_COUNT)
    return np.asarray(ENCODER_DIRECTIONS) * counts * RAD_PER_COUNT


def check_truth(driver: Driver, messages: Sequence[Any], n_sigma: float) -> None:
    """Values against the emulator's truth: per-sample within ``n_sigma`` noise (+1 LSB)."""
    if driver.node == 'hcsr04':
        ranges = np.array([m.range for m in messages])
        assert np.all(np.abs(ranges - SONAR_TRUTH.distance_m) < n_sigma * RIG.sonar_accuracy_m)
    elif driver.node == 'gy95t':
        acc = np.array([[m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z]
                        for m in messages])  # fmt: skip
        rate = np.array([[m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z]
                         for m in messages])  # fmt: skip
        acc_err = np.abs(acc - np.asarray(IMU_TRUTH.specific_force_m_s2))
        rate_err = np.abs(rate - np.asarray(IMU_TRUTH.angular_rate_rad_s))
        assert np.all(acc_err < n_sigma * RIG.imu_accel_accuracy_m_s2 + ACCEL_LSB_M_S2)
        assert np.all(rate_err < n_sigma * RIG.imu_gyro_accuracy_rad_s + GYRO_LSB_RAD_S)
    else:
        expected = expected_encoder_angles(ENCODER_TRUTH.angles_rad)
        for m in messages:
            assert list(m.name) == ['enc_0', 'enc_1', 'enc_2', 'enc_3']
            np.testing.assert_allclose(m.position, expected, rtol=0.0, atol=1e-9)


# ------------------------------------------------------------------------------- robustness
def _junk(driver: Driver, rng: np.random.Generator) -> bytes:
    """Random bytes plus near-miss frames: bad LEN, bad CRC/SUM, truncated headers."""
    noise = rng.integers(0, 256, 200, dtype=np.uint8).tobytes()
    if driver.node == 'gy95t':
        body = bytes((0xA4, 0x03, 0x08, 0x23)) + rng.integers(0, 256, 35, dtype=np.uint8).tobytes()
        bad = body + bytes(((sum(body) + 1) & 0xFF,))
        return noise + bad + b'\xa4\x03\x2c\x05' + b'\xa4\x03' + noise[:50]
    body = bytes((10, 0x01, 7)) + rng.integers(0, 256, 10, dtype=np.uint8).tobytes()
    bad_crc = b'\xa5\x5a' + body + b'\x00\x00'
    return noise + bad_crc + b'\xa5\x5a\xff\x01\x00' + b'\xa5' + noise[:50]


def check_garbage_and_replug(
    name: str, emulators: Emulators, process: Any, data: Any, diagnostics: Any
) -> None:
    """Junk and corrupted bytes are survived and counted; an unplug is reported within 0.5 s
    and data is back within 1 s of the replug, in the same process."""
    driver = DRIVERS[name]
    pid = process.pid

    # Garbage: junk bytes between frames, then random corruption of the live stream.
    device = emulators.devices[driver.device]
    rng = np.random.default_rng(5)
    for _ in range(5):
        emulators.call(lambda: device.write(_junk(driver, rng)))
    emulators.call(lambda: device.set_faults(FaultConfig(corrupt_probability=0.03, seed=9)))
    wait_for(lambda: device.fault_injector.corrupted >= 10, 10.0, '10 corrupted bytes')
    emulators.call(lambda: device.set_faults(FaultConfig()))
    t_clean = time.monotonic()
    wait_status(
        diagnostics,
        name,
        t_clean,
        lambda s: (
            int(values(s).get(driver.parse_error_key, '0')) > 0
            and int(values(s).get('bytes_discarded', '0')) > 200
        ),
        5.0,
        f'{driver.parse_error_key} on /diagnostics',
    )
    check_truth(driver, fresh(data, t_clean, 5, timeout_s=5.0, skip=5), n_sigma=6.0)
    assert process.is_running() and process.pid == pid

    # Unplug: fault on /diagnostics within 0.5 s, nothing published while away.
    t_unplug = time.monotonic()
    emulators.unplug(driver.device)
    t_error, error = wait_status(
        diagnostics,
        name,
        t_unplug,
        lambda s: s.level == DiagnosticStatus.ERROR,
        5.0,
        'ERROR after unplug',
    )
    assert t_error - t_unplug <= 0.5, f'fault reported {t_error - t_unplug:.3f} s after unplug'
    assert 'disconnected' in error.message
    _t, retrying = wait_status(
        diagnostics,
        name,
        t_error,
        lambda s: int(values(s).get('open_failures', '0')) > 0,
        5.0,
        'reconnect attempts while unplugged',
    )
    assert retrying.level == DiagnosticStatus.ERROR
    assert after(data, t_error + 0.1) == []

    # Replug: data again within 1 s, same process, right values (the device power-cycled:
    # the driver re-sent SET_PERIOD / the IMU configuration).
    t_replug = time.monotonic()
    emulators.replug(driver.device)
    wait_for(lambda: len(after(data, t_replug)) >= 1, 5.0, 'data after replug')
    t_back = after(data, t_replug)[0][0]
    assert t_back - t_replug <= 1.0, f'data back {t_back - t_replug:.3f} s after replug'
    print(f'{name}: fault on /diagnostics {t_error - t_unplug:.3f} s after unplug, '
          f'data {t_back - t_replug:.3f} s after replug')  # fmt: skip
    check_truth(driver, fresh(data, t_replug, 5, timeout_s=5.0, skip=0), n_sigma=6.0)
    wait_status(
        diagnostics,
        name,
        t_replug,
        lambda s: s.level == DiagnosticStatus.OK and values(s).get('reconnects') == '1',
        5.0,
        'OK with one reconnect',
    )
    assert process.is_running() and process.pid == pid
    if name == 'hcsr04':
        assert emulators.sonar.period_ms == 60
    elif name == 'encoder':
        assert emulators.encoders.period_ms == 10
    else:
        assert emulators.imu.range_reg == range_register(1, 1, 0, horizontal=True)


# ------------------------------------------------------------------------------- values
def test_hcsr04_node(emulators: Emulators, launcher, probe) -> None:
    """Range vs truth, SET_PERIOD, garbage, unplug/replug, temperature compensation, REP 117."""
    driver = DRIVERS['hcsr04']
    ranges = probe.record(driver.topic, Range)
    diagnostics = probe.record('/diagnostics', DiagnosticArray)
    process = start(launcher, driver, emulators)
    messages = fresh(ranges, 0.0, 20, timeout_s=20.0, skip=0)
    assert emulators.sonar.period_ms == round(RIG.sonar_cycle_s * 1000)  # SET_PERIOD arrived
    for m in messages:
        assert m.header.frame_id == 'tip_sonar'
        assert m.radiation_type == Range.ULTRASOUND
        assert m.field_of_view == pytest.approx(RIG.sonar_field_of_view_rad, rel=1e-6)
        assert m.min_range == pytest.approx(RIG.sonar_min_range_m, rel=1e-6)
        assert m.max_range == pytest.approx(RIG.sonar_max_range_m, rel=1e-6)
        assert m.variance == pytest.approx(RIG.sonar_accuracy_m**2, rel=1e-6)
    values_m = np.array([m.range for m in messages])
    assert abs(values_m.mean() - SONAR_TRUTH.distance_m) < RIG.sonar_accuracy_m
    check_truth(driver, messages, n_sigma=5.0)
    stamps = stamps_ns(messages)
    assert all(b > a for a, b in itertools.pairwise(stamps))
    check_garbage_and_replug('hcsr04', emulators, process, ranges, diagnostics)

    # Temperature compensation: at 40 degC sound is 3.6 % faster; the range must not move.
    t0 = time.monotonic()
    emulators.set_state('sonar', SonarPhysicalState(0.8, air_temperature_degc=40.0))
    warm = np.array([m.range for m in fresh(ranges, t0, 10, timeout_s=5.0)])
    assert abs(warm.mean() - 0.8) < RIG.sonar_accuracy_m

    # REP 117: nothing in range -> +inf, closer than min_range -> -inf, beyond max -> +inf.
    for distance, expected in ((math.inf, math.inf), (0.01, -math.inf), (4.5, math.inf)):
        t0 = time.monotonic()
        emulators.set_state('sonar', SonarPhysicalState(distance))
        got = fresh(ranges, t0, 3, timeout_s=5.0)
        assert all(m.range == expected for m in got), (distance, [m.range for m in got])
    assert_never_nan(ranges)
    assert process.stop() == 0  # clean exit on SIGINT


def test_gy95t_node(emulators: Emulators, launcher, probe) -> None:
    """Module configuration, SI values and covariances vs truth, garbage, unplug/replug."""
    driver = DRIVERS['gy95t']
    imu = probe.record(driver.topic, Imu)
    diagnostics = probe.record('/diagnostics', DiagnosticArray)
    process = start(launcher, driver, emulators)
    n = 150
    messages = fresh(imu, 0.0, n, timeout_s=20.0, skip=0)
    # The module was configured: rate from the rig, ranges as in gy95t.yaml, continuous.
    assert emulators.imu.rate_hz == RIG.imu_rate_hz
    assert emulators.imu.range_reg == range_register(1, 1, 0, horizontal=True)
    assert emulators.imu.output_mode == 0
    acc = np.array([[m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z]
                    for m in messages])  # fmt: skip
    rate = np.array([[m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z]
                     for m in messages])  # fmt: skip
    # Means within 4 sigma of the mean of n samples (+ half an LSB of rounding).
    acc_tol = 4.0 * RIG.imu_accel_accuracy_m_s2 / math.sqrt(n) + ACCEL_LSB_M_S2 / 2
    rate_tol = 4.0 * RIG.imu_gyro_accuracy_rad_s / math.sqrt(n) + GYRO_LSB_RAD_S / 2
    np.testing.assert_allclose(acc.mean(axis=0), IMU_TRUTH.specific_force_m_s2, atol=acc_tol)
    np.testing.assert_allclose(rate.mean(axis=0), IMU_TRUTH.angular_rate_rad_s, atol=rate_tol)
    check_truth(driver, messages, n_sigma=6.0)
    q_true = np.asarray(IMU_TRUTH.orientation_wxyz)
    for m in messages:
        assert m.header.frame_id == 'tip_imu'
        q = np.array([m.orientation.w, m.orientation.x, m.orientation.y, m.orientation.z])
        np.testing.assert_allclose(q, q_true, atol=3e-4)  # 1e-4 register steps, renormalised
        np.testing.assert_allclose(
            np.reshape(m.linear_acceleration_covariance, (3, 3)),
            np.eye(3) * RIG.imu_accel_accuracy_m_s2**2,
            rtol=1e-9,
        )
        np.testing.assert_allclose(
            np.reshape(m.angular_velocity_covariance, (3, 3)),
            np.eye(3) * RIG.imu_gyro_accuracy_rad_s**2,
            rtol=1e-9,
        )
        assert list(m.orientation_covariance) == [0.0] * 9  # unknown (REP 145)
    stamps = stamps_ns(messages)
    assert all(b > a for a, b in itertools.pairwise(stamps))
    # After the replug the module is back at its factory ranges: the driver re-configures.
    check_garbage_and_replug('gy95t', emulators, process, imu, diagnostics)
    assert emulators.imu.range_reg == range_register(1, 1, 0, horizontal=True)
    assert_never_nan(imu)
    assert process.stop() == 0  # clean exit on SIGINT


# The commands restart the 10 ms frame schedule, so frame 30 is due 0.5 ms before this window
# ends and carries the bias. A window timed from the host's receipt of the echo lets it through
# whenever the host reads it 0.5 ms later, relative to its due time, than it read the echo
# (CI hit this at 0.3 s, where that margin is a whole 10 ms frame).
CALIBRATION_S = 0.3005


def wait_imu_disconnected(diagnostics: Any, t0_s: float) -> None:
    """Until /diagnostics reports the gy95t link down (after ``t0_s``)."""
    wait_status(
        diagnostics,
        'gy95t',
        t0_s,
        lambda s: s.level == DiagnosticStatus.ERROR and 'disconnected' in s.message,
        5.0,
        'ERROR after unplug',
    )


def test_gy95t_calibrates_before_publishing(tmp_path: Path, launcher, probe) -> None:
    """The first message after each calibration is unbiased: at start-up, and after a replug
    with a new bias (the module re-configured while the driver is already reading)."""
    driver = DRIVERS['gy95t']
    biased = Emulators(
        tmp_path / 'dev',
        accel_bias_m_s2=(0.3, -0.2, 0.1),  # 30 sigma: unmistakable if it leaked through
        gyro_bias_rad_s=(0.02, 0.0, 0.0),
        calibration_duration_s=CALIBRATION_S,
    )
    try:
        imu = probe.record(driver.topic, Imu)
        diagnostics = probe.record('/diagnostics', DiagnosticArray)
        start(
            launcher,
            driver,
            biased,
            calibrate_on_start=True,
            calibration_duration_s=CALIBRATION_S,
        )
        messages = fresh(imu, 0.0, 30, timeout_s=20.0, skip=0)
        assert not biased.imu.calibrating
        assert list(biased.imu.accel_bias_m_s2) == [0.0, 0.0, 0.0]
        check_truth(driver, messages, n_sigma=6.0)  # the very first message is unbiased

        # Unplugged, the module drifts; after the replug the driver re-calibrates it.
        t_unplug = time.monotonic()
        biased.unplug(driver.device)
        wait_imu_disconnected(diagnostics, t_unplug)

        def drift() -> None:
            biased.imu.accel_bias_m_s2[:] = (-0.25, 0.3, -0.15)
            biased.imu.gyro_bias_rad_s[:] = (0.0, -0.02, 0.01)

        biased.call(drift)
        t_replug = time.monotonic()
        biased.replug(driver.device)
        messages = fresh(imu, t_replug, 30, timeout_s=20.0, skip=0)
        assert list(biased.imu.accel_bias_m_s2) == [0.0, 0.0, 0.0]
        check_truth(driver, messages, n_sigma=6.0)  # the first message after the replug too
    finally:
        biased.close()


def test_encoder_node(emulators: Emulators, launcher, probe) -> None:
    """Angles vs truth, garbage, unplug/replug, unwrapping, channel faults, a silent board."""
    driver = DRIVERS['encoder']
    joints = probe.record(driver.topic, JointState)
    diagnostics = probe.record('/diagnostics', DiagnosticArray)
    process = start(launcher, driver, emulators, **ENCODER_PARAMS)
    messages = fresh(joints, 0.0, 20, timeout_s=20.0, skip=0)
    assert emulators.encoders.period_ms == 10  # SET_PERIOD arrived
    check_truth(driver, messages, n_sigma=0.0)
    # Exact to the 12-bit resolution: within half a count of the true angle.
    truth = np.asarray(ENCODER_DIRECTIONS) * np.asarray(ENCODER_TRUTH.angles_rad)
    assert np.all(np.abs(np.asarray(messages[-1].position) - truth) <= RAD_PER_COUNT / 2 + 1e-12)
    check_garbage_and_replug('encoder', emulators, process, joints, diagnostics)

    # Unwrap: turn enc_0 past +pi in steps well under half a turn; it must not jump by 2 pi.
    angles = list(ENCODER_TRUTH.angles_rad)
    for a0 in (2.9, 3.1, 3.3, 3.6, 4.5, 6.0, 7.0):
        angles[0] = a0
        t0 = time.monotonic()
        emulators.set_state('encoders', EncoderPhysicalState(tuple(angles)))
        expected = expected_encoder_angles(angles)
        wait_for(
            lambda e=expected, t=t0: any(
                np.allclose(m.position, e, rtol=0.0, atol=1e-9) for _r, m in after(joints, t)
            ),
            5.0,
            f'enc_0 at {a0} rad',
        )
    assert joints.last().position[0] == pytest.approx(7.0, abs=RAD_PER_COUNT)

    # A faulted channel: whole messages withheld, WARN on /diagnostics naming the channel.
    t_fault = time.monotonic()
    emulators.call(lambda: emulators.encoders.set_fault(2, True))
    t_warn, _warn = wait_status(
        diagnostics,
        'encoder',
        t_fault,
        lambda s: s.level == DiagnosticStatus.WARN and 'enc_2' in s.message,
        5.0,
        'fault WARN',
    )
    sent = emulators.encoders.frames_sent
    wait_for(lambda: emulators.encoders.frames_sent >= sent + 20, 5.0, '20 faulted frames')
    assert after(joints, t_warn + 0.1) == []  # nothing published while faulted
    _t, counted = wait_status(
        diagnostics,
        'encoder',
        t_warn,
        lambda s: int(values(s).get('frames_faulted', '0')) >= 20,
        5.0,
        'frames_faulted on /diagnostics',
    )
    assert int(values(counted)['fault_enc_2']) >= 20
    assert 'enc_2' in values(counted)['last_error']
    t_clear = time.monotonic()
    emulators.call(lambda: emulators.encoders.set_fault(2, False))
    resumed = fresh(joints, t_clear, 5, timeout_s=5.0)
    np.testing.assert_allclose(resumed[-1].position, expected_encoder_angles(angles), atol=1e-9)
    wait_status(diagnostics, 'encoder', t_clear, lambda s: s.level == DiagnosticStatus.OK, 5.0,
                'OK after the fault cleared')  # fmt: skip

    # A silent board (connected, no frames): WARN 'no valid frame', nothing published.
    t_quiet = time.monotonic()
    emulators.call(lambda: emulators.encoders.dropout(True))
    t_stale, _stale = wait_status(
        diagnostics,
        'encoder',
        t_quiet,
        lambda s: s.level == DiagnosticStatus.WARN and 'no valid frame' in s.message,
        5.0,
        'stale WARN',
    )
    assert after(joints, t_stale) == []
    t_talk = time.monotonic()
    emulators.call(lambda: emulators.encoders.dropout(False))
    fresh(joints, t_talk, 3, timeout_s=5.0)
    wait_status(diagnostics, 'encoder', t_talk, lambda s: s.level == DiagnosticStatus.OK, 5.0,
                'OK after the board talks again')  # fmt: skip
    assert_never_nan(joints)
    assert process.stop() == 0  # clean exit on SIGINT


def test_a_driver_is_a_managed_node(emulators: Emulators, launcher, probe) -> None:
    """``autostart: false``: the encoder driver waits unconfigured with the port closed;
    configure opens it (the board gets its SET_PERIOD) but sends nothing, activate lets the
    angles out, deactivate holds them back, cleanup closes the port, and it comes back."""
    from contiro_ros_common.lifecycle import change_state, get_state

    driver = DRIVERS['encoder']
    joints = probe.record(driver.topic, JointState)
    diagnostics = probe.record('/diagnostics', DiagnosticArray)
    process = start(launcher, driver, emulators, autostart=False, **ENCODER_PARAMS)

    def lifecycle_reported(state: str, t0_s: float) -> tuple[float, DiagnosticStatus]:
        return wait_status(
            diagnostics,
            'encoder',
            t0_s,
            lambda s: values(s).get('lifecycle') == state,
            5.0,
            f'lifecycle {state} on /diagnostics',
        )

    lifecycle_reported('unconfigured', 0.0)
    assert get_state(probe.node, 'encoder') == 'unconfigured'
    time.sleep(0.5)
    assert emulators.encoders.period_ms == 50, 'unconfigured, the port must stay closed'
    assert joints.count() == 0

    assert change_state(probe.node, 'encoder', 'configure')
    assert get_state(probe.node, 'encoder') == 'inactive'
    wait_for(lambda: emulators.encoders.period_ms == 10, 5.0, 'SET_PERIOD after configure')
    lifecycle_reported('inactive', 0.0)
    time.sleep(0.5)
    assert joints.count() == 0, 'inactive, nothing is published'

    assert change_state(probe.node, 'encoder', 'activate')
    t_active = time.monotonic()
    messages = fresh(joints, t_active, 10, timeout_s=5.0, skip=0)
    check_truth(driver, messages, n_sigma=0.0)
    lifecycle_reported('active', t_active)

    assert change_state(probe.node, 'encoder', 'deactivate')
    t_inactive = time.monotonic()
    time.sleep(0.5)
    # what was in flight when the answer came may still arrive, nothing after
    assert len(after(joints, t_inactive + 0.1)) == 0, 'deactivated, nothing is published'

    assert change_state(probe.node, 'encoder', 'cleanup')
    t_clean = time.monotonic()
    assert get_state(probe.node, 'encoder') == 'unconfigured'
    lifecycle_reported('unconfigured', t_clean)
    emulators.call(lambda: setattr(emulators.encoders, 'period_ms', 50))
    assert change_state(probe.node, 'encoder', 'configure')
    wait_for(lambda: emulators.encoders.period_ms == 10, 5.0, 'the port reopened')
    assert change_state(probe.node, 'encoder', 'activate')
    fresh(joints, time.monotonic(), 5, timeout_s=5.0, skip=0)
    assert process.stop() == 0


@pytest.mark.parametrize(
    ('name', 'parameters', 'named'),
    [
        ('hcsr04', {'period_ms': 20}, 'period_ms'),  # below the HC-SR04's 60 ms cycle
        ('encoder', {'directions': [1, 0, 1, 1]}, 'directions'),
    ],
)
def test_bad_parameters_refuse_to_start(
    name: str, parameters: dict[str, object], named: str, emulators: Emulators, launcher
) -> None:
    process = start(launcher, DRIVERS[name], emulators, **parameters)
    assert process.wait(timeout_s=20.0) == 2
    assert named in process.output()


# ------------------------------------------------------------------------------- config files
@pytest.mark.parametrize('name', ['hcsr04', 'gy95t', 'encoder'])
def test_config_yaml_sets_every_parameter_with_its_type(name: str) -> None:
    import importlib

    import yaml

    module = importlib.import_module(f'contiro_drivers.{name}_node')
    specs = module.parameter_specs(60) if name == 'hcsr04' else module.parameter_specs()
    document = yaml.safe_load((CONFIG / f'{name}.yaml').read_text())
    assert list(document) == [name]  # node-name scoped
    params = document[name]['ros__parameters']
    # every parameter but the required ones (port: given per graph / launch, never guessed)
    assert set(params) == {spec.name for spec in specs if not spec.required}
    assert {spec.name for spec in specs if spec.required} == {'port'}
    for spec in specs:
        if spec.required:
            continue
        value = params[spec.name]
        assert type(value) is type(spec.default), (spec.name, value)  # floats carry a dot
        assert spec.check(value) is None, spec.check(value)
        if isinstance(spec.default, list):
            assert all(type(v) is type(spec.default[0]) for v in value), spec.name


# ------------------------------------------------------------------------------- case 1 and 5
UNPLUG_TRIALS = 3
GARBAGE_S = 3.0
LINE_RATE_B_S = 115200 // 10  # 8N1: 10 bits a byte


@pytest.mark.parametrize('name', ['hcsr04', 'gy95t', 'encoder'])
def test_unplug_is_reported_at_once_and_data_is_back_within_1_s(
    name: str, emulators: Emulators, launcher, probe
) -> None:
    """Unplug: ERROR on /diagnostics within 0.5 s, published on the status change (the periodic
    report is set to 30 s, so none falls inside the test); replug: data within 1 s, and the
    OK status published at once too. Three trials each, figures printed."""
    driver = DRIVERS[name]
    data = probe.record(driver.topic, driver.message_type)
    diagnostics = probe.record('/diagnostics', DiagnosticArray)
    extra = ENCODER_PARAMS if name == 'encoder' else {}
    process = start(launcher, driver, emulators, diagnostics_period_s=30.0, **extra)
    fresh(data, 0.0, 10, timeout_s=20.0, skip=0)
    pid = process.pid
    reported, back, ok_again = [], [], []
    for _ in range(UNPLUG_TRIALS):
        fresh(data, time.monotonic(), 5, timeout_s=5.0, skip=0)
        t_unplug = time.monotonic()
        emulators.unplug(driver.device)
        t_error, error = wait_status(
            diagnostics,
            name,
            t_unplug,
            lambda s: s.level == DiagnosticStatus.ERROR,
            5.0,
            'ERROR after unplug',
        )
        assert 'disconnected' in error.message
        reported.append(t_error - t_unplug)
        time.sleep(0.3)
        assert after(data, t_error + 0.1) == [], 'published while unplugged'
        t_replug = time.monotonic()
        emulators.replug(driver.device)
        wait_for(lambda t=t_replug: len(after(data, t)) >= 1, 5.0, 'data after replug')
        back.append(after(data, t_replug)[0][0] - t_replug)
        t_ok, _ok = wait_status(
            diagnostics,
            name,
            t_replug,
            lambda s: s.level == DiagnosticStatus.OK,
            5.0,
            'OK after replug',
        )
        ok_again.append(t_ok - t_replug)
    print(
        f'\n[{name}] unplug -> ERROR on /diagnostics: '
        f'{", ".join(f"{v:.3f}" for v in reported)} s; replug -> data: '
        f'{", ".join(f"{v:.3f}" for v in back)} s; replug -> OK: '
        f'{", ".join(f"{v:.3f}" for v in ok_again)} s'
    )
    assert max(reported) <= 0.5, f'fault reported {max(reported):.3f} s after unplug'
    assert max(back) <= 1.0, f'data back {max(back):.3f} s after replug'
    assert max(ok_again) <= 1.0
    assert process.is_running() and process.pid == pid
    check_truth(driver, fresh(data, time.monotonic(), 5, timeout_s=5.0), n_sigma=6.0)
    assert_never_nan(data)


@pytest.mark.parametrize('name', ['hcsr04', 'gy95t', 'encoder'])
def test_random_bytes_at_line_rate_then_clean_recovery(
    name: str, emulators: Emulators, launcher, probe
) -> None:
    """Case 5 at driver level: the device's emulator stops and the line carries only random
    bytes at the full 115200 baud for a few seconds. The driver keeps running, publishes no
    non-finite value (Range: only the REP 117 infinities), and once the device talks again
    publishes right values within 1 s."""
    driver = DRIVERS[name]
    data = probe.record(driver.topic, driver.message_type)
    diagnostics = probe.record('/diagnostics', DiagnosticArray)
    extra = ENCODER_PARAMS if name == 'encoder' else {}
    process = start(launcher, driver, emulators, **extra)
    fresh(data, 0.0, 10, timeout_s=20.0, skip=0)
    pid = process.pid
    device = emulators.devices[driver.device]
    rng = np.random.default_rng(13)
    emulators.pause(driver.device, True)
    t0 = time.monotonic()
    sent = 0
    while (elapsed := time.monotonic() - t0) < GARBAGE_S:
        due = int(elapsed * LINE_RATE_B_S) - sent
        if due > 0:
            sent += device.write(rng.integers(0, 256, due, dtype=np.uint8).tobytes())
        time.sleep(0.005)
    rate = sent / (time.monotonic() - t0)
    assert process.is_running() and process.pid == pid, 'the driver died on garbage'
    _t, stale = wait_status(
        diagnostics, name, t0, lambda s: s.level != DiagnosticStatus.OK, 5.0, 'not OK'
    )
    t_resume = time.monotonic()
    emulators.pause(driver.device, False)
    wait_for(lambda: len(after(data, t_resume)) >= 1, 5.0, 'data after the garbage')
    first = after(data, t_resume)[0][0] - t_resume
    check_truth(driver, fresh(data, t_resume, 5, timeout_s=5.0, skip=2), n_sigma=6.0)
    _t, report = wait_status(
        diagnostics,
        name,
        t_resume,
        lambda s: s.level == DiagnosticStatus.OK and int(values(s).get('bytes_discarded', '0')) > 0,
        5.0,
        'OK with discarded bytes counted',
    )
    published_during = len([1 for t, _m in after(data, t0) if t < t_resume])
    print(
        f'\n[{name}] {sent} random bytes in {GARBAGE_S:.0f} s ({rate:.0f} B/s): '
        f'{published_during} messages published meanwhile (all finite), status '
        f'"{stale.message}", bytes_discarded {values(report)["bytes_discarded"]}; '
        f'data {first:.3f} s after the device talked again'
    )
    assert first <= 1.0
    assert rate > 0.9 * LINE_RATE_B_S
    assert process.is_running() and process.pid == pid
    assert_never_nan(data)
