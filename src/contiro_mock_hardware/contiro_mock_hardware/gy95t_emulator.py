"""GY-95T 9-axis attitude module emulator (UART side), ROS-free and pty-free.

The emulator is a pure byte producer/consumer: ``feed(host_bytes)`` takes what the host wrote,
``produce(now_s, state)`` returns what the module sends back (command echoes, query replies and
the periodic data frames that fell due up to ``now_s``). ``EmulatorBinding`` (in
``sensor_board_emulator``) glues it to a pseudo-terminal.

Wire format (docs/hardware.md §2; docs/serial_protocols.md):

* data frame ``A4 03 <start_reg> <n> <n register bytes> <SUM>``, SUM = sum of all preceding bytes
  mod 256. Continuous output always starts at reg 0x08: the 32-byte form covers regs 0x08-0x22
  (n = 0x1B: accel, gyro, Euler, mag-cal level, temperature, magnetometer), the 40-byte form
  0x08-0x2A (n = 0x23, quaternion included). Which form the module sends is a configuration
  choice here (``Gy95tConfig.frame_bytes``), the facts do not say how the module decides.
* write command ``A4 06 <reg> <value> <SUM>``; the module echoes the four bytes ``A4 06 reg value``
  (no SUM). Calibrate (``05 57``) and factory reset (``05 AA``) echo ``A4 06 05 00``.
* order: the module takes a command at the poll that reads it; the frames that fell due by then
  were sampled before it and go out before its echo, so a frame after an echo in the stream was
  sampled after the command took effect (as on a device that streams in real time).
* query (our choice, the facts give no UART query request): in query mode (reg 0x03 = 1) the host
  sends ``A4 03 <start_reg> <n> <SUM>`` and the module answers with one data frame for regs
  ``start_reg .. start_reg+n-1`` (``start_reg + n <= 0x2C``). A query is answered in continuous
  mode too.

Scaling of the raw little-endian int16 values (docs/hardware.md §2.4), idx = range index in
reg 0x07:
accel g = v * 2^(idx+1) / 32768; gyro deg/s = v * (500/65536) * 2^idx; Euler deg = v/100;
temperature degC = v/100; quaternion = v/10000; magnetometer gauss = v * 2^(idx+1) / 32768
(the magnetometer unit is UNCONFIRMED, gauss is our assumption). Values saturate at int16.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from contiro_model.rig import RigParameters, load_rig

STANDARD_GRAVITY_M_S2 = 9.80665
HEADER = 0xA4
READ_OPCODE = 0x03
WRITE_OPCODE = 0x06
REGISTER_COUNT = 0x2C  # regs 0x00..0x2B; [RF] rejects start/end >= 0x2C
DATA_START_REG = 0x08
FRAME_32_REG_COUNT = 0x1B  # regs 0x08..0x22
FRAME_40_REG_COUNT = 0x23  # regs 0x08..0x2A

REG_BAUD = 0x01
REG_RATE = 0x02
REG_OUTPUT_MODE = 0x03
REG_OUTPUT_FORMAT = 0x04
REG_COMMAND = 0x05
REG_CALIBRATION = 0x06
REG_RANGE = 0x07

RATE_CODES_HZ: dict[int, float] = {0: 10.0, 1: 50.0, 2: 100.0, 3: 200.0}
OUTPUT_CONTINUOUS = 0x00
OUTPUT_QUERY = 0x01

CMD_SAVE = 0x55
CMD_FACTORY_RESET = 0xAA
CMD_CALIBRATE_ACCEL_GYRO = 0x57
CMD_MAG_CAL_START = 0x58
CMD_MAG_CAL_STOP = 0x59
CMD_MAG_CAL_SAVE = 0x5A

RANGE_HORIZONTAL_MOUNT_BIT = 0x80
INT16_MIN = -32768
INT16_MAX = 32767


def checksum8(data: bytes) -> int:
    """GY-95T checksum: sum of the bytes mod 256 (docs/hardware.md §2.3)."""
    return sum(data) & 0xFF


def command_bytes(reg: int, value: int) -> bytes:
    """Host -> module write command ``A4 06 reg value SUM`` (e.g. 100 Hz: ``A4 06 02 02 AE``)."""
    if not 0 <= reg <= 0xFF or not 0 <= value <= 0xFF:
        raise ValueError(f'reg and value must be bytes, got reg={reg}, value={value}')
    body = bytes((HEADER, WRITE_OPCODE, reg, value))
    return body + bytes((checksum8(body),))


def query_bytes(start_reg: int = DATA_START_REG, reg_count: int = FRAME_40_REG_COUNT) -> bytes:
    """Host -> module query request ``A4 03 start n SUM`` (our convention, see module doc)."""
    _check_reg_span(start_reg, reg_count)
    body = bytes((HEADER, READ_OPCODE, start_reg, reg_count))
    return body + bytes((checksum8(body),))


def _check_reg_span(start_reg: int, reg_count: int) -> None:
    if not 0 <= start_reg < REGISTER_COUNT or reg_count < 1:
        raise ValueError(f'bad register span start=0x{start_reg:02X} n={reg_count}')
    if start_reg + reg_count > REGISTER_COUNT:
        raise ValueError(
            f'register span 0x{start_reg:02X}+{reg_count} runs past 0x{REGISTER_COUNT - 1:02X}'
        )


def data_frame(start_reg: int, register_bytes: bytes) -> bytes:
    """Module -> host data frame ``A4 03 start n <regs> SUM`` for the given register bytes."""
    _check_reg_span(start_reg, len(register_bytes))
    body = bytes((HEADER, READ_OPCODE, start_reg, len(register_bytes))) + register_bytes
    return body + bytes((checksum8(body),))


def saturate_int16(value: float) -> int:
    """Round to the nearest integer and clip to the int16 range (NaN -> 0)."""
    if math.isnan(value):
        return 0
    if value >= INT16_MAX:
        return INT16_MAX
    if value <= INT16_MIN:
        return INT16_MIN
    return round(value)


def accel_lsb_per_m_s2(range_index: int) -> float:
    """Accelerometer counts per m/s^2: g = v * 2^(idx+1) / 32768 (idx 0 = +-2 g)."""
    _check_range_index(range_index)
    return 32768.0 / (2.0 ** (range_index + 1) * STANDARD_GRAVITY_M_S2)


def gyro_lsb_per_rad_s(range_index: int) -> float:
    """Gyro counts per rad/s: deg/s = v * (500/65536) * 2^idx (idx 0 = +-250 deg/s)."""
    _check_range_index(range_index)
    return 65536.0 / (500.0 * 2.0**range_index) * (180.0 / math.pi)


def mag_lsb_per_gauss(range_index: int) -> float:
    """Magnetometer counts per gauss, v * 2^(idx+1) / 32768 (unit UNCONFIRMED, see module doc)."""
    _check_range_index(range_index)
    return 32768.0 / 2.0 ** (range_index + 1)


def _check_range_index(range_index: int) -> None:
    if range_index not in (0, 1, 2, 3):
        raise ValueError(f'range index must be 0..3, got {range_index}')


def rate_code_for_hz(rate_hz: float) -> int:
    """Register 0x02 value for an output rate (10, 50, 100 or 200 Hz), else ValueError."""
    for code, hz in RATE_CODES_HZ.items():
        if math.isclose(rate_hz, hz):
            return code
    raise ValueError(f'GY-95T rate must be one of 10, 50, 100, 200 Hz, got {rate_hz}')


def range_register(
    accel_index: int, gyro_index: int, mag_index: int = 0, horizontal: bool = True
) -> int:
    """Register 0x07 value: bit7 horizontal mount, bits1:0 gyro, 3:2 accel, 5:4 mag index."""
    for idx in (accel_index, gyro_index, mag_index):
        _check_range_index(idx)
    value = gyro_index | (accel_index << 2) | (mag_index << 4)
    return value | (RANGE_HORIZONTAL_MOUNT_BIT if horizontal else 0)


def quaternion_to_euler_deg(q_wxyz: Sequence[float] | np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw [deg] (Z-Y-X intrinsic, aerospace) of a unit quaternion (w, x, y, z).

    The GY-95T's Euler convention is UNCONFIRMED; Z-Y-X is our assumption (docs).
    """
    w, x, y, z = (float(c) for c in q_wxyz)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    sin_pitch = max(-1.0, min(1.0, 2.0 * (w * y - z * x)))
    pitch = math.asin(sin_pitch)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return math.degrees(roll), math.degrees(pitch), math.degrees(yaw)


