"""A reconnecting serial port over pyserial, for the sensor drivers (ROS-free).

:class:`SerialLink` owns one port, opened by path (``/dev/ttyACM0``, or the mock's pty symlink
``/tmp/contiro/sonar``) at a baud rate. The owner calls :meth:`SerialLink.poll` from its read
timer (a few hundred Hz); ``poll`` never blocks:

* while connected it returns the bytes available now (``b''`` if none);
* it detects an unplug from any of: a ``SerialException``/``OSError`` on read or write (a
  hung-up tty reads EIO, or "ready to read but returned no data"), the path vanishing, or the
  path now naming a different device (checked every ``path_check_period_s``);
* while disconnected it retries the open with exponential backoff (``reconnect_min_s`` doubling
  up to ``reconnect_max_s``) and at once when a path that was missing reappears, so a replugged
  device is back within a few ms of its node appearing, without restarting the process.

``on_connect`` (called from inside ``open``/``poll``) and ``on_disconnect`` (from inside
``poll``/``write``) let the driver re-send its configuration and reset its parser;
:attr:`SerialLink.stats` counts connects, reconnects, disconnects, failed opens, bytes, and
keeps the last error text.

Receipt timestamps: the caller stamps what ``poll`` returned with its clock;
:func:`receipt_stamps_ns` spreads several frames that came in one read over the nominal period.
:class:`LinkHealth` turns the link state and the time of the last valid frame into the
OK / WARN / ERROR level the drivers report on /diagnostics.
(No paper equation is implemented here; this is device plumbing.)
"""

from __future__ import annotations

import os
import select
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, Final, Protocol

import serial

__all__ = [
    'DEFAULT_READ_CHUNK_BYTES',
    'LinkHealth',
    'LinkState',
    'PortLike',
    'SerialLink',
    'SerialLinkStats',
    'receipt_stamps_ns',
]

DEFAULT_READ_CHUNK_BYTES: Final = 4096
_WRITE_TIMEOUT_S: Final = 0.1


class PortLike(Protocol):
    """The part of ``serial.Serial`` the link uses (tests may pass a fake factory)."""

    def read(self, size: int = 1) -> bytes: ...

    def write(self, data: bytes) -> int | None: ...

    def fileno(self) -> int: ...

    def close(self) -> None: ...

    def reset_input_buffer(self) -> None: ...


PortFactory = Callable[[str, int], PortLike]


class LinkState:
    """String constants for :attr:`SerialLink.state` (used verbatim in diagnostics)."""

    CONNECTED: Final = 'connected'
    DISCONNECTED: Final = 'disconnected'
    CLOSED: Final = 'closed'


@dataclass(slots=True)
class SerialLinkStats:
    """Counters of a :class:`SerialLink` (monotonic over the link's life).

    * ``connects``: successful opens; ``reconnects``: successful opens after the first one.
    * ``disconnects``: connections lost (unplug, I/O error, path vanished or replaced).
    * ``open_failures``: open attempts that failed (device absent, busy, permission).
    * ``write_errors``: writes that failed or timed out (a failed write also disconnects).
    * ``bytes_read`` / ``bytes_written``.
    * ``last_error``: text of the most recent error ('' if none), ``last_error_time_s`` its
      time on the link's clock (``nan`` before the first error).
    """

    connects: int = 0
    reconnects: int = 0
    disconnects: int = 0
    open_failures: int = 0
    write_errors: int = 0
    bytes_read: int = 0
    bytes_written: int = 0
    last_error: str = ''
    last_error_time_s: float = float('nan')

    def as_dict(self) -> dict[str, Any]:
        """The counters as a plain dict (for diagnostics key/values)."""
        return asdict(self)


def _open_pyserial(path: str, baud_rate: int) -> PortLike:
    # timeout=0: read() returns at once with what is there; exclusive: one driver per port.
    port: PortLike = serial.Serial(
        port=path, baudrate=baud_rate, timeout=0, write_timeout=_WRITE_TIMEOUT_S, exclusive=True
    )
    return port


