"""HC-SR04 sonar board driver: serial frames -> /tip/range (sensor_msgs/Range, REP 117).

Thin node over :mod:`contiro_drivers.board_protocol` (framing, echo time -> distance, REP 117
mapping) and :mod:`contiro_drivers.serial_link` (reconnecting port). A read timer polls the
port (``read_rate_hz``); every RANGE frame becomes one Range message stamped on the node clock
when its bytes were read (frames that queued up in one read are back-dated by ``period_ms``,
so stamps strictly increase). On every (re)connect the node sends SET_PERIOD (``period_ms``).

Range values: +inf = no echo or beyond ``rig.sonar_max_range_m``, -inf = closer than
``rig.sonar_min_range_m``, else the distance (m); NaN is never published (such a reading is
counted as ``invalid_readings`` and dropped). ``variance`` = ``rig.sonar_accuracy_m``^2,
``field_of_view`` = ``rig.sonar_field_of_view_rad`` (the 15 deg cone), frame ``tip_sonar``.
With ``temperature_compensation`` the board's air temperature sets the speed of sound
(331.3 + 0.606 T m/s); without a thermometer, or with compensation off, 343.0 m/s is used.

/diagnostics (1 Hz, and at once on a status change): ERROR while disconnected, WARN when no
valid frame arrived for ``stale_timeout_s`` or the board announces another kind, counters of
frames, CRC/length errors, lost frames (SEQ), reconnects, the last error and the publish rate.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from sensor_msgs.msg import Range

from contiro_drivers.board_protocol import (
    BOARD_KIND_SONAR,
    SONAR_MIN_PERIOD_MS,
    TYPE_HEARTBEAT,
    TYPE_RANGE,
    BoardFrameDecoder,
    FrameDecodeError,
    Heartbeat,
    RangeReading,
    decode_heartbeat,
    decode_range,
    echo_time_to_range_m,
    encode_set_period,
    range_for_message,
)
from contiro_drivers.ros_serial_driver import (
    STAMP_SOURCE_SPEC,
    SerialDriverNode,
    link_parameter_specs,
    port_parameter_specs,
    set_stamp,
)
from contiro_ros_common.node_main import main_for
from contiro_ros_common.params import ParamSpec
from contiro_ros_common.qos import SENSOR_QOS


def parameter_specs(default_period_ms: int) -> list[ParamSpec]:
    """This node's parameters (the rig.* ones are declared separately)."""
    return [
        *port_parameter_specs(
            '/dev/ttyACM0', 'sonar board', 'line speed (nominal on USB-CDC)', 4_000_000
        ),
        ParamSpec(
            'period_ms',
            default_period_ms,
            'measurement period sent to the board with SET_PERIOD [ms] (default rig.sonar_cycle_s)',
            SONAR_MIN_PERIOD_MS,
            65535,
        ),
        ParamSpec(
            'temperature_compensation',
            True,
            "use the board's air temperature for the speed of sound (else 343.0 m/s)",
        ),
        ParamSpec('frame_id', 'tip_sonar', 'frame_id of the Range messages'),
        STAMP_SOURCE_SPEC,
        *link_parameter_specs(stale_timeout_s=0.5),
    ]


