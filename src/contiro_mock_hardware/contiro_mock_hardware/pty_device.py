"""Pseudo-terminal serial device for the mock hardware (ROS-free).

Convention (contract, "Pseudo-terminal device convention"): each emulated device is a pty
pair; the slave side is exposed as a symlink (default ``/tmp/contiro/<name>``) that drivers open
with pyserial exactly like ``/dev/ttyUSB0``. ``unplug()`` closes the master and removes the
symlink, ``replug()`` creates a new pty and points the symlink at it.

What a pyserial / dynamixel_sdk client meets on a pty (checked with pyserial 3.5 and
dynamixel_sdk 4.1.0 on Linux):
- Baud rate: the pty accepts any termios speed and ignores it. pyserial sets standard rates
  (57600, 1 000 000, ...) with ``tcsetattr`` and non-standard ones (e.g. 250 000, 4 500 000)
  with the ``TCSETS2``/``BOTHER`` ioctl; both succeed on a Linux pty. dynamixel_sdk's
  ``PortHandler.setupPort`` just opens ``serial.Serial(port, baudrate, timeout=0)`` (its
  ``setBaudRate`` refuses rates outside its own list *before* touching the port).
- pyserial's DTR/RTS ioctls (``TIOCMBIS``) fail with ENOTTY/EINVAL on a pty; pyserial ignores
  exactly those errors, so opening works.
- USB latency timer: real FTDI adapters expose
  ``/sys/bus/usb-serial/devices/ttyUSBx/latency_timer`` (16 ms default). A pty has no such
  file and the emulator cannot provide one (sysfs is kernel-owned). The Python SDK does not read
  it either: it only assumes ``LATENCY_TIMER = 16`` ms in its packet timeout
  (``tx_time * n + 2 * 16 + 2`` ms). Drivers that tune or check the latency timer must treat a
  missing file (the resolved symlink is ``/dev/pts/N``) as "not an FTDI, nothing to tune".
- Unplug: after the master is closed the kernel hangs the slave up. A client ``read`` returns
  EOF, which pyserial reports as ``SerialException('device reports readiness to read but
  returned no data ...')``; ``write`` raises EIO (``SerialException``/``OSError``). Reopening
  the symlink path after ``replug()`` gives a working port again.

The device keeps its own handle on the slave open so that the master never sees EIO while no
client is connected; bytes written while nobody listens sit in the tty buffer (pyserial /
the SDK flush the input buffer on open and before every transmission).
"""

from __future__ import annotations

import contextlib
import errno
import math
import os
import random
import select
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

DEFAULT_LINK_DIR = Path('/tmp/contiro')


@dataclass
class FaultConfig:
    """Faults applied to bytes the device sends to the host (the status direction).

    Each byte is independently dropped with ``drop_probability``, otherwise corrupted (XOR
    with a random non-zero mask) with ``corrupt_probability``. ``seed`` makes it repeatable.
    """

    drop_probability: float = 0.0
    corrupt_probability: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ('drop_probability', 'corrupt_probability'):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f'{name} must be in [0, 1], got {p}')

    @property
    def active(self) -> bool:
        return self.drop_probability > 0.0 or self.corrupt_probability > 0.0


class FaultInjector:
    """Seeded byte-level fault injection (see :class:`FaultConfig`)."""

    def __init__(self, config: FaultConfig | None = None) -> None:
        self.config = config or FaultConfig()
        self._rng = random.Random(self.config.seed)
        self.dropped = 0
        self.corrupted = 0

    def apply(self, data: bytes) -> bytes:
        cfg = self.config
        if not cfg.active:
            return data
        out = bytearray()
        for b in data:
            if self._rng.random() < cfg.drop_probability:
                self.dropped += 1
                continue
            if self._rng.random() < cfg.corrupt_probability:
                self.corrupted += 1
                out.append(b ^ self._rng.randrange(1, 256))
            else:
                out.append(b)
        return bytes(out)


FaultHook = Callable[[bytes], bytes]


