"""A node that is inside a publishing timer callback most of the time (for the SIGINT test).

``busy_node.py [--ros-args ...]``: a 500 Hz timer whose callback works ~1 ms (so the executor
thread runs Python code nearly all the time), publishes on /smoke/busy and logs at debug level.
A signal is then almost certain to land inside a callback: exactly the case where rclpy's own
handlers (context shut down under the callback) or Python's KeyboardInterrupt made the
EventsExecutor log ``[FATAL] Exception in 'timers' callback``.
"""

from __future__ import annotations

import sys
import time

from rclpy.node import Node
from std_msgs.msg import String

from contiro_ros_common.node_main import run_node
from contiro_ros_common.qos import COMMAND_QOS


class Busy(Node):
    def __init__(self) -> None:
        super().__init__('smoke_busy')
        self._publisher = self.create_publisher(String, '/smoke/busy', COMMAND_QOS)
        self._message = String()
        self._count = 0
        self.create_timer(0.002, self._tick)

    def _tick(self) -> None:
        until = time.perf_counter() + 0.001
        while time.perf_counter() < until:  # Python bytecode, where a signal handler runs
            self._count += 1
        self._message.data = str(self._count)
        self._publisher.publish(self._message)
        self.get_logger().debug('tick')


if __name__ == '__main__':
    sys.exit(run_node(Busy, sys.argv[1:]))