class SerialLink:
    """One serial port that reconnects by itself (see the module docstring).

    Parameters: ``path`` and ``baud_rate`` of the port; ``reconnect_min_s`` (first retry delay)
    and ``reconnect_max_s`` (backoff cap), ``backoff_factor`` (>= 1); ``path_check_period_s``
    (how often a connected link checks that its path still names its device, 0 = every poll);
    ``read_chunk_bytes`` (largest read per poll); ``clock`` (monotonic seconds); ``port_factory``
    (``(path, baud) -> port``, pyserial by default). Raises ValueError for bad settings.

    Thread-safe (one re-entrant lock), so callbacks may call :meth:`write`.
    """

    def __init__(
        self,
        path: str,
        baud_rate: int,
        *,
        reconnect_min_s: float = 0.05,
        reconnect_max_s: float = 0.5,
        backoff_factor: float = 2.0,
        path_check_period_s: float = 0.05,
        read_chunk_bytes: int = DEFAULT_READ_CHUNK_BYTES,
        clock: Callable[[], float] = time.monotonic,
        port_factory: PortFactory | None = None,
        on_connect: Callable[[], None] | None = None,
        on_disconnect: Callable[[str], None] | None = None,
    ) -> None:
        if not path:
            raise ValueError('path must be a non-empty device path')
        if not isinstance(baud_rate, int) or baud_rate <= 0:
            raise ValueError(f'baud_rate must be a positive int, got {baud_rate!r}')
        if not 0.0 < reconnect_min_s <= reconnect_max_s:
            raise ValueError(
                'need 0 < reconnect_min_s <= reconnect_max_s, got '
                f'{reconnect_min_s}, {reconnect_max_s}'
            )
        if not backoff_factor >= 1.0:
            raise ValueError(f'backoff_factor must be >= 1, got {backoff_factor}')
        if not path_check_period_s >= 0.0:
            raise ValueError(f'path_check_period_s must be >= 0, got {path_check_period_s}')
        if read_chunk_bytes < 1:
            raise ValueError(f'read_chunk_bytes must be >= 1, got {read_chunk_bytes}')
        self.path = path
        self.baud_rate = baud_rate
        self.reconnect_min_s = reconnect_min_s
        self.reconnect_max_s = reconnect_max_s
        self.backoff_factor = backoff_factor
        self.path_check_period_s = path_check_period_s
        self.read_chunk_bytes = read_chunk_bytes
        self.on_connect = on_connect
        self.on_disconnect = on_disconnect
        self.stats = SerialLinkStats()
        self._clock = clock
        self._factory: PortFactory = port_factory or _open_pyserial
        self._lock = threading.RLock()
        self._port: PortLike | None = None
        self._device_id: int | None = None
        self._state: str = LinkState.DISCONNECTED
        self._backoff_s = reconnect_min_s
        self._next_attempt_s = -float('inf')
        self._path_was_missing = False
        self._next_path_check_s = 0.0
        self._connected_since_s = float('nan')

    # ------------------------------------------------------------------ state
    @property
    def state(self) -> str:
        """``'connected'``, ``'disconnected'`` or ``'closed'`` (see :class:`LinkState`)."""
        return self._state

    @property
    def connected(self) -> bool:
        return self._state == LinkState.CONNECTED

    @property
    def connected_since_s(self) -> float:
        """Clock time of the current connection's open (``nan`` while disconnected)."""
        return self._connected_since_s

    @property
    def next_attempt_s(self) -> float:
        """Clock time of the next scheduled open attempt (while disconnected)."""
        return self._next_attempt_s

    # ------------------------------------------------------------------ open / close
    def open(self) -> bool:
        """Try to open the port now (ignores the backoff). True if connected afterwards."""
        with self._lock:
            if self._state == LinkState.CLOSED:
                raise ValueError('the link was closed; create a new SerialLink')
            if self._port is not None:
                return True
            return self._attempt(self._clock())

    def close(self) -> None:
        """Close the port for good (idempotent); later polls return b'' and never reopen."""
        with self._lock:
            self._drop_port()
            self._state = LinkState.CLOSED

    def __enter__(self) -> SerialLink:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _attempt(self, now_s: float) -> bool:
        try:
            port = self._factory(self.path, self.baud_rate)
        except (serial.SerialException, OSError, ValueError) as error:
            self.stats.open_failures += 1
            self._path_was_missing = not os.path.exists(self.path)
            self._note_error(f'open {self.path} failed: {error}', now_s)
            self._next_attempt_s = now_s + self._backoff_s
            self._backoff_s = min(self._backoff_s * self.backoff_factor, self.reconnect_max_s)
            return False
        try:
            port.reset_input_buffer()  # bytes queued before we listened carry no valid stamp
            device_id = os.fstat(port.fileno()).st_rdev
        except (serial.SerialException, OSError, ValueError) as error:
            self._close_quietly(port)
            self.stats.open_failures += 1
            self._note_error(f'open {self.path} failed: {error}', now_s)
            self._next_attempt_s = now_s + self._backoff_s
            self._backoff_s = min(self._backoff_s * self.backoff_factor, self.reconnect_max_s)
            return False
        self._port = port
        self._device_id = device_id
        self._state = LinkState.CONNECTED
        self._connected_since_s = now_s
        self._backoff_s = self.reconnect_min_s
        self._path_was_missing = False
        self._next_path_check_s = now_s + self.path_check_period_s
        self.stats.connects += 1
        if self.stats.connects > 1:
            self.stats.reconnects += 1
        if self.on_connect is not None:
            self.on_connect()
        return self._port is not None  # the callback may have hit an error already

    # ------------------------------------------------------------------ I/O
    def fileno(self) -> int | None:
        """The open port's file descriptor (for select), None while disconnected or closed."""
        with self._lock:
            if self._port is None:
                return None
            try:
                return int(self._port.fileno())
            except (AttributeError, OSError, ValueError):
                return None

    def poll(self) -> bytes:
        """Read what is available now; reconnect when due. Never blocks, never raises for I/O.

        Returns ``b''`` when nothing arrived, while disconnected, and after :meth:`close`.
        """
        with self._lock:
            if self._state == LinkState.CLOSED:
                return b''
            now = self._clock()
            if self._port is None and (not self._retry_due(now) or not self._attempt(now)):
                return b''
            port = self._port
            if port is None:  # on_connect hit an I/O error and dropped the port again
                return b''
            if now >= self._next_path_check_s:
                self._next_path_check_s = now + self.path_check_period_s
                problem = self._path_problem()
                if problem is not None:
                    self._lost(problem, now)
                    return b''
            try:
                data = port.read(self.read_chunk_bytes)
            except (serial.SerialException, OSError) as error:
                self._lost(f'read from {self.path} failed: {error}', now)
                return b''
            if data:
                self.stats.bytes_read += len(data)
            return bytes(data)

    def write(self, data: bytes) -> bool:
        """Write all of ``data``; False (nothing raised) if disconnected or the write failed.

        An I/O error disconnects the link (it will reconnect); a write timeout only counts.
        """
        with self._lock:
            port = self._port
            if port is None or not data:
                return port is not None
            now = self._clock()
            try:
                written = port.write(bytes(data))
            except serial.SerialTimeoutException as error:
                self.stats.write_errors += 1
                self._note_error(f'write to {self.path} timed out: {error}', now)
                return False
            except (serial.SerialException, OSError) as error:
                self.stats.write_errors += 1
                self._lost(f'write to {self.path} failed: {error}', now)
                return False
            count = len(data) if written is None else int(written)
            self.stats.bytes_written += count
            if count != len(data):
                self.stats.write_errors += 1
                self._note_error(f'short write to {self.path}: {count} of {len(data)}', now)
                return False
            return True

    # ------------------------------------------------------------------ internals
    def _retry_due(self, now_s: float) -> bool:
        if now_s >= self._next_attempt_s:
            return True
        # A device node that was missing and is back: try at once instead of waiting.
        return self._path_was_missing and os.path.exists(self.path)

    def _path_problem(self) -> str | None:
        try:
            device_id = os.stat(self.path).st_rdev
        except FileNotFoundError:
            return f'{self.path} vanished'
        except OSError as error:
            return f'{self.path} cannot be checked: {error}'
        if device_id != self._device_id:
            return f'{self.path} now names another device'
        return None

    def _lost(self, reason: str, now_s: float) -> None:
        self._drop_port()
        self.stats.disconnects += 1
        self._note_error(reason, now_s)
        self._backoff_s = self.reconnect_min_s
        self._next_attempt_s = now_s + self._backoff_s
        self._path_was_missing = not os.path.exists(self.path)
        if self.on_disconnect is not None:
            self.on_disconnect(reason)

    def _drop_port(self) -> None:
        if self._port is not None:
            self._close_quietly(self._port)
        self._port = None
        self._device_id = None
        self._connected_since_s = float('nan')
        if self._state != LinkState.CLOSED:
            self._state = LinkState.DISCONNECTED

    @staticmethod
    def _close_quietly(port: PortLike) -> None:
        try:
            port.close()
        except (serial.SerialException, OSError):
            pass

    def _note_error(self, message: str, now_s: float) -> None:
        self.stats.last_error = message
        self.stats.last_error_time_s = now_s


