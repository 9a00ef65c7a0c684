"""GY-95T IMU driver: UART frames -> /tip/imu (sensor_msgs/Imu, SI, REP 145).

Thin node over :mod:`contiro_drivers.gy95t_protocol` (parser, commands, SI scaling) and
:mod:`contiro_drivers.serial_link` (reconnecting port). On every (re)connect (the module may
have been power-cycled) it configures the module: update rate (reg 0x02) from
``rig.imu_rate_hz``, mode/range register 0x07 written explicitly (``accel_range_idx``,
``gyro_range_idx``, ``mag_range_idx``, ``horizontal_mount``; the factory ranges are
UNCONFIRMED), continuous output (reg 0x03 = 0), then optionally accel/gyro calibration and save.

Frames are only published once the module has echoed the range command (so the scale is the
one written; earlier frames count as ``frames_before_config``). Unacknowledged commands are
re-sent every ``config_timeout_s``; with ``require_config_echo: false`` publishing starts one
``config_timeout_s`` after the commands were sent even without echoes. With
``calibrate_on_start`` nothing is published (the module must be kept still) until the stream
shows that the calibration finished (:mod:`contiro_drivers.gy95t_calibration`): once the
calibrate and the rate command are echoed, ``ceil(calibration_duration_s * rate * 1.05)``
frames are withheld (counted on the module's own clock, however late the host reads them; 5 %
for its clock error), and ``calibration_duration_s`` of host time must have passed since the
echo. Without echoes, both count from the moment the commands are trusted.

Message: linear_acceleration in m/s^2 (specific force, +g up at rest), angular_velocity in
rad/s, orientation = the module's quaternion (w, x, y, z) when ``orientation_source`` is
'quaternion' and |q| is within ``quaternion_tolerance`` of 1 (else orientation_covariance[0] =
-1, "not provided", counted as ``quaternion_invalid``). Covariances (REP 145, row-major, x y z):
diag(``rig.imu_accel_accuracy_m_s2``^2) and diag(``rig.imu_gyro_accuracy_rad_s``^2);
orientation diag(``orientation_stddev_rad``^2), all zeros (= unknown) when that is 0. Axes are
the module's; the mounting belongs in TF (frame ``tip_imu``). Stamped on the node clock when
the bytes were read (frames that queued up in one read are back-dated by 1 / rate, so stamps
strictly increase). Non-finite values are never published.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import Any

import numpy as np
from sensor_msgs.msg import Imu

from contiro_drivers.gy95t_calibration import (
    MODULE_RATE_TOLERANCE,
    CalibrationGate,
    CalibrationState,
)
from contiro_drivers.gy95t_protocol import (
    CMD_CALIBRATE_ACCEL_GYRO,
    CMD_CONTINUOUS_OUTPUT,
    CMD_SAVE,
    RATE_CODES,
    REG_MODE,
    CommandEcho,
    Gy95tFrame,
    Gy95tParser,
    ModeConfig,
    decode_sample,
    is_echo_of,
    mode_command,
    rate_command,
)
from contiro_drivers.ros_serial_driver import (
    SerialDriverNode,
    link_parameter_specs,
    port_parameter_specs,
    set_stamp,
)
from contiro_ros_common.node_main import StartupError, main_for
from contiro_ros_common.params import ParamSpec
from contiro_ros_common.qos import SENSOR_QOS


def parameter_specs() -> list[ParamSpec]:
    """This node's parameters (the rig.* ones are declared separately)."""
    return [
        *port_parameter_specs(
            '/dev/ttyUSB1', 'GY-95T', 'UART speed (module default 115200)', 921600
        ),
        ParamSpec('accel_range_idx', 1, 'accelerometer range index: +-2^(idx+1) g', 0, 3),
        ParamSpec('gyro_range_idx', 1, 'gyro range index: +-250*2^idx deg/s', 0, 3),
        ParamSpec('mag_range_idx', 0, 'magnetometer range index (reg 0x07 bits 5:4)', 0, 3),
        ParamSpec('horizontal_mount', True, 'reg 0x07 bit 7 (horizontal mounting)'),
        ParamSpec(
            'calibrate_on_start',
            False,
            'run the accel/gyro calibration (05 57) after every connect; keep the arm still',
        ),
        ParamSpec('calibration_duration_s', 7.0, 'no output while calibrating [s]', 0.0, 60.0),
        ParamSpec('save_settings', False, 'send save (05 55) after configuring'),
        ParamSpec(
            'config_timeout_s',
            0.5,
            're-send unacknowledged commands after [s]',
            0.05,
            10.0,
            live=True,
        ),
        ParamSpec(
            'require_config_echo',
            True,
            'publish only after the module echoed the range command',
        ),
        ParamSpec(
            'orientation_source',
            'quaternion',
            'orientation field: module quaternion, or none (covariance[0] = -1)',
            choices=('quaternion', 'none'),
        ),
        ParamSpec(
            'orientation_stddev_rad',
            0.0,
            'orientation 1-sigma per axis [rad]; 0 = unknown (zero covariance)',
            0.0,
            math.pi,
            live=True,
        ),
        ParamSpec(
            'quaternion_tolerance', 0.05, 'accept | |q| - 1 | up to this', 0.0, 0.5, live=True
        ),
        ParamSpec('frame_id', 'tip_imu', 'frame_id of the Imu messages'),
        *link_parameter_specs(stale_timeout_s=0.2),
    ]


