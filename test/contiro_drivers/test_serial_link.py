"""SerialLink: non-blocking reads, unplug detection, reconnect with backoff, counters, close."""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import serial
from hypothesis import given
from hypothesis import strategies as st

from contiro_drivers.serial_link import LinkHealth, LinkState, SerialLink, receipt_stamps_ns
from contiro_mock_hardware.pty_device import PtyDevice


@pytest.fixture
def device(tmp_path: Path) -> Iterator[PtyDevice]:
    dev = PtyDevice('dut', tmp_path).open()
    yield dev
    dev.close()


def _poll_until(
    link: SerialLink, done: Callable[[bytes], bool], timeout_s: float = 2.0
) -> tuple[bool, bytes]:
    """Poll like a driver's read timer (1 kHz) until ``done(all bytes so far)``."""
    got = b''
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got += link.poll()
        if done(got):
            return True, got
        time.sleep(0.001)
    return done(got), got


def test_reads_and_writes_without_blocking(device: PtyDevice) -> None:
    with SerialLink(str(device.link_path), 115200) as link:
        assert link.connected and link.state == LinkState.CONNECTED
        t0 = time.monotonic()
        assert link.poll() == b''  # nothing there: returns at once
        assert time.monotonic() - t0 < 0.5
        device.write(b'\xa5\x5ahello')
        ok, got = _poll_until(link, lambda b: len(b) >= 7)
        assert ok and got == b'\xa5\x5ahello'
        assert link.write(b'cmd') is True
        deadline = time.monotonic() + 1.0
        seen = b''
        while len(seen) < 3 and time.monotonic() < deadline:
            seen += device.read(0.05)
        assert seen == b'cmd'
        assert link.stats.bytes_read == 7 and link.stats.bytes_written == 3
        assert link.stats.connects == 1 and link.stats.reconnects == 0


def test_reconnects_after_unplug_and_replug(device: PtyDevice) -> None:
    events: list[str] = []
    link = SerialLink(
        str(device.link_path),
        115200,
        reconnect_min_s=0.01,
        reconnect_max_s=0.05,
        on_connect=lambda: events.append('up'),
        on_disconnect=lambda why: events.append('down: ' + why),
    )
    try:
        assert link.open()
        device.write(b'one')
        assert _poll_until(link, lambda b: b == b'one')[0]

        device.unplug()
        assert _poll_until(link, lambda _b: not link.connected)[0]
        assert link.stats.disconnects == 1
        assert link.stats.last_error  # names what went wrong
        assert events[0] == 'up' and events[1].startswith('down: ')
        assert link.poll() == b''
        assert link.write(b'x') is False  # disconnected: refused, no exception

        device.replug()
        ok, _ = _poll_until(link, lambda _b: link.connected)
        assert ok, link.stats
        assert link.stats.reconnects == 1 and link.stats.connects == 2
        assert events[-1] == 'up'
        device.write(b'two')
        assert _poll_until(link, lambda b: b == b'two')[0]
        assert link.write(b'back') is True
        deadline = time.monotonic() + 1.0
        seen = b''
        while len(seen) < 4 and time.monotonic() < deadline:
            seen += device.read(0.05)
        assert seen == b'back'
    finally:
        link.close()


def test_missing_port_retries_with_capped_exponential_backoff(tmp_path: Path) -> None:
    now = [0.0]
    attempts: list[float] = []

    def factory(path: str, baud: int) -> serial.Serial:
        attempts.append(now[0])
        raise serial.SerialException(f'[Errno 2] could not open port {path}')

    link = SerialLink(
        str(tmp_path / 'absent'),
        115200,
        reconnect_min_s=1 / 16,
        reconnect_max_s=1 / 4,
        clock=lambda: now[0],
        port_factory=factory,
    )
    for step in range(256):  # 2 s of polling at 128 Hz (binary fractions: exact arithmetic)
        now[0] = step / 128
        assert link.poll() == b''
    # Attempts at 0, then +1/16, +1/8, +1/4, +1/4, ... (backoff doubles, capped at 1/4 s).
    gaps = [b - a for a, b in itertools.pairwise(attempts)]
    assert gaps[:3] == [1 / 16, 1 / 8, 1 / 4]
    assert len(gaps) > 5 and all(g == 1 / 4 for g in gaps[3:])
    assert link.stats.open_failures == len(attempts)
    assert 'could not open port' in link.stats.last_error
    assert not link.connected