def _rotation_matrix(q_wxyz: Sequence[float] | np.ndarray) -> np.ndarray:
    w, x, y, z = (float(c) for c in q_wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


@dataclass(frozen=True)
class Gy95tRawSample:
    """The raw register contents of one sample (int16 counts, before the little-endian packing)."""

    accel: tuple[int, int, int]
    gyro: tuple[int, int, int]
    euler: tuple[int, int, int]  # roll, pitch, yaw in 0.01 deg
    mag_cal_level: int
    temperature: int  # 0.01 degC
    mag: tuple[int, int, int]
    quaternion: tuple[int, int, int, int]  # w, x, y, z (Q0..Q3) in 1e-4

    def data_registers(self) -> bytes:
        """Register bytes 0x08..0x2A (35 bytes), little-endian int16 as the module stores them."""
        out = bytearray()
        for v in (*self.accel, *self.gyro, *self.euler):
            out += _int16_le(v)
        if not 0 <= self.mag_cal_level <= 0xFF:
            raise ValueError(f'mag_cal_level must be a byte, got {self.mag_cal_level}')
        out.append(self.mag_cal_level)
        out += _int16_le(self.temperature)
        for v in (*self.mag, *self.quaternion):
            out += _int16_le(v)
        return bytes(out)

    def frame(self, frame_bytes: int = 40) -> bytes:
        """The 32- or 40-byte continuous-output frame of this sample."""
        regs = self.data_registers()
        if frame_bytes == 32:
            return data_frame(DATA_START_REG, regs[:FRAME_32_REG_COUNT])
        if frame_bytes == 40:
            return data_frame(DATA_START_REG, regs[:FRAME_40_REG_COUNT])
        raise ValueError(f'frame_bytes must be 32 or 40, got {frame_bytes}')


def _int16_le(value: int) -> bytes:
    if not INT16_MIN <= value <= INT16_MAX:
        raise ValueError(f'value {value} does not fit int16')
    return int(value).to_bytes(2, 'little', signed=True)


@dataclass(frozen=True)
class ImuPhysicalState:
    """True physical state at the IMU, all in the sensor frame except the orientation.

    specific_force_m_s2: what an ideal accelerometer measures, a - g (at rest and level: +9.81 on
    the up axis) [m/s^2]; angular_rate_rad_s: body rate [rad/s]; orientation_wxyz: unit quaternion
    of the sensor frame in the world frame; temperature_degc: die temperature [degC];
    magnetic_field_gauss: field in the sensor frame, None = rotate the emulator's world field.
    """

    specific_force_m_s2: Sequence[float] = (0.0, 0.0, STANDARD_GRAVITY_M_S2)
    angular_rate_rad_s: Sequence[float] = (0.0, 0.0, 0.0)
    orientation_wxyz: Sequence[float] = (1.0, 0.0, 0.0, 0.0)
    temperature_degc: float = 25.0
    magnetic_field_gauss: Sequence[float] | None = None


@dataclass(frozen=True)
class Gy95tConfig:
    """The module settings that survive a power cycle once saved (regs 0x02, 0x03, 0x07) plus the
    frame form. The factory defaults are UNCONFIRMED (docs/hardware.md §2.4); ours: 100 Hz,
    continuous, reg 0x07 = 0x8F (horizontal, +-16 g, +-2000 deg/s, mag idx 0, as the [MH] parser
    assumes), 40-byte frames.
    """

    rate_code: int = 2
    output_mode: int = OUTPUT_CONTINUOUS
    range_reg: int = 0x8F
    frame_bytes: int = 40

    def __post_init__(self) -> None:
        if self.rate_code not in RATE_CODES_HZ:
            raise ValueError(f'rate_code must be 0..3, got {self.rate_code}')
        if self.output_mode not in (OUTPUT_CONTINUOUS, OUTPUT_QUERY):
            raise ValueError(f'output_mode must be 0 or 1, got {self.output_mode}')
        if not 0 <= self.range_reg <= 0xFF or self.range_reg & 0x40:
            raise ValueError(f'range_reg must be a byte with bit 6 clear, got {self.range_reg}')
        if self.frame_bytes not in (32, 40):
            raise ValueError(f'frame_bytes must be 32 or 40, got {self.frame_bytes}')

    @classmethod
    def from_rig(cls, rig: RigParameters, **overrides: int) -> Gy95tConfig:
        """Factory config with the rate from ``rig.imu_rate_hz`` (must be 10/50/100/200 Hz)."""
        values: dict[str, int] = {'rate_code': rate_code_for_hz(rig.imu_rate_hz)}
        values.update(overrides)
        return cls(**values)


class Gy95tEmulator:
    """Byte-level GY-95T: register file, command handling, periodic frames, sensor noise.

    Noise: white Gaussian, 1 sigma = ``rig.imu_accel_accuracy_m_s2`` per accel axis and
    ``rig.imu_gyro_accuracy_rad_s`` per gyro axis (seeded). Euler/quaternion carry no noise (the
    module's fusion output). Biases (optional) are removed by the calibrate command: every frame
    due ``calibration_duration_s`` or more after the poll that took the command is unbiased, every
    earlier one biased (by due time, however late this emulator is polled). The horizontal-mount
    bit is stored and echoed but changes nothing here (its effect is UNCONFIRMED). Output format
    (reg 0x04) is always hex; baud (reg 0x01) is stored only.
    """

    def __init__(
        self,
        rig: RigParameters | None = None,
        *,
        config: Gy95tConfig | None = None,
        seed: int = 0,
        accel_noise_m_s2: float | None = None,
        gyro_noise_rad_s: float | None = None,
        accel_bias_m_s2: Sequence[float] = (0.0, 0.0, 0.0),
        gyro_bias_rad_s: Sequence[float] = (0.0, 0.0, 0.0),
        world_magnetic_field_gauss: Sequence[float] = (0.2, 0.0, -0.4),
        mag_cal_level: int = 3,
        calibration_duration_s: float = 7.0,
        max_burst_frames: int = 10,
    ) -> None:
        rig = load_rig() if rig is None else rig
        self.factory_config = Gy95tConfig.from_rig(rig) if config is None else config
        self.saved_config = self.factory_config
        self.accel_noise_m_s2 = (
            rig.imu_accel_accuracy_m_s2 if accel_noise_m_s2 is None else accel_noise_m_s2
        )
        self.gyro_noise_rad_s = (
            rig.imu_gyro_accuracy_rad_s if gyro_noise_rad_s is None else gyro_noise_rad_s
        )
        if self.accel_noise_m_s2 < 0.0 or self.gyro_noise_rad_s < 0.0:
            raise ValueError('noise levels must be >= 0')
        if calibration_duration_s < 0.0 or max_burst_frames < 1:
            raise ValueError('calibration_duration_s must be >= 0 and max_burst_frames >= 1')
        self.accel_bias_m_s2 = np.array(accel_bias_m_s2, dtype=float).reshape(3)
        self.gyro_bias_rad_s = np.array(gyro_bias_rad_s, dtype=float).reshape(3)
        self.world_magnetic_field_gauss = np.array(world_magnetic_field_gauss, dtype=float)
        self.mag_cal_level = mag_cal_level
        self.calibration_duration_s = calibration_duration_s
        self.max_burst_frames = max_burst_frames
        self._rng = np.random.default_rng(seed)
        self._rx = bytearray()
        # host messages read, taken at the next produce(): (opcode, reg or start, value or n)
        self._commands: list[tuple[int, int, int]] = []
        self._regs = bytearray(REGISTER_COUNT)
        self.frame_bytes = self.factory_config.frame_bytes
        self._t0_s: float | None = None
        self._ticks = 0
        self._calibration_end_s: float | None = None
        self.rejected_bytes = 0  # host bytes dropped by the command parser (bad header/SUM)
        self.frames_sent = 0
        self.power_cycle()

    # ---- settings --------------------------------------------------------------------------
    @property
    def rate_hz(self) -> float:
        """Current continuous output rate [Hz] (reg 0x02)."""
        return RATE_CODES_HZ[self._regs[REG_RATE]]

    @property
    def output_mode(self) -> int:
        """Reg 0x03: 0 continuous, 1 query."""
        return self._regs[REG_OUTPUT_MODE]

    @property
    def range_reg(self) -> int:
        """Reg 0x07 (mount bit and range indices)."""
        return self._regs[REG_RANGE]

    @property
    def accel_range_index(self) -> int:
        return (self._regs[REG_RANGE] >> 2) & 0x03

    @property
    def gyro_range_index(self) -> int:
        return self._regs[REG_RANGE] & 0x03

    @property
    def mag_range_index(self) -> int:
        return (self._regs[REG_RANGE] >> 4) & 0x03

    @property
    def calibrating(self) -> bool:
        """True while an accel/gyro calibration is running."""
        return self._calibration_end_s is not None

    def register(self, reg: int) -> int:
        """Current value of one register byte."""
        return self._regs[reg]

    def power_cycle(self) -> None:
        """Power-on: load the saved settings, drop buffered I/O, restart the frame schedule."""
        self._apply_config(self.saved_config)
        self._rx.clear()
        self._commands.clear()
        self._t0_s = None
        self._calibration_end_s = None

    def _apply_config(self, config: Gy95tConfig) -> None:
        self._regs[REG_RATE] = config.rate_code
        self._regs[REG_OUTPUT_MODE] = config.output_mode
        self._regs[REG_RANGE] = config.range_reg
        self._regs[REG_OUTPUT_FORMAT] = 0
        self.frame_bytes = config.frame_bytes
        self._t0_s = None

    def _current_config(self) -> Gy95tConfig:
        return Gy95tConfig(
            rate_code=self._regs[REG_RATE],
            output_mode=self._regs[REG_OUTPUT_MODE],
            range_reg=self._regs[REG_RANGE],
            frame_bytes=self.frame_bytes,
        )

    # ---- host -> module --------------------------------------------------------------------
    def feed(self, host_bytes: bytes) -> None:
        """Take bytes written by the host; complete commands are queued and taken (executed,
        answered) by the next :meth:`produce`.

        Parser: scan for ``A4``; a 5-byte message ``A4 06 reg val SUM`` (write) or
        ``A4 03 start n SUM`` (query) with a correct SUM is executed, otherwise its first byte is
        dropped and the scan resumes (so a corrupted command gets no echo).
        """
        self._rx += host_bytes
        while True:
            start = self._rx.find(HEADER)
            if start < 0:
                self.rejected_bytes += len(self._rx)
                self._rx.clear()
                return
            if start:
                self.rejected_bytes += start
                del self._rx[:start]
            if len(self._rx) < 5:
                return
            msg = bytes(self._rx[:5])
            if msg[1] in (WRITE_OPCODE, READ_OPCODE) and checksum8(msg[:4]) == msg[4]:
                del self._rx[:5]
                self._commands.append((msg[1], msg[2], msg[3]))
            else:
                self.rejected_bytes += 1
                del self._rx[:1]

    def _take_commands(self, now_s: float, state: ImuPhysicalState) -> bytes:
        """Execute the queued host messages at ``now_s``: their echoes and query replies."""
        out = bytearray()
        for opcode, a, b in self._commands:
            if opcode == WRITE_OPCODE:
                echo = self._handle_write(a, b, now_s)
                if echo is not None:
                    out += bytes((HEADER, WRITE_OPCODE, a, echo))
            else:
                out += self._handle_query(a, b, state)
        self._commands.clear()
        return bytes(out)

    def _handle_write(self, reg: int, value: int, now_s: float) -> int | None:
        """Execute a write; the value byte its echo carries (None: ignored, no echo)."""
        if reg == REG_RATE:
            if value not in RATE_CODES_HZ:
                return None  # invalid: ignored, no echo
            self._regs[reg] = value
            self._t0_s = None
        elif reg == REG_OUTPUT_MODE:
            if value not in (OUTPUT_CONTINUOUS, OUTPUT_QUERY):
                return None
            self._regs[reg] = value
            self._t0_s = None
        elif reg == REG_RANGE:
            if value & 0x40:
                return None  # bit 6 has no documented meaning
            self._regs[reg] = value
        elif reg == REG_COMMAND:
            if value == CMD_SAVE:
                self.saved_config = self._current_config()
            elif value == CMD_FACTORY_RESET:
                self.saved_config = self.factory_config
                self._apply_config(self.factory_config)
                return 0x00
            elif value == CMD_CALIBRATE_ACCEL_GYRO:
                self._calibration_end_s = now_s + self.calibration_duration_s  # restarts it
                return 0x00
            elif value not in (CMD_MAG_CAL_START, CMD_MAG_CAL_STOP, CMD_MAG_CAL_SAVE):
                return None
        elif reg in (REG_BAUD, REG_OUTPUT_FORMAT, REG_CALIBRATION, 0x00):
            self._regs[reg] = value  # stored only (encodings UNCONFIRMED)
        else:
            return None  # data registers are read-only
        return value

    def _handle_query(self, start_reg: int, reg_count: int, state: ImuPhysicalState) -> bytes:
        try:
            _check_reg_span(start_reg, reg_count)
        except ValueError:
            return b''
        self._update_data_registers(state)
        self.frames_sent += 1
        return data_frame(start_reg, bytes(self._regs[start_reg : start_reg + reg_count]))

    # ---- module -> host --------------------------------------------------------------------
    def produce(self, now_s: float, state: ImuPhysicalState) -> bytes:
        """Bytes the module sends by ``now_s``: the frames that fell due before this poll's host
        messages, then their echoes/query replies (the module takes them at ``now_s``), then the
        first frame of a schedule they restarted.

        Continuous mode: frame k is due at t0 + k / rate_hz, t0 = the first ``produce`` time after
        power-on or a rate/mode change. At most ``max_burst_frames`` frames per call; if the
        caller fell further behind, the schedule restarts at ``now_s`` (frames are lost, as a
        real UART would overflow). Each frame is sampled with the calibration state at its due
        time.
        """
        out = bytearray()
        if self._t0_s is not None and self.output_mode == OUTPUT_CONTINUOUS:
            out += self._due_frames(now_s, state)
        self._end_calibration(now_s)
        out += self._take_commands(now_s, state)
        if self.output_mode == OUTPUT_CONTINUOUS:
            out += self._due_frames(now_s, state)
        self._end_calibration(now_s)  # a zero-length calibration ends at once
        return bytes(out)

    def _due_frames(self, now_s: float, state: ImuPhysicalState) -> bytes:
        period_s = 1.0 / self.rate_hz
        if self._t0_s is None:
            self._t0_s = now_s
            self._ticks = 0
        out = bytearray()
        burst = 0
        while (due_s := self._t0_s + self._ticks * period_s) <= now_s + 1e-9:
            if burst >= self.max_burst_frames:
                self._t0_s = now_s + period_s
                self._ticks = 0
                break
            self._end_calibration(due_s)
            out += self.sample(state).frame(self.frame_bytes)
            self.frames_sent += 1
            self._ticks += 1
            burst += 1
        return bytes(out)

    def _end_calibration(self, t_s: float) -> None:
        """Remove the biases if a running calibration has ended by ``t_s``."""
        if self._calibration_end_s is not None and t_s >= self._calibration_end_s:
            self.accel_bias_m_s2[:] = 0.0
            self.gyro_bias_rad_s[:] = 0.0
            self._calibration_end_s = None

    def _update_data_registers(self, state: ImuPhysicalState) -> None:
        regs = self.sample(state).data_registers()
        self._regs[DATA_START_REG : DATA_START_REG + len(regs)] = regs

    def sample(self, state: ImuPhysicalState) -> Gy95tRawSample:
        """One noisy raw sample of ``state`` with the current ranges (draws from the RNG)."""
        force = np.asarray(state.specific_force_m_s2, dtype=float).reshape(3)
        rate = np.asarray(state.angular_rate_rad_s, dtype=float).reshape(3)
        q = np.asarray(state.orientation_wxyz, dtype=float).reshape(4)
        norm = float(np.linalg.norm(q))
        if not math.isfinite(norm) or norm < 1e-9:
            raise ValueError(f'orientation_wxyz must be a non-zero finite quaternion, got {q}')
        q = q / norm
        accel = force + self.accel_bias_m_s2 + self._rng.normal(0.0, 1.0, 3) * self.accel_noise_m_s2
        gyro = rate + self.gyro_bias_rad_s + self._rng.normal(0.0, 1.0, 3) * self.gyro_noise_rad_s
        if state.magnetic_field_gauss is None:
            mag = _rotation_matrix(q).T @ self.world_magnetic_field_gauss
        else:
            mag = np.asarray(state.magnetic_field_gauss, dtype=float).reshape(3)
        a_lsb = accel_lsb_per_m_s2(self.accel_range_index)
        g_lsb = gyro_lsb_per_rad_s(self.gyro_range_index)
        m_lsb = mag_lsb_per_gauss(self.mag_range_index)
        euler = quaternion_to_euler_deg(q)
        a = tuple(saturate_int16(float(v) * a_lsb) for v in accel)
        g = tuple(saturate_int16(float(v) * g_lsb) for v in gyro)
        m = tuple(saturate_int16(float(v) * m_lsb) for v in mag)
        e = tuple(saturate_int16(v * 100.0) for v in euler)
        qq = tuple(saturate_int16(float(v) * 10000.0) for v in q)
        return Gy95tRawSample(
            accel=(a[0], a[1], a[2]),
            gyro=(g[0], g[1], g[2]),
            euler=(e[0], e[1], e[2]),
            mag_cal_level=self.mag_cal_level,
            temperature=saturate_int16(state.temperature_degc * 100.0),
            mag=(m[0], m[1], m[2]),
            quaternion=(qq[0], qq[1], qq[2], qq[3]),
        )
