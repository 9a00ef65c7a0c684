"""Encoder board driver: ENCODERS frames -> /encoders/joint_states (enc_0..enc_3, rad).

Thin node over :mod:`contiro_drivers.board_protocol` (framing), :mod:`contiro_drivers.encoder`
(12-bit counts -> unwrapped angles: ``angle = direction * (C - offset_counts) * 2 pi / 4096``)
and :mod:`contiro_drivers.serial_link` (reconnecting port). On every (re)connect it sends
SET_PERIOD (``period_ms``) and re-arms the unwrapper (the shafts may have moved while the
board was away, so the first sample again picks the turn in [-pi, pi)).

Faults: a frame in which any channel has its fault bit set (magnet missing/too weak) is NOT
published at all (no stale or partial JointState); it is counted (``frames_faulted`` and
``fault_enc_k`` per channel) and /diagnostics goes WARN naming the channels until a clean frame
arrives. The healthy channels keep being tracked by the unwrapper meanwhile; the faulted one
keeps its last turn count (see :mod:`contiro_drivers.encoder` for the speed limit this implies).
Frames with another channel count than 4 are dropped (``wrong_channel_count``).

Messages carry position only, stamped on the node clock when the bytes were read (frames that
queued up in one read are back-dated by ``period_ms``, so stamps strictly increase).
/diagnostics as for the other serial drivers: ERROR while disconnected, WARN when stale or
faulted, counters of frames, CRC/length errors, lost frames, reconnects and the last error.
"""

from __future__ import annotations

import time

import numpy as np
from builtin_interfaces.msg import Time
from rclpy.node import Node
from sensor_msgs.msg import JointState

from contiro_drivers.board_protocol import (
    BOARD_KIND_ENCODER,
    TYPE_ENCODERS,
    TYPE_HEARTBEAT,
    BoardFrameDecoder,
    EncoderReading,
    FrameDecodeError,
    decode_encoders,
    decode_heartbeat,
    encode_set_period,
)
from contiro_drivers.encoder import COUNTS_PER_REV, EncoderUnwrapper
from contiro_drivers.serial_link import LinkHealth, SerialLink, receipt_stamps_ns
from contiro_ros_common.conversions import ENCODER_JOINTS, joint_state
from contiro_ros_common.diagnostics import ERROR, OK, WARN, DiagnosticsReporter
from contiro_ros_common.node_main import StartupError, main_for
from contiro_ros_common.params import (
    ParamSpec,
    add_validation,
    declare_parameters,
    declare_rig_parameters,
)
from contiro_ros_common.qos import SENSOR_QOS

LEVELS = {'OK': OK, 'WARN': WARN, 'ERROR': ERROR}
N_CHANNELS = len(ENCODER_JOINTS)


def parameter_specs() -> list[ParamSpec]:
    """This node's parameters (the rig.* ones are declared separately)."""
    return [
        ParamSpec('port', '/dev/ttyACM1', 'serial device of the encoder board', read_only=True),
        ParamSpec('baud_rate', 115200, 'line speed (nominal on USB-CDC)', 1200, 4_000_000, True),
        ParamSpec(
            'period_ms', 10, 'frame period sent to the board with SET_PERIOD [ms]', 1, 1000, True
        ),
        ParamSpec(
            'offset_counts',
            [0] * N_CHANNELS,
            'raw count that means 0 rad, per channel enc_0..enc_3',
            0,
            COUNTS_PER_REV - 1,
            True,
        ),
        ParamSpec('directions', [1] * N_CHANNELS, '+1 or -1 per channel enc_0..enc_3', -1, 1, True),
        ParamSpec('read_rate_hz', 250.0, 'port polling rate [Hz]', 20.0, 2000.0, True),
        ParamSpec('reconnect_min_backoff_s', 0.05, 'first reconnect delay [s]', 0.001, 10.0, True),
        ParamSpec('reconnect_max_backoff_s', 0.5, 'reconnect delay cap [s]', 0.001, 60.0, True),
        ParamSpec(
            'stale_timeout_s', 0.2, 'no valid frame for this long -> WARN [s]', 0.01, 60.0, True
        ),
        ParamSpec(
            'diagnostics_period_s', 1.0, '/diagnostics publishing period [s]', 0.1, 60.0, True
        ),
    ]