def test_reopens_at_once_when_a_missing_path_appears(tmp_path: Path) -> None:
    dev = PtyDevice('late', tmp_path)
    link = SerialLink(str(dev.link_path), 115200, reconnect_min_s=5.0, reconnect_max_s=5.0)
    try:
        assert not link.open()  # absent: next scheduled try is 5 s away
        dev.open()
        ok, _ = _poll_until(link, lambda _b: link.connected, timeout_s=1.0)
        assert ok  # did not wait for the 5 s backoff
    finally:
        link.close()
        dev.close()


def test_detects_the_path_naming_another_device(tmp_path: Path) -> None:
    first = PtyDevice('dut', tmp_path).open()
    link = SerialLink(str(first.link_path), 115200, reconnect_min_s=0.01)
    second = PtyDevice('dut2', tmp_path, link_path=first.link_path)
    try:
        assert link.open()
        second.open()  # the symlink now points at another pty; the old one is still alive
        assert _poll_until(link, lambda _b: link.stats.disconnects == 1)[0]
        assert 'another device' in link.stats.last_error
        assert _poll_until(link, lambda _b: link.connected)[0]
        second.write(b'new')
        assert _poll_until(link, lambda b: b.endswith(b'new'))[0]
    finally:
        link.close()
        second.close()
        first.close()


def test_close_is_final_and_idempotent(device: PtyDevice) -> None:
    link = SerialLink(str(device.link_path), 115200)
    assert link.open()
    link.close()
    link.close()
    assert link.state == LinkState.CLOSED
    device.write(b'ignored')
    assert link.poll() == b''
    assert link.write(b'x') is False
    with pytest.raises(ValueError, match='closed'):
        link.open()


@pytest.mark.parametrize(
    ('kwargs', 'match'),
    [
        ({'baud_rate': 0}, 'baud_rate'),
        ({'reconnect_min_s': 0.0}, 'reconnect_min_s'),
        ({'reconnect_min_s': 1.0, 'reconnect_max_s': 0.5}, 'reconnect_min_s'),
        ({'backoff_factor': 0.5}, 'backoff_factor'),
        ({'read_chunk_bytes': 0}, 'read_chunk_bytes'),
    ],
)
def test_rejects_bad_settings(kwargs: dict[str, float], match: str) -> None:
    args: dict[str, object] = {'path': '/dev/null', 'baud_rate': 115200, **kwargs}
    with pytest.raises(ValueError, match=match):
        SerialLink(**args)  # type: ignore[arg-type]


@given(
    read_ns=st.integers(0, 10**18),
    count=st.integers(0, 20),
    period_ns=st.integers(1, 10**9),
    previous_back_ns=st.one_of(st.none(), st.integers(0, 10**10)),
)
def test_receipt_stamps_strictly_increase_and_end_at_the_read(
    read_ns: int, count: int, period_ns: int, previous_back_ns: int | None
) -> None:
    previous = None if previous_back_ns is None else read_ns - previous_back_ns
    stamps = receipt_stamps_ns(read_ns, count, period_ns, previous)
    assert len(stamps) == count
    chain = ([previous] if previous is not None and previous <= read_ns else []) + stamps
    assert all(b > a for a, b in itertools.pairwise(chain))
    nominal = [read_ns - (count - 1 - k) * period_ns for k in range(count)]
    if previous is None or not nominal or nominal[0] > previous:
        assert stamps == nominal  # back-dated by the nominal period
    elif read_ns - previous >= count:
        assert stamps[-1] == read_ns  # spread over (previous, read]: never in the future
        gaps = [b - a for a, b in itertools.pairwise(chain)]
        assert max(gaps) - min(gaps) <= 1  # evenly (to the ns)


def test_receipt_stamps_examples() -> None:
    assert receipt_stamps_ns(1000, 3, 10) == [980, 990, 1000]
    assert receipt_stamps_ns(1000, 3, 10, previous_ns=900) == [980, 990, 1000]
    # Back-dating would reach the previous stamp: spread evenly after it instead.
    assert receipt_stamps_ns(1000, 2, 100, previous_ns=940) == [970, 1000]
    assert receipt_stamps_ns(1000, 3, 100, previous_ns=999) == [1000, 1001, 1002]
    assert receipt_stamps_ns(1000, 0, 10, previous_ns=5) == []