class LinkHealth:
    """The status a streaming serial driver reports: ``'OK'``, ``'WARN'`` or ``'ERROR'``.

    * ERROR while the link is disconnected (the message carries the link's last error);
    * WARN while connected but no valid frame for ``stale_timeout_s`` (counted from the later
      of the last frame and the connect), or while the driver passes a ``warning``;
    * OK otherwise ('streaming', or 'connected, waiting for data' before the first frame).

    :meth:`evaluate` also says whether the (level, kind) changed since the last call, so a
    driver can publish its diagnostics at once on a change instead of on the next period.
    """

    def __init__(self, link: SerialLink, stale_timeout_s: float) -> None:
        if not stale_timeout_s > 0.0:
            raise ValueError(f'stale_timeout_s must be > 0, got {stale_timeout_s}')
        self.link = link
        self.stale_timeout_s = stale_timeout_s
        self.last_frame_s = float('nan')
        self._key: tuple[str, str] | None = None

    def frame_received(self, now_s: float) -> None:
        """Note one valid frame at ``now_s`` (the link's clock)."""
        self.last_frame_s = now_s

    def evaluate(self, now_s: float, warning: str | None = None) -> tuple[str, str, bool]:
        """``(level, message, changed)`` at ``now_s``; ``warning`` forces at least WARN."""
        link = self.link
        if not link.connected:
            level, kind = 'ERROR', 'disconnected'
            message = f'{link.state}: {link.stats.last_error or link.path}'
        else:
            since = link.connected_since_s
            fresh = self.last_frame_s >= since  # False while nan: nothing since the connect
            age = now_s - (self.last_frame_s if fresh else since)
            if age > self.stale_timeout_s:
                level, kind = 'WARN', 'stale'
                message = f'no valid frame for {age:.2f} s'
            elif warning:
                level, kind, message = 'WARN', warning, warning
            elif fresh:
                level, kind, message = 'OK', 'streaming', 'streaming'
            else:
                level, kind, message = 'OK', 'waiting', 'connected, waiting for data'
        changed = (level, kind) != self._key
        self._key = (level, kind)
        return level, message, changed