class EncoderNode(Node):
    """Driver of the encoder board (see the module docstring)."""

    def __init__(self) -> None:
        super().__init__('encoder')
        self.rig = declare_rig_parameters(self)
        if self.rig.encoder_bits != 12:
            raise StartupError(f'rig.encoder_bits = {self.rig.encoder_bits}; the board sends 12')
        specs = parameter_specs()
        p = declare_parameters(self, specs)
        add_validation(self, specs)
        if p['reconnect_min_backoff_s'] > p['reconnect_max_backoff_s']:
            raise StartupError('reconnect_min_backoff_s must be <= reconnect_max_backoff_s')
        offsets, directions = list(p['offset_counts']), list(p['directions'])
        if len(offsets) != N_CHANNELS or len(directions) != N_CHANNELS:
            raise StartupError(f'offset_counts and directions need {N_CHANNELS} entries each')
        if any(d not in (-1, 1) for d in directions):
            raise StartupError(f'directions must be +1 or -1, got {directions}')
        self._unwrapper = EncoderUnwrapper(N_CHANNELS, offsets, directions)
        self._period_ms = int(p['period_ms'])
        if p['stale_timeout_s'] <= 2e-3 * self._period_ms:
            raise StartupError('stale_timeout_s must exceed two measurement periods (period_ms)')
        self._decoder = BoardFrameDecoder()
        self._host_seq = 0
        self._last_ns: int | None = None
        self._fault_text = ''
        self._wrong_board = ''
        self._diag = DiagnosticsReporter(
            self,
            hardware_id=f'encoder board at {p["port"]}',
            period_s=float(p['diagnostics_period_s']),
        )
        self._diag.set_value('port', p['port'])
        self._diag.set_value('period_ms', self._period_ms)
        self._publisher = self.create_publisher(JointState, '/encoders/joint_states', SENSOR_QOS)
        self._link = SerialLink(
            str(p['port']),
            int(p['baud_rate']),
            reconnect_min_s=float(p['reconnect_min_backoff_s']),
            reconnect_max_s=float(p['reconnect_max_backoff_s']),
            on_connect=self._on_connect,
            on_disconnect=self._on_disconnect,
        )
        self._health = LinkHealth(self._link, float(p['stale_timeout_s']))
        if not self._link.open():
            self.get_logger().warning(
                f'{self._link.path} not available ({self._link.stats.last_error}); retrying'
            )
        self._update_status()
        self.create_timer(1.0 / float(p['read_rate_hz']), self._on_read_timer)

    # ------------------------------------------------------------------ link events
    def _on_connect(self) -> None:
        self._decoder.reset()
        self._unwrapper.reset()
        self._fault_text = ''
        self._wrong_board = ''
        self._link.write(encode_set_period(self._period_ms, self._host_seq))
        self._host_seq = (self._host_seq + 1) & 0xFF
        self.get_logger().info(
            f'connected to {self._link.path}, SET_PERIOD {self._period_ms} ms sent'
        )

    def _on_disconnect(self, reason: str) -> None:
        self._diag.error(reason)
        self.get_logger().warning(f'lost {self._link.path}: {reason}; reconnecting')

    # ------------------------------------------------------------------ reading
    def _on_read_timer(self) -> None:
        data = self._link.poll()
        if data:
            frames = self._decoder.feed(data)
            stamps = iter(self._stamps(sum(f.frame_type == TYPE_ENCODERS for f in frames)))
            for frame in frames:
                try:
                    if frame.frame_type == TYPE_ENCODERS:
                        self._on_encoders(decode_encoders(frame), next(stamps))
                    elif frame.frame_type == TYPE_HEARTBEAT:
                        heartbeat = decode_heartbeat(frame)
                        self._diag.count('heartbeats')
                        self._diag.set_value('firmware_version', heartbeat.firmware_version)
                        self._wrong_board = (
                            ''
                            if heartbeat.board_kind == BOARD_KIND_ENCODER
                            else f'board kind {heartbeat.board_kind} answers, expected '
                            f'{BOARD_KIND_ENCODER} (encoder)'
                        )
                    else:
                        self._diag.count('unexpected_frames')
                except FrameDecodeError as error:
                    self._diag.count('payload_errors')
                    self._diag.error(str(error))
            self._sync_counters()
        self._update_status()

    def _stamps(self, count: int) -> list[Time]:
        """Receipt stamps on the node clock; frames that queued up are back-dated."""
        now_ns = self.get_clock().now().nanoseconds
        stamps = receipt_stamps_ns(now_ns, count, self._period_ms * 1_000_000, self._last_ns)
        if stamps:
            self._last_ns = stamps[-1]
        return [Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000) for ns in stamps]

    def _on_encoders(self, reading: EncoderReading, stamp: Time) -> None:
        if len(reading.counts) != N_CHANNELS:
            self._diag.count('wrong_channel_count')
            self._diag.error(f'ENCODERS frame with {len(reading.counts)} channels')
            return
        self._health.frame_received(time.monotonic())  # the board is alive, faulted or not
        angles = self._unwrapper.update(
            np.asarray(reading.counts, dtype=np.int64), np.asarray(reading.faults, dtype=bool)
        )
        if any(reading.faults):
            names = [n for n, f in zip(ENCODER_JOINTS, reading.faults, strict=True) if f]
            for name in names:
                self._diag.count(f'fault_{name}')
            self._diag.count('frames_faulted')
            text = 'encoder fault (magnet missing/weak): ' + ', '.join(names)
            if text != self._fault_text:
                self._diag.error(text)
            self._fault_text = text
            return
        self._fault_text = ''
        if not np.all(np.isfinite(angles)):
            self._diag.count('invalid_readings')
            return
        self._publisher.publish(joint_state(ENCODER_JOINTS, stamp, position=angles))
        self._diag.tick('published')

    # ------------------------------------------------------------------ diagnostics
    def _sync_counters(self) -> None:
        counters = self._diag.counters
        stats = self._decoder.stats
        counters['frames_ok'] = stats.frames_ok
        counters['crc_errors'] = stats.crc_errors
        counters['length_errors'] = stats.length_errors
        counters['bytes_discarded'] = stats.bytes_discarded
        counters['frames_lost'] = stats.frames_lost
        link = self._link.stats
        counters['reconnects'] = link.reconnects
        counters['disconnects'] = link.disconnects
        counters['open_failures'] = link.open_failures
        counters['write_errors'] = link.write_errors

    def _update_status(self) -> None:
        warning = self._fault_text or self._wrong_board
        level, message, changed = self._health.evaluate(time.monotonic(), warning)
        if changed:
            self._sync_counters()
            if not self._link.connected:
                self._diag.last_error = self._link.stats.last_error
            self._diag.set_value('link', self._link.state)
            self._diag.set_status(LEVELS[level], message)
            self._diag.publish()
        elif level != 'OK':  # keep text and counters current for the periodic report
            self._diag.message = message
            if not self._link.connected:
                self._sync_counters()
                self._diag.last_error = self._link.stats.last_error

    def shutdown(self) -> None:
        self._link.close()


main = main_for(EncoderNode)
