"""The Jazzy ``main()`` idiom shared by every contiro node.

Shutdown order. rclpy's own SIGINT/SIGTERM handlers (installed by a plain ``rclpy.init()``)
trigger the executors' guard conditions and shut every context down from a thread of their own,
and Python's default SIGINT handler raises KeyboardInterrupt in whatever the main thread runs.
Either way a callback that is dispatched at that moment (a timer publishing, a log line going
to /rosout) fails with "publisher's context is invalid" or KeyboardInterrupt, and the
EventsExecutor logs it as ``[FATAL] Exception in 'timers' callback``. :func:`run_node` therefore
starts rclpy without its signal handlers and installs :class:`StopRequest`, which only sets a
flag; then, in this order:

1. the spin loop sees the flag and returns (within one ``wake_s``): no callback runs any more
   (a multi-threaded executor is shut down here, to wait for its worker threads' callbacks);
2. the node's ``shutdown()`` does its safe-stop work (servo torque off, device threads joined)
   while the context is still valid, so a device thread that publishes meanwhile does not fail;
3. the middleware teardown: the executor is shut down (it takes every callback back from the
   middleware), the node is destroyed (with the last node, its DDS participant), and only then
   the context is shut down. This is native code (Fast DDS), and a hang in it cost a
   controller a SIGKILL on a loaded CI machine; it runs after the safe stop, so a hang there
   cannot hold the safe stop back, and it is bounded by :data:`TEARDOWN_BOUND_S`.

A signal during start-up raises KeyboardInterrupt (start-up may take seconds: numba, IPOPT);
one during steps 2-3 is ignored, so a second Ctrl-C cannot cut the safe stop short (SIGKILL
still can). After step 3 the handlers from before are back (SIGTERM ends the process again).
A node that cannot start (bad parameter, missing device) exits with code 2 and one clear line.
"""

from __future__ import annotations

import contextlib
import cProfile
import faulthandler
import gc
import io
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from types import FrameType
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
from rclpy.signals import SignalHandlerOptions

EXIT_STARTUP_FAILURE = 2
#: Step 3 of the module docstring (executor shutdown, node destroy, context shutdown), at most
#: [s]. It takes 0.05 s, and a node's whole exit after SIGINT 0.15-0.51 s (about 250 controller
#: stops in the sim graph pinned to one core beside a busy loop). A hang there blocks the main
#: thread in native code, where no Python signal handler runs; faulthandler's watchdog thread
#: does not need the interpreter: past the bound it writes every thread's stack to stderr (the
#: node's log) and exits with code 1, within the launcher's 10 s SIGINT grace.
TEARDOWN_BOUND_S = 5.0

#: ``kill -USR1 <pid>`` writes every thread's Python stack to the node's stderr (its log) and
#: the node carries on: faulthandler does it from the signal handler in C, so it works while
#: the interpreter is deadlocked (a thread stuck on a lock), which is when it is needed.
STACK_DUMP_SIGNAL = signal.SIGUSR1


def enable_stack_dump(signum: int = STACK_DUMP_SIGNAL) -> bool:
    """Register the stack dump on ``signum``; False when stderr has no file descriptor (a
    captured stderr in a test), where it cannot write."""
    try:
        faulthandler.register(signum, file=sys.stderr, all_threads=True, chain=False)
    except (io.UnsupportedOperation, AttributeError, ValueError):
        return False
    return True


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
    executor: Executor,
    context: Context | None = None,
    wake_s: float = 0.25,
    stop: threading.Event | None = None,
) -> None:
    """Spin ``executor`` until ``context`` (default: the global one) is shut down or ``stop``
    is set.

    EventsExecutor.spin() in rclpy 7.1 blocks without running timers or signal handlers;
    bounded spin_once calls keep both working, with either executor, and bound the time from a
    stop request to the return to ``wake_s``.
    """
    ok = context.ok if context is not None else rclpy.ok
    stopped = stop.is_set if stop is not None else (lambda: False)
    while ok() and not stopped():
        executor.spin_once(timeout_sec=wake_s)


class StopRequest:
    """SIGINT/SIGTERM handler of a node process (see the module docstring for the order).

    ``phase`` is ``'starting'`` (a signal raises KeyboardInterrupt), ``'spinning'`` (a signal
    sets :attr:`event`; a second one while the loop has not yet returned raises
    KeyboardInterrupt, for a callback that hangs) or ``'stopping'`` (signals are ignored).
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.event = threading.Event()
        self.phase = 'starting'
        self.signals_received = 0
        self._previous: dict[int, object] = {}

    def install(self) -> None:
        for signum in self.SIGNALS:
            self._previous[signum] = signal.signal(signum, self)

    def restore(self) -> None:
        """The handlers from before :meth:`install`: once the node is stopped, SIGTERM ends the
        process at once again (a hang later in the exit is not shielded by 'stopping')."""
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)  # type: ignore[arg-type]
        self._previous.clear()

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        self.signals_received += 1
        if self.phase == 'stopping':
            return
        if self.phase == 'starting' or self.event.is_set():
            raise KeyboardInterrupt
        self.event.set()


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
    stop = StopRequest()
    rclpy.init(
        args=list(args) if args is not None else None,
        signal_handler_options=SignalHandlerOptions.NO,
    )
    stop.install()
    enable_stack_dump()
    node: Node | None = None
    executor: Executor | None = None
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
        executor.add_node(node)
        stop.phase = 'spinning'
        with _profiled(node.get_name()):
            spin_until_shutdown(executor, stop=stop.event)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        stop.phase = 'stopping'
        try:
            _stop_node(node, executor, waits_for_workers=threads > 1)
        finally:
            stop.restore()
            # the stack dump belongs to the running node; the interpreter's exit runs without it
            faulthandler.unregister(STACK_DUMP_SIGNAL)
    return 0


def _stop_node(node: Node | None, executor: Executor | None, waits_for_workers: bool) -> None:
    """Steps 1 (its multi-threaded part) to 3 of the module docstring."""
    try:
        if executor is not None and waits_for_workers:
            # worker threads may still be inside a callback: the safe stop must not race it
            executor.shutdown(timeout_sec=1.0)
        stop = getattr(node, 'shutdown', None)
        if callable(stop):
            stop()
    finally:
        with _bounded(TEARDOWN_BOUND_S):
            try:
                if executor is not None and not waits_for_workers:
                    executor.shutdown(timeout_sec=1.0)
                if node is not None:
                    node.destroy_node()
            finally:
                rclpy.try_shutdown()


@contextlib.contextmanager
def _bounded(bound_s: float) -> Iterator[None]:
    """Exit the process (code 1, every thread's stack on stderr) if the block takes longer than
    ``bound_s``: faulthandler's watchdog is a native thread, it acts while the main thread is
    stuck in native code holding the GIL. Without a stderr descriptor (pytest's capsys) the
    block runs unbounded."""
    armed = True
    try:
        faulthandler.dump_traceback_later(bound_s, exit=True)
    except (io.UnsupportedOperation, RuntimeError):  # no descriptor / sys.stderr is None
        armed = False
    try:
        yield
    finally:
        if armed:
            faulthandler.cancel_dump_traceback_later()


def main_for(factory: Callable[[], Node]) -> Callable[[Sequence[str] | None], None]:
    """Build a console-script ``main(args=None)`` for a node class or factory."""

    def main(args: Sequence[str] | None = None) -> None:
        sys.exit(run_node(factory, args))

    return main
