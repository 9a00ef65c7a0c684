"""A private rclpy context that watches and drives a running graph (tests, benches, bringup).

The probe lives in its own :class:`rclpy.Context` with an executor thread, so a test process can
subscribe, publish and wait for discovery without touching the global context.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import rclpy
from rclpy.qos import QoSProfile

from contiro_ros_common.node_main import make_executor, spin_until_shutdown
from contiro_ros_common.qos import qos_for_topic
from contiro_ros_common.services import call_service


@dataclass
class Recording:
    """Messages received on one topic, with their receive times (time.monotonic, s)."""

    topic: str
    messages: list[Any] = field(default_factory=list)
    receive_times_s: list[float] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def append(self, message: Any) -> None:
        with self.lock:
            self.messages.append(message)
            self.receive_times_s.append(time.monotonic())

    def count(self) -> int:
        with self.lock:
            return len(self.messages)

    def snapshot(self) -> tuple[list[Any], list[float]]:
        with self.lock:
            return list(self.messages), list(self.receive_times_s)

    def last(self) -> Any | None:
        with self.lock:
            return self.messages[-1] if self.messages else None


class RosProbe:
    """Subscribe to / publish on a live graph from a private context and executor thread."""

    def __init__(self, name: str = 'contiro_probe') -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self._executor = make_executor(context=self.context)
        self._executor.add_node(self.node)
        self.errors: list[str] = []  # exceptions the spinning thread met (and survived)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        # An exception out of a callback must not end the recordings in silence (every topic
        # would then look stalled): it is kept in ``errors`` and the spinning goes on. Once the
        # context is shut down the probe is closing and the loop ends.
        while self.context.ok():
            try:
                spin_until_shutdown(self._executor, self.context)
            except Exception as error:
                if not self.context.ok():
                    return
                self.errors.append(f'{type(error).__name__}: {error}')
                print(f'[probe] spin error, spinning on: {self.errors[-1]}', flush=True)

    def record(self, topic: str, message_type: Any, qos: QoSProfile | None = None) -> Recording:
        recording = Recording(topic)
        self.node.create_subscription(
            message_type, topic, recording.append, qos or qos_for_topic(topic)
        )
        return recording

    def publisher(self, topic: str, message_type: Any, qos: QoSProfile | None = None) -> Any:
        return self.node.create_publisher(message_type, topic, qos or qos_for_topic(topic))

    def topic_names(self) -> set[str]:
        return {name for name, _types in self.node.get_topic_names_and_types()}

    def publisher_count(self, topic: str) -> int:
        return int(self.node.count_publishers(topic))

    def wait_for_publishers(self, topics: list[str], timeout_s: float) -> list[str]:
        """Wait until every topic has a publisher; return the ones still missing."""
        return wait_for_condition(
            lambda: [t for t in topics if self.publisher_count(t) == 0], timeout_s
        )

    def set_parameter(self, node_name: str, name: str, value: Any, timeout_s: float = 20.0) -> Any:
        """``set_parameters`` on a running node through its service; the SetParametersResult
        (``successful``, ``reason``)."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        request = SetParameters.Request(
            parameters=[Parameter(name, value=value).to_parameter_msg()]
        )
        service = f'/{node_name}/set_parameters'
        return call_service(self.node, SetParameters, service, request, timeout_s).results[0]

    def close(self) -> None:
        # The context first: that ends the spin loop; then the executor and the node.
        rclpy.try_shutdown(context=self.context)
        self._thread.join(timeout=2.0)
        self._executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()


def wait_for_condition(missing: Callable[[], list[str]], timeout_s: float) -> list[str]:
    """Poll ``missing()`` until it returns an empty list or time runs out; return the rest."""
    deadline = time.monotonic() + timeout_s
    left = missing()
    while left and time.monotonic() < deadline:
        time.sleep(0.05)
        left = missing()
    return left
