"""The Jazzy ``main()`` idiom shared by every contiro node.

rclpy installs SIGINT/SIGTERM handlers that shut the context down; after that no message can be
published, so a node's safe-stop work (servo torque off, closing a bag) happens in its
``shutdown()`` method, called from ``finally`` through the hardware library directly.
A node that cannot start (bad parameter, missing device) exits with code 2 and one clear line.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from typing import Protocol

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node

EXIT_STARTUP_FAILURE = 2


class StartupError(RuntimeError):
    """A node refuses to start: the message names the parameter or device at fault."""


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
            node = factory()
        except (StartupError, ValueError) as error:
            print(f'[contiro] start-up refused: {error}', file=sys.stderr, flush=True)
            return EXIT_STARTUP_FAILURE
        except rclpy.exceptions.ParameterException as error:
            print(f'[contiro] invalid parameter: {error}', file=sys.stderr, flush=True)
            return EXIT_STARTUP_FAILURE
        try:
            if threads > 1:
                executor = MultiThreadedExecutor(num_threads=threads)
                executor.add_node(node)
                executor.spin()
            else:
                rclpy.spin(node)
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
