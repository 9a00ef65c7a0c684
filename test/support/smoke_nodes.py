"""Two minimal nodes for the DDS smoke test: ``talker`` publishes, ``listener`` exits 0 once it
has heard five messages (exit code 3 if it hears nothing within its timeout)."""

from __future__ import annotations

import sys

import rclpy
from rclpy.node import Node
from std_msgs.msg import String

from contiro_ros_common.node_main import run_node
from contiro_ros_common.qos import COMMAND_QOS


class Talker(Node):
    def __init__(self) -> None:
        super().__init__('smoke_talker')
        self._publisher = self.create_publisher(String, '/smoke/chatter', COMMAND_QOS)
        self._count = 0
        self.create_timer(0.05, self._tick)

    def _tick(self) -> None:
        self._count += 1
        self._publisher.publish(String(data=f'hello {self._count}'))


class Listener(Node):
    def __init__(self) -> None:
        super().__init__('smoke_listener')
        self.heard: list[str] = []
        self.create_subscription(String, '/smoke/chatter', self._on_message, COMMAND_QOS)
        self._deadline = self.create_timer(20.0, self._give_up)

    def _on_message(self, message: String) -> None:
        self.heard.append(message.data)
        print(f'heard: {message.data}', flush=True)
        if len(self.heard) >= 5:
            raise SystemExit(0)

    def _give_up(self) -> None:
        raise SystemExit(3)


if __name__ == '__main__':
    role = sys.argv[1]
    factory = Talker if role == 'talker' else Listener
    try:
        code = run_node(factory, sys.argv[2:])
    except SystemExit as done:
        rclpy.try_shutdown()
        code = int(done.code or 0)
    sys.exit(code)
