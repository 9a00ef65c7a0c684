"""Dynamixel Protocol 1.0 / 2.0 packet codec (ROS-free, no control-table knowledge).

Facts used (docs/hardware.md):
- §1.4 Protocol 1.0: ``FF FF ID LEN INST P.. CHK``, LEN = n_params + 2,
  CHK = ~(ID + LEN + INST + sum(P)) & 0xFF.
- §1.5 Protocol 2.0: ``FF FF FD 00 ID LEN_L LEN_H INST P.. CRC_L CRC_H``, LEN = n_params + 3
  (after stuffing); CRC-16/BUYPASS (poly 0x8005, init 0, not reflected, no xorout) over
  header .. last parameter of the *stuffed* packet; byte stuffing inserts an extra 0xFD after
  every ``FF FF FD`` in the instruction/params field on transmit and removes it on receive.

The stream parsers emulate a servo's receiver: they resynchronise on the header, drop
impossible headers, report checksum/CRC failures (the servo answers those with an error
status), and forget a stalled partial packet after ``inter_byte_timeout_s`` (a real servo's
receive state machine times out the same way, which is what lets a bus recover from garbage).
"""

from __future__ import annotations

from dataclasses import dataclass

P1_HEADER = b'\xff\xff'
P2_HEADER = b'\xff\xff\xfd'
P2_HEADER_FULL = b'\xff\xff\xfd\x00'
P2_MAX_LENGTH = 1024  # longest LEN field we accept (the SDK's RXPACKET_MAX_LEN)
STATUS_INSTRUCTION = 0x55


def _make_crc_table() -> tuple[int, ...]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _make_crc_table()


