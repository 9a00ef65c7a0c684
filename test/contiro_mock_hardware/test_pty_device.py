"""PtyDevice: symlinked pty that pyserial opens like /dev/ttyUSB0; unplug/replug; faults."""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import serial

from contiro_mock_hardware.pty_device import FaultConfig, FaultInjector, PtyDevice


@pytest.fixture
def device(tmp_path: Path) -> Iterator[PtyDevice]:
    dev = PtyDevice('dut', tmp_path).open()
    yield dev
    dev.close()


def _read_until(dev: PtyDevice, n: int, timeout_s: float = 1.0) -> bytes:
    out = b''
    deadline = time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < deadline:
        out += dev.read(0.05)
    return out


def _client_read(port: serial.Serial, n: int, timeout_s: float = 1.0) -> bytes:
    out = b''
    deadline = time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < deadline:
        out += port.read(n - len(out))
    return out


def test_symlink_points_at_pts(device: PtyDevice, tmp_path: Path) -> None:
    link = tmp_path / 'dut'
    assert device.link_path == link
    assert link.is_symlink()
    assert os.readlink(link) == device.slave_name
    assert device.slave_name is not None and device.slave_name.startswith('/dev/pts/')


@pytest.mark.parametrize('baud', [57600, 1_000_000, 250_000, 4_500_000])
def test_pyserial_opens_at_any_baud_and_exchanges_bytes(device: PtyDevice, baud: int) -> None:
    # 250 000 and 4 500 000 are not termios constants: pyserial uses the TCSETS2/BOTHER
    # custom-baud ioctl, which a Linux pty accepts (and ignores).
    with serial.Serial(str(device.link_path), baud, timeout=0) as port:
        payload = bytes(range(256))  # every byte value, incl. CR/LF/XON/XOFF/0xFF: raw mode
        port.write(payload)
        assert _read_until(device, len(payload)) == payload
        assert device.write(payload[::-1]) == len(payload)
        assert _client_read(port, len(payload)) == payload[::-1]


def test_read_is_non_blocking(device: PtyDevice) -> None:
    t0 = time.monotonic()
    assert device.read() == b''
    assert time.monotonic() - t0 < 0.5  # generous: only checks that it did not hang


def test_write_without_listener_never_blocks(device: PtyDevice) -> None:
    blob = bytes(4 * 1024 * 1024)
    sent = device.write(blob)
    assert 0 < sent < len(blob)  # the tty buffer filled up and the rest was dropped


def test_unplug_hangs_up_client_and_replug_recreates_link(device: PtyDevice) -> None:
    link = device.link_path
    port = serial.Serial(str(link), 1_000_000, timeout=0)
    old_name = device.slave_name
    device.unplug()
    assert not device.is_plugged
    assert not link.exists() and not link.is_symlink()
    assert device.read(0.01) == b''
    assert device.write(b'x') == 0
    with pytest.raises((serial.SerialException, OSError)):
        port.write(b'hello')
        port.read(1)
    port.close()

    device.replug()
    assert device.is_plugged and link.is_symlink()
    assert os.readlink(link) == device.slave_name
    assert old_name is not None
    with serial.Serial(str(link), 1_000_000, timeout=0) as port2:
        port2.write(b'ok')
        assert _read_until(device, 2) == b'ok'


def test_a_reader_waiting_on_an_unplugged_port_wakes_on_replug(device: PtyDevice) -> None:
    """A serving loop blocked in read() while unplugged must not sleep out its whole timeout
    after a replug: a host (the SDK) may send the moment the port reappears."""
    import threading

    device.unplug()
    got: list[bytes] = []
    woke_at: list[float] = []

    def serve() -> None:
        got.append(device.read(10.0))
        woke_at.append(time.monotonic())

    reader = threading.Thread(target=serve)
    reader.start()
    time.sleep(0.1)  # the reader is now waiting on the unplugged port
    device.replug()
    with serial.Serial(str(device.link_path), 1_000_000, timeout=0) as port:
        port.write(b'ping')
        sent_at = time.monotonic()
        reader.join(10.0)
    assert not reader.is_alive()
    assert got and got[0] == b'ping'[: len(got[0])] and got[0], got
    assert woke_at[0] - sent_at < 5.0, 'the reader slept out its timeout'


def test_replug_while_plugged_gives_fresh_pty(device: PtyDevice) -> None:
    first_fd = device.fileno()
    device.replug()
    assert device.is_plugged
    assert os.readlink(device.link_path) == device.slave_name
    assert device.fileno() >= 0 and first_fd >= 0


def test_unplug_keeps_foreign_symlink(tmp_path: Path) -> None:
    dev = PtyDevice('x', tmp_path).open()
    link = dev.link_path
    link.unlink()
    os.symlink('/dev/null', link)  # somebody else took the name
    dev.unplug()
    assert os.readlink(link) == '/dev/null'


def test_fault_drop_all(device: PtyDevice) -> None:
    device.set_faults(FaultConfig(drop_probability=1.0))
    with serial.Serial(str(device.link_path), 1_000_000, timeout=0) as port:
        assert device.write(b'abcdef') == 0
        time.sleep(0.01)
        assert port.read(10) == b''
    assert device.fault_injector.dropped == 6


def test_fault_corruption_is_seeded_and_changes_bytes() -> None:
    data = bytes(range(200))
    a = FaultInjector(FaultConfig(corrupt_probability=0.3, seed=7)).apply(data)
    b = FaultInjector(FaultConfig(corrupt_probability=0.3, seed=7)).apply(data)
    c = FaultInjector(FaultConfig(corrupt_probability=0.3, seed=8)).apply(data)
    assert a == b
    assert a != c
    assert len(a) == len(data)
    changed = sum(x != y for x, y in zip(a, data, strict=True))
    assert 30 < changed < 90
    assert FaultInjector().apply(data) == data


def test_fault_config_validates() -> None:
    with pytest.raises(ValueError, match='drop_probability'):
        FaultConfig(drop_probability=1.5)
    with pytest.raises(ValueError, match='corrupt_probability'):
        FaultConfig(corrupt_probability=-0.1)
    with pytest.raises(ValueError, match='name'):
        PtyDevice('a/b')


def test_fault_hook_applied(device: PtyDevice) -> None:
    device.fault_hook = lambda b: b.upper()
    with serial.Serial(str(device.link_path), 1_000_000, timeout=0) as port:
        device.write(b'abc')
        assert _client_read(port, 3) == b'ABC'