def receipt_stamps_ns(
    read_ns: int, count: int, period_ns: int, previous_ns: int | None = None
) -> list[int]:
    """Receipt stamps [ns] for ``count`` frames completed by one read at ``read_ns``.

    The last frame gets ``read_ns``; earlier ones queued while the host was not reading, so
    each is back-dated by the nominal frame period ``period_ns``. If that would reach back to
    ``previous_ns`` (the last stamp handed out) or before, the frames are spread evenly over
    (``previous_ns``, ``read_ns``] instead. So stamps strictly increase and never lie in the
    future; a consumer never sees two samples at one time or time running backwards (unless
    the clock itself jumped back, ``read_ns < previous_ns``: then ``previous_ns`` is ignored).

    A clock that reads exactly the previous stamp has not moved since that frame (on sim time,
    a lockstep step's frame read before the driver has taken the step's /clock): the frames
    are stamped a nominal period apart after it, the one case where a stamp lies ahead of
    ``read_ns`` (by at most those periods: the next reading that differs ends it). Stamped 1 ns
    after the previous one instead, two samples a period apart shared a stamp and the next
    pair were two periods apart. Raises ValueError for a negative count or a non-positive
    period.
    """
    if count < 0:
        raise ValueError(f'count must be >= 0, got {count}')
    if period_ns <= 0:
        raise ValueError(f'period_ns must be > 0, got {period_ns}')
    if read_ns == previous_ns:
        return [previous_ns + (k + 1) * period_ns for k in range(count)]
    stamps = [read_ns - (count - 1 - k) * period_ns for k in range(count)]
    if previous_ns is None or previous_ns > read_ns or not stamps or stamps[0] > previous_ns:
        return stamps
    span = read_ns - previous_ns
    if span >= count:
        return [previous_ns + (k + 1) * span // count for k in range(count)]
    return [previous_ns + k + 1 for k in range(count)]  # less than 1 ns each: 1 ns steps


class PortWatcher:
    """Waits in a thread for a file descriptor to become readable and calls ``read_now``.

    ``read_now`` runs on the watcher's thread and must read what is there before returning
    (else the next wait ends at once); after it the watcher pauses ``pause_s``, which bounds its
    wake-ups should a descriptor stay readable. ``fileno`` returns the descriptor to watch, or
    None while there is none (disconnected): then the watcher looks again after ``idle_s``.
    """

    def __init__(
        self,
        fileno: Callable[[], int | None],
        read_now: Callable[[], object],
        idle_s: float = 0.05,
        pause_s: float = 0.0002,
    ) -> None:
        self._fileno = fileno
        self._read_now = read_now
        self._idle_s = idle_s
        self._pause_s = pause_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='port-watcher', daemon=True)
        self.wakeups = 0
        self.errors = 0

    def start(self) -> PortWatcher:
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 1.0) -> None:
        self._stop.set()
        self._thread.join(timeout=timeout_s)

    def _run(self) -> None:
        while not self._stop.is_set():
            fd = self._fileno()
            if fd is None:
                self._stop.wait(self._idle_s)
                continue
            try:
                readable, _, _ = select.select([fd], [], [], self._idle_s)
            except (OSError, ValueError):  # closed under us by a reconnect: look again
                self._stop.wait(0.001)
                continue
            if readable and not self._stop.is_set():
                self.wakeups += 1
                try:
                    self._read_now()
                except Exception:  # the node is shutting down; the timer path reports errors
                    self.errors += 1
                time.sleep(self._pause_s)
