"""The Jazzy ``main()`` idiom shared by every contiro node.

rclpy installs SIGINT/SIGTERM handlers that shut the context down; after that no message can be
published, so a node's safe-stop work (servo torque off, closing a bag) happens in its
``shutdown()`` method, called from ``finally`` through the hardware library directly.
A node that cannot start (bad parameter, missing device) exits with code 2 and one clear line.
"""

from __future__ import annotations

import contextlib
import cProfile
import gc
import io
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Protocol

import rclpy
from rclpy.context import Context
from rclpy.executors import (
    Executor,
    ExternalShutdownException,
    MultiThreadedExecutor,
    SingleThreadedExecutor,
)
from rclpy.experimental.events_executor import EventsExecutor
from rclpy.node import Node

EXIT_STARTUP_FAILURE = 2

#: Environment variable choosing the executor of a single-threaded node: ``events`` (default,
#: rclpy's C++ EventsExecutor) or ``classic`` (rclpy's Python SingleThreadedExecutor).
EXECUTOR_ENV = 'CONTIRO_EXECUTOR'
EXECUTOR_KINDS = ('events', 'classic')
#: Environment variable naming a directory: when set, each node writes a cProfile there on exit.
PROFILE_ENV = 'CONTIRO_PROFILE_DIR'


class StartupError(RuntimeError):
    """A node refuses to start: the message names the parameter or device at fault."""


def make_executor(kind: str | None = None, context: Context | None = None) -> Executor:
    """The executor a contiro node spins on.

    The EventsExecutor dispatches from C++ and does not rebuild a wait set on every wake-up. In
    the full graph on 2 cores it took the sensor-to-command latency p99 from 59 to 15 ms and the
    recorder from 47 to 19 % of a core (docs/status.md; ``bench/bench_graph.py --record`` with
    and without ``CONTIRO_EXECUTOR=classic``).
    """
    chosen = kind if kind is not None else os.environ.get(EXECUTOR_ENV, 'events')
    if chosen == 'events':
        try:
            return EventsExecutor(context=context)
        except io.UnsupportedOperation:
            # It enables faulthandler on sys.stderr, which needs a file descriptor; a captured
            # stderr (pytest's capsys) has none. The classic executor works there.
            return SingleThreadedExecutor(context=context)
    if chosen == 'classic':
        return SingleThreadedExecutor(context=context)
    raise StartupError(f'{EXECUTOR_ENV}={chosen!r}: expected one of {", ".join(EXECUTOR_KINDS)}')


@contextlib.contextmanager
def _profiled(node_name: str) -> Iterator[None]:
    """Profile the spinning thread into ``$CONTIRO_PROFILE_DIR/<node>.prof`` when that is set.

    A diagnostic for finding where a node spends its CPU (read with ``python -m pstats``);
    only the executor thread is profiled, not device reader threads.
    """
    directory = os.environ.get(PROFILE_ENV)
    if not directory:
        yield
        return
    profiler = cProfile.Profile()
    profiler.enable()
    try:
        yield
    finally:
        profiler.disable()
        Path(directory).mkdir(parents=True, exist_ok=True)
        profiler.dump_stats(str(Path(directory) / f'{node_name}.prof'))


def spin_until_shutdown(
    executor: Executor, context: Context | None = None, wake_s: float = 0.25
) -> None:
    """Spin ``executor`` until ``context`` (default: the global one) is shut down.

    EventsExecutor.spin() in rclpy 7.1 blocks without running timers or signal handlers;
    bounded spin_once calls keep both working, with either executor.
    """
    ok = context.ok if context is not None else rclpy.ok
    while ok():
        executor.spin_once(timeout_sec=wake_s)


class _Stoppable(Protocol):
    def shutdown(self) -> None: ...


def run_node(
    factory: Callable[[], Node],
    args: Sequence[str] | None = None,
    threads: int = 1,
) -> int:
    """Create the node, spin it until Ctrl-C/SIGTERM, then shut it down cleanly.

    Returns the process exit code (0 clean, 2 start-up failure).
    """
    rclpy.init(args=list(args) if args is not None else None)
    node: Node | None = None
    try:
        try:
            executor = (
                MultiThreadedExecutor(num_threads=threads) if threads > 1 else make_executor()
            )
            node = factory()
        except (StartupError, ValueError) as error:
            print(f'[contiro] start-up refused: {error}', file=sys.stderr, flush=True)
            return EXIT_STARTUP_FAILURE
        except rclpy.exceptions.ParameterException as error:
            print(f'[contiro] invalid parameter: {error}', file=sys.stderr, flush=True)
            return EXIT_STARTUP_FAILURE
        # What start-up allocated (modules, parameters, tables) lives as long as the node: move
        # it out of the collector's reach, so the full collections a long run triggers only
        # walk the objects made since, not the whole heap, in the middle of a control cycle.
        gc.collect()
        gc.freeze()
        try:
            executor.add_node(node)
            with _profiled(node.get_name()):
                spin_until_shutdown(executor)
        except Exception:
            # A callback that was running when SIGINT/SIGTERM shut the context down fails to
            # publish: that is the shutdown, not an error. Anything else is re-raised.
            if rclpy.ok():
                raise
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            stop = getattr(node, 'shutdown', None)
            if callable(stop):
                stop()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def main_for(factory: Callable[[], Node]) -> Callable[[Sequence[str] | None], None]:
    """Build a console-script ``main(args=None)`` for a node class or factory."""

    def main(args: Sequence[str] | None = None) -> None:
        sys.exit(run_node(factory, args))

    return main