class Hcsr04Node(SerialDriverNode):
    """Driver of the HC-SR04 sensor board (see the module docstring)."""

    def __init__(self) -> None:
        super().__init__('hcsr04')
        p = self.declare_driver_parameters(parameter_specs(round(self.rig.sonar_cycle_s * 1000.0)))
        self._period_ms = int(p['period_ms'])
        self._compensate = bool(p['temperature_compensation'])
        self._frame_id = str(p['frame_id'])
        self._variance = self.rig.sonar_accuracy_m**2
        self._decoder = BoardFrameDecoder()
        self._host_seq = 0
        self._wrong_board = ''
        self._publisher = self.create_lifecycle_publisher(Range, '/tip/range', SENSOR_QOS)
        # One message for the node's life: only the stamp and the range change per frame.
        message = Range()
        message.header.frame_id = self._frame_id
        message.radiation_type = Range.ULTRASOUND
        message.field_of_view = float(self.rig.sonar_field_of_view_rad)
        message.min_range = float(self.rig.sonar_min_range_m)
        message.max_range = float(self.rig.sonar_max_range_m)
        message.variance = float(self._variance)
        self._message = message
        self._stamp = message.header.stamp
        self._temperature_c: float | None = None
        self.use_board_clock(p)
        self.start_driver(
            p,
            hardware='hc-sr04 board',
            frame_period_ns=self._period_ms * 1_000_000,
            values={'period_ms': self._period_ms},
        )

    def check_parameters(self, values: Mapping[str, Any]) -> str | None:
        if values['stale_timeout_s'] <= 2e-3 * values['period_ms']:
            return 'stale_timeout_s must exceed two measurement periods (period_ms)'
        return super().check_parameters(values)

    # ------------------------------------------------------------------ link events
    def on_connected(self) -> None:
        self._decoder.reset()
        self._wrong_board = ''
        frame = encode_set_period(
            self._period_ms, self._host_seq, min_period_ms=SONAR_MIN_PERIOD_MS
        )
        self._host_seq = (self._host_seq + 1) & 0xFF
        self._link.write(frame)
        self.get_logger().info(
            f'connected to {self._link.path}, SET_PERIOD {self._period_ms} ms sent'
        )

    # ------------------------------------------------------------------ reading
    def on_bytes(self, data: bytes, now_s: float) -> None:
        frames = self._decoder.feed(data)
        stamps = iter(self.receipt_stamps_ns(sum(f.frame_type == TYPE_RANGE for f in frames)))
        for frame in frames:
            try:
                if frame.frame_type == TYPE_RANGE:
                    reading = decode_range(frame)
                    stamp_ns = self.frame_stamp_ns(reading.board_time_us, next(stamps))
                    self._publish_range(reading, stamp_ns, now_s)
                elif frame.frame_type == TYPE_HEARTBEAT:
                    self._on_heartbeat(decode_heartbeat(frame))
                else:
                    self._diag.count('unexpected_frames')
            except FrameDecodeError as error:
                self._diag.count('payload_errors')
                self._diag.error(str(error))

    def _distance_m(self, echo_us: int, temperature_c: float | None) -> float | None:
        try:
            return echo_time_to_range_m(echo_us, temperature_c, compensate=self._compensate)
        except ValueError as error:  # implausible thermometer reading: fall back to 343 m/s
            self._diag.count('temperature_invalid')
            self._diag.error(str(error))
            return echo_time_to_range_m(echo_us, None, compensate=False)

    def _publish_range(self, reading: RangeReading, stamp_ns: int, now_s: float) -> None:
        self._health.frame_received(now_s)
        distance = self._distance_m(reading.echo_us, reading.temperature_c)
        value = range_for_message(distance, self.rig.sonar_min_range_m, self.rig.sonar_max_range_m)
        if math.isnan(value):
            self._diag.count('invalid_readings')
            return
        message = self._message
        set_stamp(self._stamp, stamp_ns)
        message.range = float(value)
        self._publisher.publish(message)
        self._diag.tick('published')
        if math.isinf(value):
            self._diag.count('no_echo' if value > 0 else 'too_close')
        if reading.temperature_c is not None:
            self._temperature_c = reading.temperature_c  # formatted once per report

    def _on_heartbeat(self, heartbeat: Heartbeat) -> None:
        self._diag.count('heartbeats')
        self._diag.set_value('firmware_version', heartbeat.firmware_version)
        if heartbeat.board_kind != BOARD_KIND_SONAR:
            self._wrong_board = (
                f'board kind {heartbeat.board_kind} answers, expected {BOARD_KIND_SONAR} (sonar)'
            )
            self._diag.error(self._wrong_board)
        else:
            self._wrong_board = ''

    # ------------------------------------------------------------------ diagnostics
    def parser_counters(self) -> Mapping[str, int]:
        stats = self._decoder.stats
        return {
            'frames_ok': stats.frames_ok,
            'crc_errors': stats.crc_errors,
            'length_errors': stats.length_errors,
            'bytes_discarded': stats.bytes_discarded,
            'frames_lost': stats.frames_lost,
        }

    def status_warning(self, now_s: float) -> str:
        return self._wrong_board

    def before_report(self) -> None:
        if self._temperature_c is not None:
            self._diag.set_value('air_temperature_c', f'{self._temperature_c:.2f}')


main = main_for(Hcsr04Node)