def test_receipt_stamps_after_a_clock_that_did_not_move_are_a_period_apart() -> None:
    """On sim time a frame can be read before the driver has taken the newest /clock: the
    reading equals the previous stamp."""
    assert receipt_stamps_ns(1000, 1, 10, previous_ns=1000) == [1010]
    assert receipt_stamps_ns(1000, 2, 10, previous_ns=1000) == [1010, 1020]
    # a lockstep run: fresh (the step's end) and stale (the step before) readings mixed, one
    # frame per 10-unit step; the stamps stay on the step ends
    previous = None
    stamps = []
    for step, stale in enumerate([False, True, True, False, True, False, False], start=1):
        read = (step - 1 if stale else step) * 10
        (stamp,) = receipt_stamps_ns(read, 1, 10, previous)
        stamps.append(stamp)
        previous = stamp
    assert stamps == [10, 20, 30, 40, 50, 60, 70]


def test_receipt_stamps_ignore_a_clock_that_jumped_back() -> None:
    assert receipt_stamps_ns(1000, 2, 10, previous_ns=5000) == [990, 1000]  # clock jumped back
    # a reading behind a stamp that ran ahead of a stopped clock: the clock's again
    assert receipt_stamps_ns(1000, 1, 10, previous_ns=1010) == [1000]
    with pytest.raises(ValueError, match='period_ns'):
        receipt_stamps_ns(1000, 2, 0)
    with pytest.raises(ValueError, match='count'):
        receipt_stamps_ns(1000, -1, 10)


def test_link_health_levels(device: PtyDevice) -> None:
    now = [0.0]
    link = SerialLink(str(device.link_path), 115200, clock=lambda: now[0])
    health = LinkHealth(link, stale_timeout_s=0.2)
    assert health.evaluate(0.0)[:2] == ('ERROR', f'disconnected: {link.path}')
    assert link.open()
    level, message, changed = health.evaluate(0.1)
    assert (level, changed) == ('OK', True) and 'waiting' in message
    assert health.evaluate(0.3)[0] == 'WARN'  # connected at 0.0, nothing for 0.3 s
    health.frame_received(0.35)
    assert health.evaluate(0.4) == ('OK', 'streaming', True)
    assert health.evaluate(0.45) == ('OK', 'streaming', False)  # unchanged: no re-publish
    assert health.evaluate(0.5, 'encoder fault: enc_2') == ('WARN', 'encoder fault: enc_2', True)
    level, message, _ = health.evaluate(0.6)
    assert level == 'WARN' and 'no valid frame for 0.25 s' in message
    device.unplug()
    assert _poll_until(link, lambda _b: not link.connected)[0]
    level, message, changed = health.evaluate(0.7)
    assert (level, changed) == ('ERROR', True) and link.stats.last_error in message
    link.close()


def test_port_watcher_reads_when_bytes_arrive_and_idles_without_a_port() -> None:
    """The watcher calls read_now soon after bytes arrive (not on a poll period), and waits
    quietly while there is no descriptor."""
    import os
    import threading
    import time

    from contiro_drivers.serial_link import PortWatcher

    read_fd, write_fd = os.pipe()
    arrived: list[float] = []
    got = threading.Event()
    descriptor: list[int | None] = [None]

    def read_now() -> None:
        os.read(read_fd, 64)
        arrived.append(time.monotonic())
        got.set()

    watcher = PortWatcher(lambda: descriptor[0], read_now, idle_s=0.02).start()
    try:
        time.sleep(0.1)
        assert watcher.wakeups == 0  # no descriptor: nothing to watch, no busy loop
        descriptor[0] = read_fd
        time.sleep(0.05)
        sent = time.monotonic()
        os.write(write_fd, b'frame')
        assert got.wait(2.0)
        assert arrived[0] - sent < 0.5
        assert watcher.wakeups == 1  # read once: the descriptor is not readable any more
    finally:
        watcher.stop()
        os.close(read_fd)
        os.close(write_fd)