def crc16(data: bytes | bytearray, crc: int = 0) -> int:
    """CRC-16/BUYPASS as used by Protocol 2.0 (check value of b'123456789' is 0xFEE8)."""
    for b in data:
        crc = ((crc << 8) ^ _CRC_TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def checksum_p1(body: bytes | bytearray) -> int:
    """Protocol 1.0 checksum of ``ID LEN INST/ERR P..`` (everything after the header)."""
    return ~sum(body) & 0xFF


def add_stuffing(body: bytes | bytearray) -> bytes:
    """Insert 0xFD after every ``FF FF FD`` in ``body`` (instruction/error + params)."""
    out = bytearray()
    for i, b in enumerate(body):
        out.append(b)
        if b == 0xFD and i >= 2 and body[i - 1] == 0xFF and body[i - 2] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def remove_stuffing(stuffed: bytes | bytearray) -> bytes:
    """Inverse of :func:`add_stuffing`: ``FF FF FD FD`` -> ``FF FF FD``."""
    out = bytearray()
    n = len(stuffed)
    for i, b in enumerate(stuffed):
        if (
            b == 0xFD
            and i >= 2
            and i + 1 < n
            and stuffed[i + 1] == 0xFD
            and stuffed[i - 1] == 0xFF
            and stuffed[i - 2] == 0xFF
        ):
            continue
        out.append(b)
    return bytes(out)


def _check_byte(name: str, value: int) -> None:
    if not 0 <= value <= 0xFF:
        raise ValueError(f'{name} must be a byte (0..255), got {value}')


def encode_p1(dxl_id: int, code: int, params: bytes | bytearray = b'') -> bytes:
    """Protocol 1.0 packet; ``code`` is the instruction (host) or error byte (status)."""
    _check_byte('dxl_id', dxl_id)
    _check_byte('code', code)
    if len(params) > 253:
        raise ValueError(f'Protocol 1.0 params must be <= 253 bytes, got {len(params)}')
    body = bytes([dxl_id, len(params) + 2, code]) + bytes(params)
    return P1_HEADER + body + bytes([checksum_p1(body)])


def encode_p2_instruction(dxl_id: int, instruction: int, params: bytes | bytearray = b'') -> bytes:
    """Protocol 2.0 instruction packet (stuffed, with CRC)."""
    _check_byte('dxl_id', dxl_id)
    _check_byte('instruction', instruction)
    return _encode_p2(dxl_id, bytes([instruction]) + bytes(params))


def encode_p2_status(dxl_id: int, error: int, params: bytes | bytearray = b'') -> bytes:
    """Protocol 2.0 status packet ``... 55 ERR P.. CRC`` (stuffed, with CRC)."""
    _check_byte('dxl_id', dxl_id)
    _check_byte('error', error)
    return _encode_p2(dxl_id, bytes([STATUS_INSTRUCTION, error]) + bytes(params))


def _encode_p2(dxl_id: int, body: bytes) -> bytes:
    stuffed = add_stuffing(body)
    length = len(stuffed) + 2
    if length > 0xFFFF:
        raise ValueError(f'Protocol 2.0 packet too long ({length} > 65535)')
    pkt = P2_HEADER_FULL + bytes([dxl_id, length & 0xFF, length >> 8]) + stuffed
    crc = crc16(pkt)
    return pkt + bytes([crc & 0xFF, crc >> 8])


@dataclass(frozen=True)
class Packet:
    """A received packet. ``code`` = instruction (host packets) or error (status packets);
    for Protocol 2.0 status packets ``code`` is 0x55 and the error byte is ``params[0]``.
    ``valid`` is False when the checksum/CRC failed (fields are then as received)."""

    protocol: int
    dxl_id: int
    code: int
    params: bytes
    valid: bool


class _StreamParser:
    def __init__(self, inter_byte_timeout_s: float) -> None:
        if not inter_byte_timeout_s > 0.0:
            raise ValueError(f'inter_byte_timeout_s must be > 0, got {inter_byte_timeout_s}')
        self.inter_byte_timeout_s = inter_byte_timeout_s
        self._buf = bytearray()
        self._last_rx_s: float | None = None

    @property
    def pending(self) -> int:
        """Bytes held as the start of an incomplete packet."""
        return len(self._buf)

    def reset(self) -> None:
        self._buf.clear()
        self._last_rx_s = None

    def feed(self, data: bytes | bytearray, now_s: float) -> list[Packet]:
        """Add received bytes (may be empty, to let a stalled partial packet time out)."""
        if (
            self._buf
            and self._last_rx_s is not None
            and now_s - self._last_rx_s > self.inter_byte_timeout_s
        ):
            self._buf.clear()
        if data:
            self._buf.extend(data)
            self._last_rx_s = now_s
        return self._parse()

    def _parse(self) -> list[Packet]:
        raise NotImplementedError


class Protocol1Parser(_StreamParser):
    """Servo-side Protocol 1.0 receiver."""

    def __init__(self, inter_byte_timeout_s: float = 0.01) -> None:
        super().__init__(inter_byte_timeout_s)

    def _parse(self) -> list[Packet]:
        out: list[Packet] = []
        buf = self._buf
        while True:
            i = buf.find(P1_HEADER)
            if i < 0:
                # keep a trailing 0xFF: it may be the first header byte
                del buf[: len(buf) - 1 if buf and buf[-1] == 0xFF else len(buf)]
                break
            del buf[:i]
            if len(buf) < 4:
                break
            dxl_id, length = buf[2], buf[3]
            if dxl_id == 0xFF:  # FF FF FF..: slide the header by one byte
                del buf[0]
                continue
            if length < 2:
                del buf[:2]
                continue
            total = length + 4
            if len(buf) < total:
                break
            pkt = bytes(buf[:total])
            del buf[:total]
            valid = checksum_p1(pkt[2:-1]) == pkt[-1]
            out.append(Packet(1, dxl_id, pkt[4], pkt[5:-1], valid))
        return out


class Protocol2Parser(_StreamParser):
    """Servo-side (or host-side) Protocol 2.0 receiver: header search that ignores the stuffed
    ``FF FF FD FD``, CRC check on the stuffed bytes, then un-stuffing."""

    def __init__(self, inter_byte_timeout_s: float = 0.01) -> None:
        super().__init__(inter_byte_timeout_s)

    def _parse(self) -> list[Packet]:
        out: list[Packet] = []
        buf = self._buf
        while True:
            i = buf.find(P2_HEADER)
            if i < 0:
                keep = 0
                if buf[-2:] == b'\xff\xff':
                    keep = 2
                elif buf[-1:] == b'\xff':
                    keep = 1
                del buf[: len(buf) - keep]
                break
            del buf[:i]
            if len(buf) < 7:
                break
            if buf[3] != 0x00:  # FF FF FD FD (stuffing) or a bad reserved byte
                del buf[0]
                continue
            dxl_id = buf[4]
            length = buf[5] | (buf[6] << 8)
            if dxl_id == 0xFF or length < 3 or length > P2_MAX_LENGTH:
                del buf[0]
                continue
            total = length + 7
            if len(buf) < total:
                break
            pkt = bytes(buf[:total])
            del buf[:total]
            crc_rx = pkt[-2] | (pkt[-1] << 8)
            valid = crc16(pkt[:-2]) == crc_rx
            body = remove_stuffing(pkt[7:-2]) if valid else pkt[7:-2]
            out.append(Packet(2, dxl_id, body[0], body[1:], valid))
        return out
