"""Line noise: random bytes at a serial line's full rate in place of a device's frames (ROS-free).

A line at ``baud`` carries ``baud / 10`` bytes per second (8N1: start + 8 data + stop bits). A
pty has no baud, so :class:`LineNoise` paces the writes itself on its own clock: each
:meth:`LineNoise.pump` sends the bytes the elapsed time owes every noisy device, and a
background thread pumps every ``period_s`` while at least one device is noisy (none runs
otherwise). While noisy a device is :attr:`~PtyDevice.muted`: its emulator keeps running
(sequence numbers and schedules advance as if the frames were sent) but its frames never
reach the wire; turning the noise off unmutes it and the frames resume.
"""

from __future__ import annotations

import random
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

BITS_PER_BYTE = 10  # 8N1


class NoiseSink(Protocol):
    """What a noisy device needs (``PtyDevice``)."""

    muted: bool

    def write_noise(self, data: bytes) -> int: ...


@dataclass
class _Source:
    device: NoiseSink
    bytes_per_s: float
    rng: random.Random
    last_s: float
    owed: float = 0.0
    sent: int = 0
    offered: int = 0


class LineNoise:
    """Random bytes at full line rate on any number of devices; thread-safe.

    ``max_backlog_s`` caps the bytes a late pump may owe (a line cannot carry more than its
    rate, so a stalled pump resumes at the line rate instead of bursting).
    """

    def __init__(
        self,
        *,
        clock: Callable[[], float] = time.monotonic,
        period_s: float = 0.005,
        max_backlog_s: float = 0.05,
    ) -> None:
        if not period_s > 0.0 or not max_backlog_s >= period_s:
            raise ValueError('need period_s > 0 and max_backlog_s >= period_s')
        self._clock = clock
        self.period_s = period_s
        self.max_backlog_s = max_backlog_s
        self._sources: dict[str, _Source] = {}
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._sleep = time.sleep

    def start(self, name: str, device: NoiseSink, baud: int, rng: random.Random) -> None:
        """Mute ``device`` and send noise on it at ``baud / 10`` bytes per second."""
        if baud <= 0:
            raise ValueError(f'baud must be positive, got {baud}')
        with self._lock:
            device.muted = True
            self._sources[name] = _Source(device, baud / BITS_PER_BYTE, rng, self._clock())
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name='line-noise', daemon=True)
                self._thread.start()

    def stop(self, name: str) -> None:
        """End the noise on ``name`` and unmute it (no-op if it was not noisy)."""
        with self._lock:
            source = self._sources.pop(name, None)
            if source is not None:
                source.device.muted = False

    def stop_all(self) -> None:
        for name in self.active():
            self.stop(name)

    def active(self) -> tuple[str, ...]:
        with self._lock:
            return tuple(self._sources)

    def bytes_sent(self, name: str) -> int:
        """Noise bytes the device accepted on ``name`` so far (0 if not noisy)."""
        with self._lock:
            source = self._sources.get(name)
            return 0 if source is None else source.sent

    def pump(self) -> int:
        """Send every noisy device the bytes owed since the last pump; returns bytes offered."""
        total = 0
        with self._lock:
            now = self._clock()
            for source in self._sources.values():
                elapsed = min(max(now - source.last_s, 0.0), self.max_backlog_s)
                source.last_s = now
                source.owed += elapsed * source.bytes_per_s
                count = int(source.owed)
                if count <= 0:
                    continue
                source.owed -= count
                # bytes a full tty buffer refuses are lost, as on a wire nobody reads
                source.sent += source.device.write_noise(source.rng.randbytes(count))
                source.offered += count
                total += count
        return total

    def _run(self) -> None:
        while True:
            with self._lock:
                if not self._sources:
                    self._thread = None
                    return
            self.pump()
            self._sleep(self.period_s)  # the thread ends within one period of the last stop
