"""Run the graph on a starved machine: pinned to fewer cores, with busy loops beside it.

The rig's computer may be a NUC, a Jetson or a Raspberry Pi that also runs a recorder and a
viewer; the development machine is a 2-core VM. To leave a margin, the closed-loop checks run
the whole graph (and the recorder in the calling process) on one core, optionally with CPU-bound
processes competing with it. Children inherit the CPU affinity of the process that starts them,
so pinning the caller for the duration pins every node it launches.

    with starved(cpus={0}, busy_loops=2):
        runner.start(); ...
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from collections.abc import Iterator

__all__ = ['BUSY_LOOP_CODE', 'parse_cpus', 'starved']

#: What one busy-loop process runs: pure interpreted spinning, no I/O, no sleeping.
BUSY_LOOP_CODE = 'while True:\n    pass\n'


def parse_cpus(text: str) -> set[int]:
    """``'0'``, ``'0,1'`` or ``'0-1'`` -> a set of CPU indices (ValueError if empty or bad)."""
    cpus: set[int] = set()
    for raw in text.split(','):
        part = raw.strip()
        if not part:
            continue
        if '-' in part:
            low, high = (int(p) for p in part.split('-', 1))
            if high < low:
                raise ValueError(f'bad CPU range {part!r}')
            cpus.update(range(low, high + 1))
        else:
            cpus.add(int(part))
    if not cpus or min(cpus) < 0:
        raise ValueError(f'no valid CPUs in {text!r}')
    available = os.sched_getaffinity(0)
    if not cpus <= available:
        raise ValueError(
            f'CPUs {sorted(cpus - available)} not available (have {sorted(available)})'
        )
    return cpus


@contextlib.contextmanager
def starved(
    cpus: set[int] | None = None, busy_loops: int = 0, own_session: bool = True
) -> Iterator[list[int]]:
    """Pin this process (and so every child it starts) to ``cpus``; run ``busy_loops`` spinning
    processes on the whole machine meanwhile. Yields their pids; restores the affinity and kills
    the busy loops on exit, also on error.

    ``own_session``: each busy loop runs in a session of its own, as a program started from
    another terminal (a viewer, a recorder) does; where the kernel groups the scheduling of
    sessions (``/proc/sys/kernel/sched_autogroup_enabled``), the graph then competes with each
    loop as one group against another. ``False`` puts them in this session: the graph's eight
    processes then each compete with the loops one for one."""
    if busy_loops < 0:
        raise ValueError(f'busy_loops must be >= 0, got {busy_loops}')
    original = os.sched_getaffinity(0)
    loops: list[subprocess.Popen[bytes]] = []
    try:
        # The busy loops start before the pinning: they keep the whole machine's affinity and
        # compete with the graph wherever the scheduler puts them.
        for _ in range(busy_loops):
            loops.append(
                subprocess.Popen(
                    [sys.executable, '-c', BUSY_LOOP_CODE],
                    stdin=subprocess.DEVNULL,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                    start_new_session=own_session,
                )
            )
        if cpus is not None:
            os.sched_setaffinity(0, cpus)
        yield [p.pid for p in loops]
    finally:
        os.sched_setaffinity(0, original)
        for loop in loops:
            loop.send_signal(signal.SIGKILL)
        for loop in loops:
            loop.wait(timeout=10.0)