def _diagonal(value: float) -> list[float]:
    return [value, 0.0, 0.0, 0.0, value, 0.0, 0.0, 0.0, value]


class Gy95tNode(SerialDriverNode):
    """Driver of the GY-95T attitude module (see the module docstring)."""

    def __init__(self) -> None:
        super().__init__('gy95t')
        p = self.declare_driver_parameters(parameter_specs())
        rate_hz = self.rig.imu_rate_hz
        if not float(rate_hz).is_integer() or int(rate_hz) not in RATE_CODES:
            raise StartupError(
                f'rig.imu_rate_hz = {rate_hz} is not a GY-95T rate ({sorted(RATE_CODES)} Hz)'
            )
        self._mode = ModeConfig(
            horizontal=bool(p['horizontal_mount']),
            gyro_range_idx=int(p['gyro_range_idx']),
            accel_range_idx=int(p['accel_range_idx']),
            mag_range_idx=int(p['mag_range_idx']),
        )
        self._mode_byte = self._mode.to_byte()
        self._mode_cmd = mode_command(self._mode)
        self._rate_cmd = rate_command(int(rate_hz))
        self._commands = [self._rate_cmd, self._mode_cmd, CMD_CONTINUOUS_OUTPUT]
        self._calibrate = bool(p['calibrate_on_start'])
        if self._calibrate:
            self._commands.append(CMD_CALIBRATE_ACCEL_GYRO)
        if p['save_settings']:
            self._commands.append(CMD_SAVE)
        self._calibration = CalibrationGate(
            float(p['calibration_duration_s']), rate_hz, MODULE_RATE_TOLERANCE
        )
        self._calibration_echoed = False
        self._config_timeout_s = float(p['config_timeout_s'])
        self._require_echo = bool(p['require_config_echo'])
        self._use_quaternion = p['orientation_source'] == 'quaternion'
        self._q_tolerance = float(p['quaternion_tolerance'])
        self._frame_id = str(p['frame_id'])
        self._accel_cov = _diagonal(self.rig.imu_accel_accuracy_m_s2**2)
        self._gyro_cov = _diagonal(self.rig.imu_gyro_accuracy_rad_s**2)
        self._orientation_cov = _diagonal(float(p['orientation_stddev_rad']) ** 2)
        self._no_orientation_cov = [-1.0] + [0.0] * 8
        self._parser = Gy95tParser()
        # Configuration state of the current connection.
        self._pending: list[bytes] = []
        self._sent_s = 0.0
        self._configured = False
        self._publisher = self.create_lifecycle_publisher(Imu, '/tip/imu', SENSOR_QOS)
        # One message for the node's life (publish serialises at once): the frame id and the
        # covariances are set here, per frame only the stamp, the vectors, the quaternion and
        # which orientation covariance (given / "not provided") is referenced change.
        self._accel_cov = np.array(self._accel_cov, dtype=np.float64)
        self._gyro_cov = np.array(self._gyro_cov, dtype=np.float64)
        self._orientation_cov = np.array(self._orientation_cov, dtype=np.float64)
        self._no_orientation_cov = np.array(self._no_orientation_cov, dtype=np.float64)
        message = Imu()
        message.header.frame_id = self._frame_id
        message.linear_acceleration_covariance = self._accel_cov
        message.angular_velocity_covariance = self._gyro_cov
        self._message = message
        self._stamp = message.header.stamp
        self._temperature_c: float | None = None
        self.start_driver(
            p,
            hardware='gy-95t',
            frame_period_ns=round(1e9 / rate_hz),
            values={'mode_register': f'0x{self._mode.to_byte():02X}', 'rate_hz': rate_hz},
        )

    def apply_parameters(self, changed: Mapping[str, Any]) -> None:
        super().apply_parameters(changed)
        if 'config_timeout_s' in changed:
            self._config_timeout_s = float(changed['config_timeout_s'])
        if 'quaternion_tolerance' in changed:
            self._q_tolerance = float(changed['quaternion_tolerance'])
        if 'orientation_stddev_rad' in changed:
            # a new array: a message being filled keeps the one it references
            self._orientation_cov = np.array(
                _diagonal(float(changed['orientation_stddev_rad']) ** 2), dtype=np.float64
            )

    # ------------------------------------------------------------------ configuration
    def on_connected(self) -> None:
        self._parser.reset()
        self._configured = False
        self._calibration.reset()
        self._calibration_echoed = False
        if self._calibrate:
            self._calibration.request()
        self._pending = list(self._commands)
        self._send_pending(time.monotonic())
        self.get_logger().info(f'connected to {self._link.path}, configuring the module')

    def _send_pending(self, now_s: float) -> None:
        self._sent_s = now_s
        for command in self._pending:
            self._link.write(command)

    def _on_echo(self, echo: CommandEcho, now_s: float) -> None:
        for command in self._pending:
            if is_echo_of(echo, command):
                self._pending.remove(command)
                if command == self._mode_cmd:
                    self._configured = True
                if command == CMD_CALIBRATE_ACCEL_GYRO:
                    self._calibration_echoed = True
                self._start_calibration(now_s)
                return
        if self._calibration_echoed and is_echo_of(echo, CMD_CALIBRATE_ACCEL_GYRO):
            # The module took a re-sent calibrate too and started over: so does the count.
            self._calibration.request()
            self._start_calibration(now_s)
            return
        self._diag.count('unexpected_echoes')

    def _start_calibration(self, now_s: float) -> None:
        """Count frames from the point of the stream where the module has taken the calibrate
        command and streams at the acknowledged rate (both echoed)."""
        if (
            self._calibration_echoed
            and self._rate_cmd not in self._pending
            and self._calibration.state is CalibrationState.REQUESTED
        ):
            self._calibration.start(now_s)

    def _check_config(self, now_s: float) -> None:
        if not self._pending or now_s - self._sent_s < self._config_timeout_s:
            return
        if not self._require_echo and not self._configured:
            self._configured = True  # the module does not echo: trust the commands
            if self._calibrate:
                # Bytes read from now on arrived config_timeout_s or more after the commands
                # were sent (this poll's read went to on_bytes first): the link delays bytes by
                # milliseconds, so their frames were sampled after the module took the command.
                self._calibration_echoed = True
                self._calibration.start(now_s)
            self._pending = []
            return
        self._diag.count('config_retries')
        self._send_pending(now_s)

    def on_disconnected(self, reason: str) -> None:
        self._configured = False

    # ------------------------------------------------------------------ reading
    def on_bytes(self, data: bytes, now_s: float) -> None:
        items = self._parser.feed(data)
        stamps = iter(self.receipt_stamps_ns(sum(isinstance(i, Gy95tFrame) for i in items)))
        for item in items:
            if isinstance(item, CommandEcho):
                self._on_echo(item, now_s)
            else:
                self._on_frame(item, next(stamps), now_s)

    def on_poll(self, now_s: float) -> None:
        if self._link.connected:
            self._check_config(now_s)

    def _on_frame(self, frame: Gy95tFrame, stamp_ns: int, now_s: float) -> None:
        self._health.frame_received(now_s)  # the module is alive (even if not yet usable)
        if not self._configured:
            self._diag.count('frames_before_config')
            return
        if not self._calibration.admit(now_s):
            self._diag.count('frames_while_calibrating')
            return
        if frame.covers(REG_MODE) and frame.register(REG_MODE) != self._mode_byte:
            self._diag.count('mode_mismatch')
            self._diag.error(f'frame reports reg 0x07 = 0x{frame.register(REG_MODE):02X}')
            return
        sample = decode_sample(frame, self._mode, quaternion_tolerance=self._q_tolerance)
        accel, gyro = sample.accel_m_s2, sample.gyro_rad_s
        if accel is None or gyro is None:
            self._diag.count('frames_incomplete')
            return
        isfinite = math.isfinite
        if not (
            isfinite(accel[0])
            and isfinite(accel[1])
            and isfinite(accel[2])
            and isfinite(gyro[0])
            and isfinite(gyro[1])
            and isfinite(gyro[2])
        ):
            self._diag.count('invalid_readings')
            return
        message = self._message
        set_stamp(self._stamp, stamp_ns)
        a, w = message.linear_acceleration, message.angular_velocity
        a.x, a.y, a.z = accel
        w.x, w.y, w.z = gyro
        q = sample.quaternion_wxyz
        if self._use_quaternion and sample.quaternion_valid and q is not None:
            o = message.orientation
            o.w, o.x, o.y, o.z = q
            message.orientation_covariance = self._orientation_cov
        else:
            if self._use_quaternion:
                self._diag.count('quaternion_invalid')
            o = message.orientation  # the message is reused: no stale quaternion
            o.w, o.x, o.y, o.z = 1.0, 0.0, 0.0, 0.0
            message.orientation_covariance = self._no_orientation_cov
        self._publisher.publish(message)
        self._diag.tick('published')
        if sample.temperature_c is not None:
            self._temperature_c = sample.temperature_c  # formatted once per report

    # ------------------------------------------------------------------ diagnostics
    def parser_counters(self) -> Mapping[str, int]:
        stats = self._parser.stats
        return {
            'frames_ok': stats.frames_ok,
            'checksum_errors': stats.checksum_errors,
            'length_errors': stats.length_errors,
            'echoes': stats.echoes,
            'bytes_discarded': stats.bytes_discarded,
        }

    def status_warning(self, now_s: float) -> str:
        if not self._configured:
            return 'configuring the module (waiting for its echo)'
        if self._calibration.active:
            return 'calibrating accelerometer and gyro: keep still'
        return ''

    def status_details(self) -> Mapping[str, object]:
        return {'configured': self._configured}

    def before_report(self) -> None:
        if self._temperature_c is not None:
            self._diag.set_value('temperature_c', f'{self._temperature_c:.2f}')


main = main_for(Gy95tNode)