class PtyDevice:
    """One emulated serial device on a pty pair, exposed at ``link_path``.

    ``PtyDevice('dynamixel')`` -> symlink ``/tmp/contiro/dynamixel``. Call :meth:`open` (or use
    it as a context manager); :meth:`read` and :meth:`write` act on the master side and never
    block. All methods are thread-safe.
    """

    def __init__(
        self,
        name: str,
        link_dir: str | os.PathLike[str] = DEFAULT_LINK_DIR,
        *,
        link_path: str | os.PathLike[str] | None = None,
        faults: FaultConfig | None = None,
        fault_hook: FaultHook | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not name or '/' in name:
            raise ValueError(f'name must be a non-empty file name, got {name!r}')
        self.name = name
        self.link_path = Path(link_path) if link_path is not None else Path(link_dir) / name
        self.fault_injector = FaultInjector(faults)
        self.fault_hook = fault_hook
        self._master: int | None = None
        self._slave: int | None = None
        self._slave_name: str | None = None
        self._lock = threading.RLock()
        self._poller: select.poll | None = None  # for the current master fd
        self._poller_fd = -1
        self._plugged = threading.Event()  # set while a pty exists: wakes a reader on replug
        self.bytes_in = 0
        self.bytes_out = 0
        self._clock = clock
        # stall: the line is dead (nothing read, nothing sent) until this clock time [s]
        self._silent_until_s = -math.inf
        # muted: the device's own bytes are dropped (noise replaces them, see write_noise)
        self.muted = False
        self.bytes_suppressed = 0

    # ----------------------------------------------------------------- lifecycle
    def open(self) -> PtyDevice:
        """Create the pty and the symlink (idempotent)."""
        with self._lock:
            if self._master is None:
                self._create()
        return self

    def close(self) -> None:
        """Same as :meth:`unplug`; the device can be reopened with :meth:`open`."""
        self.unplug()

    def __enter__(self) -> PtyDevice:
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def unplug(self) -> None:
        """Close the master (the client's port hangs up) and remove the symlink."""
        with self._lock:
            self._remove_link()
            for fd in (self._master, self._slave):
                if fd is not None:
                    with contextlib.suppress(OSError):
                        os.close(fd)
            self._master = None
            self._slave = None
            self._slave_name = None
            self._plugged.clear()

    def replug(self) -> None:
        """Unplug if plugged, then create a new pty and recreate the symlink."""
        with self._lock:
            self.unplug()
            self._create()

    @property
    def is_plugged(self) -> bool:
        return self._master is not None

    @property
    def slave_name(self) -> str | None:
        """``/dev/pts/N`` of the current pty (None while unplugged)."""
        return self._slave_name

    def fileno(self) -> int:
        """Master fd (for select); ValueError while unplugged."""
        fd = self._master
        if fd is None:
            raise ValueError(f'device {self.name} is unplugged')
        return fd

    def _create(self) -> None:
        master, slave = os.openpty()
        try:
            # Raw mode on the slave: no echo, no CR/LF translation, no signals, 8 bit. A pyserial
            # client reconfigures the same tty when it opens it; until then this keeps bytes
            # written by the emulator from being echoed back or altered.
            tty.setraw(slave)
            os.set_blocking(master, False)
            slave_name = os.ttyname(slave)
            self._link(slave_name)
        except BaseException:
            os.close(master)
            os.close(slave)
            raise
        self._master, self._slave, self._slave_name = master, slave, slave_name
        self._plugged.set()

    def _link(self, target: str) -> None:
        self.link_path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.link_path.with_name(f'.{self.link_path.name}.{os.getpid()}.tmp')
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        os.symlink(target, tmp)
        os.replace(tmp, self.link_path)  # atomic: a client never sees a missing link

    def _remove_link(self) -> None:
        if self._slave_name is None:
            return
        with contextlib.suppress(OSError):
            if os.readlink(self.link_path) == self._slave_name:
                self.link_path.unlink()

    # ----------------------------------------------------------------- I/O
    def read(self, timeout_s: float = 0.0, max_bytes: int = 4096) -> bytes:
        """Bytes sent by the host, waiting at most ``timeout_s`` for the first one.

        Returns b'' when nothing arrived or the device is unplugged (then it waits out the
        timeout, so a serving loop keeps its pace, but returns as soon as a replug brings the
        port back: a host may send the moment the port reappears)."""
        fd = self._master  # one attribute read is atomic; the fd is re-checked under the lock
        if fd is None:
            if timeout_s <= 0.0 or not self._plugged.wait(timeout_s):
                return b''
            fd = self._master
            if fd is None:
                return b''
        poller = self._poller
        if poller is None or self._poller_fd != fd:
            # one poll object per pty (a replug makes a new fd): no list built per wait
            poller = select.poll()
            poller.register(fd, select.POLLIN)
            self._poller, self._poller_fd = poller, fd
        try:
            # blocks in the kernel until the host writes (or the timeout): no busy polling
            ready = poller.poll(max(timeout_s, 0.0) * 1000.0)
        except (OSError, ValueError):
            return b''  # closed by a concurrent unplug
        if not ready:
            return b''
        with self._lock:
            if self._master != fd:
                return b''
            try:
                data = os.read(fd, max_bytes)
            except BlockingIOError:
                return b''
            except OSError as exc:
                if exc.errno == errno.EIO:
                    return b''
                raise
        if self.stalled:
            return b''  # the device hears nothing while stalled
        self.bytes_in += len(data)
        return data

    def write(self, data: bytes) -> int:
        """Send bytes to the host after fault injection; returns the bytes actually queued.

        Never blocks: if the tty buffer is full (nobody reading) the rest is dropped, as bytes
        on a wire with no listener would be. Returns 0 while unplugged, stalled or muted (the
        dropped bytes are counted in ``bytes_suppressed``)."""
        if self.muted or self.stalled:
            self.bytes_suppressed += len(data)
            return 0
        if self.fault_hook is not None:
            data = self.fault_hook(data)
        data = self.fault_injector.apply(data)
        return self._send(data)

    def write_noise(self, data: bytes) -> int:
        """Send line noise: bypasses :attr:`muted` and the fault injection (it is the fault),
        but not a stall or an unplug. Returns the bytes queued."""
        if self.stalled:
            return 0
        return self._send(data)

    def stall(self, duration_s: float) -> None:
        """Kill the line for ``duration_s`` [s] from now: host bytes are discarded and nothing
        is sent; afterwards the device carries on (0 ends a stall at once)."""
        if not math.isfinite(duration_s) or duration_s < 0.0:
            raise ValueError(f'stall duration must be finite and >= 0 s, got {duration_s}')
        self._silent_until_s = self._clock() + duration_s

    @property
    def stalled(self) -> bool:
        return self._clock() < self._silent_until_s

    def _send(self, data: bytes) -> int:
        with self._lock:
            fd = self._master
            if fd is None or not data:
                return 0
            sent = 0
            view = memoryview(data)
            while sent < len(data):
                try:
                    n = os.write(fd, view[sent:])
                except BlockingIOError:
                    break
                except OSError as exc:
                    if exc.errno == errno.EIO:
                        break
                    raise
                sent += n
        self.bytes_out += sent
        return sent

    def set_faults(self, config: FaultConfig) -> None:
        """Replace the fault configuration (re-seeds the RNG)."""
        self.fault_injector = FaultInjector(config)
