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

import math
from collections.abc import Mapping
from typing import Any

from builtin_interfaces.msg import Time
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
from contiro_drivers.ros_serial_driver import (
    STAMP_SOURCE_SPEC,
    SerialDriverNode,
    link_parameter_specs,
    port_parameter_specs,
    set_stamp,
)
from contiro_ros_common.conversions import ENCODER_JOINTS, joint_state
from contiro_ros_common.node_main import StartupError, main_for
from contiro_ros_common.params import ParamSpec
from contiro_ros_common.qos import SENSOR_QOS

N_CHANNELS = len(ENCODER_JOINTS)


def parameter_specs() -> list[ParamSpec]:
    """This node's parameters (the rig.* ones are declared separately)."""
    return [
        *port_parameter_specs(
            '/dev/ttyACM1', 'encoder board', 'line speed (nominal on USB-CDC)', 4_000_000
        ),
        ParamSpec('period_ms', 10, 'frame period sent to the board with SET_PERIOD [ms]', 1, 1000),
        ParamSpec(
            'offset_counts',
            [0] * N_CHANNELS,
            'raw count that means 0 rad, per channel enc_0..enc_3',
            0,
            COUNTS_PER_REV - 1,
        ),
        ParamSpec('directions', [1] * N_CHANNELS, '+1 or -1 per channel enc_0..enc_3', -1, 1),
        STAMP_SOURCE_SPEC,
        *link_parameter_specs(stale_timeout_s=0.2),
    ]


class EncoderNode(SerialDriverNode):
    """Driver of the encoder board (see the module docstring)."""

    def __init__(self) -> None:
        super().__init__('encoder')
        if self.rig.encoder_bits != 12:
            raise StartupError(f'rig.encoder_bits = {self.rig.encoder_bits}; the board sends 12')
        p = self.declare_driver_parameters(parameter_specs())
        offsets, directions = list(p['offset_counts']), list(p['directions'])
        if len(offsets) != N_CHANNELS or len(directions) != N_CHANNELS:
            raise StartupError(f'offset_counts and directions need {N_CHANNELS} entries each')
        if any(d not in (-1, 1) for d in directions):
            raise StartupError(f'directions must be +1 or -1, got {directions}')
        self._unwrapper = EncoderUnwrapper(N_CHANNELS, offsets, directions)
        self._period_ms = int(p['period_ms'])
        self._decoder = BoardFrameDecoder()
        self._host_seq = 0
        self._fault_text = ''
        self._wrong_board = ''
        self._publisher = self.create_lifecycle_publisher(
            JointState, '/encoders/joint_states', SENSOR_QOS
        )
        # One message for the node's life: the names are set once, per frame only the stamp and
        # the positions (a copy of the unwrapper's array('d'), no float conversion per value)
        # change; publish serialises at once, so reusing the message is safe.
        self._message = joint_state(ENCODER_JOINTS, Time())
        self._stamp = self._message.header.stamp
        self.use_board_clock(p)
        self.start_driver(
            p,
            hardware='encoder board',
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
        self._unwrapper.reset()
        self._fault_text = ''
        self._wrong_board = ''
        self._link.write(encode_set_period(self._period_ms, self._host_seq))
        self._host_seq = (self._host_seq + 1) & 0xFF
        self.get_logger().info(
            f'connected to {self._link.path}, SET_PERIOD {self._period_ms} ms sent'
        )

    # ------------------------------------------------------------------ reading
    def on_bytes(self, data: bytes, now_s: float) -> None:
        frames = self._decoder.feed(data)
        stamps = iter(self.receipt_stamps_ns(sum(f.frame_type == TYPE_ENCODERS for f in frames)))
        for frame in frames:
            try:
                if frame.frame_type == TYPE_ENCODERS:
                    reading = decode_encoders(frame)
                    stamp_ns = self.frame_stamp_ns(reading.board_time_us, next(stamps))
                    self._on_encoders(reading, stamp_ns, now_s)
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

    def _on_encoders(self, reading: EncoderReading, stamp_ns: int, now_s: float) -> None:
        if len(reading.counts) != N_CHANNELS:
            self._diag.count('wrong_channel_count')
            self._diag.error(f'ENCODERS frame with {len(reading.counts)} channels')
            return
        self._health.frame_received(now_s)  # the board is alive, faulted or not
        angles = self._unwrapper.update_sample(reading.counts, reading.faults)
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
        if not all(map(math.isfinite, angles)):
            self._diag.count('invalid_readings')
            return
        set_stamp(self._stamp, stamp_ns)
        self._message.position = angles
        self._publisher.publish(self._message)
        self._diag.tick('published')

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
        return self._fault_text or self._wrong_board


main = main_for(EncoderNode)
