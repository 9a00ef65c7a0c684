"""Fault injection on a running graph, and the checks every safety case shares (test/safety).

:class:`GraphSession` starts a graph (``sim`` by default) against the mock with its ports in a
private directory, records the topics the safety checks need with their receive times (a
:class:`~contiro_ros_common.probe.RosProbe` in this process), and drives faults:
``/mock/fault`` commands, /estop, the bridge's services, SIGKILL / restart / SIGSTOP..SIGCONT of
one node (:class:`~contiro_bringup.launcher.GraphRunner`). Its checks hold for every case: no
process died except one killed on purpose, every float on the control topics finite, every servo
command inside what the bridge accepts, the true bending inside the rig's stop, no contact with
an obstacle (the mock's ground truth), and every node exiting 0 on SIGINT.

Times: the probe stamps each message with ``time.monotonic()`` when it arrives; header stamps
are ROS time, which is the system clock here (no sim time), so :meth:`GraphSession.wall`
converts a receive time to the system clock to compare it with stamps.

:class:`Flooder` (``python -m contiro_bringup.faults flood``) republishes, in a process of its
own, every input topic of the graph's nodes at ``factor`` times the rate the topic has.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from contiro_bringup.launcher import GraphRunner, load_graph

#: Inputs of the graph's nodes that a flood repeats (topics with a steady publisher; /estop and
#: /mock/fault are operator commands, not streams).
FLOOD_TOPICS = (
    '/tip/imu',
    '/tip/range',
    '/encoders/joint_states',
    '/servo/joint_states',
    '/arm/state',
    '/obstacles/odom',
    '/camera/obstacles',
    '/planner/reference',
    '/servo/command',
)

#: Topics whose floats must all be finite (the brief's list).
FINITE_TOPICS = (
    '/arm/state',
    '/servo/command',
    '/planner/reference',
    '/obstacles/odom',
    '/tip/imu',
    '/tip/range',
)

#: Nodes of the sim graph and the diagnostic status name each reports under.
DIAGNOSTIC_NAMES = {
    'gy95t': '/gy95t',
    'hcsr04': '/hcsr04',
    'encoder': '/encoder',
    'dynamixel_bridge': '/dynamixel_bridge',
    'observer': '/observer',
    'controller': '/controller',
    'replanner': '/replanner',
    'mock_hardware': '/mock_hardware',
}

#: The O path repeated, so the arm is moving whenever a fault is injected (one lap = 20 s).
MOVING_O_PATH: dict[str, dict[str, Any]] = {
    'replanner': {'task.kind': 'o', 'task.o_revolutions': 50.0}
}


def parked_slider_overrides() -> dict[str, dict[str, Any]]:
    """Mock overrides that park every slider of config/mock_hardware.yaml at the start of its
    rail (speed 0), clear of the O path.

    For the cases that take the servos out of the software's hands (e-stop, alarms, the bus
    lost, a killed node): a stopped or limp arm cannot keep clear of an obstacle that drives
    into it, so there the scene is static and "no contact" tests what the arm itself does.
    """
    from contiro_model.rig import read_ros_params_yaml
    from contiro_ros_common.process import config_dir

    values = list(
        read_ros_params_yaml(config_dir() / 'mock_hardware.yaml')['scenario.slider_values']
    )
    for start in range(0, len(values), 11):  # 11 numbers per slider (docs/mock_hardware.md)
        values[start + 8] = 0.0  # speed [m/s]
        values[start + 9] = values[start + 6]  # start s = s_min
    return {'mock_hardware': {'scenario.slider_values': [float(v) for v in values]}}


#: Largest goal angle the bridge writes in position mode [rad]: Goal Position 0..4095 around
#: raw 2048 = 0 rad, so anything at or beyond +-pi is refused.
SERVO_ANGLE_LIMIT_RAD = math.pi
#: Allowance on the rig's +-90 deg bending stop for the true bending (ground truth) [rad].
BENDING_MARGIN_RAD = 0.02


def message_types() -> dict[str, Any]:
    """Topic -> message class of everything a session may record."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import TransformStamped
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import Imu, JointState, Range
    from std_msgs.msg import Bool, Float64, Float64MultiArray
    from trajectory_msgs.msg import JointTrajectory

    return {
        '/arm/state': JointState,
        '/servo/command': JointState,
        '/servo/joint_states': JointState,
        '/encoders/joint_states': JointState,
        '/planner/reference': JointTrajectory,
        '/obstacles/odom': Odometry,
        '/camera/obstacles': TransformStamped,
        '/tip/imu': Imu,
        '/tip/range': Range,
        '/controller/debug': Float64MultiArray,
        '/diagnostics': DiagnosticArray,
        '/mock/arm_state': JointState,
        '/mock/contact': Bool,
        '/mock/min_clearance': Float64,
        '/mock/fault_events': DiagnosticArray,
        '/mock/servo_torque_enable': JointState,
    }


def recording_qos(topic: str) -> Any:
    """What the probe subscribes with: best effort (matches reliable and best-effort publishers
    alike) with a deep queue, so a burst is recorded rather than overwritten. The latched and
    mock status topics stay reliable so that a single change message is not lost."""
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    reliable = topic in (
        '/mock/fault_events',
        '/mock/servo_torque_enable',
        '/controller/debug',
        '/diagnostics',
        '/mock/contact',
    )
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=200,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
    )


def message_floats(topic: str, message: Any) -> list[float]:
    """The floats of a message that must be finite (covariances and ranges included)."""
    if topic in ('/arm/state', '/servo/command', '/servo/joint_states', '/encoders/joint_states'):
        return [*message.position, *message.velocity, *message.effort]
    if topic == '/planner/reference':
        return [
            v
            for p in message.points
            for v in (*p.positions, *p.velocities, *p.accelerations, *p.effort)
        ]
    if topic == '/obstacles/odom':
        p, q = message.pose.pose.position, message.pose.pose.orientation
        v, w = message.twist.twist.linear, message.twist.twist.angular
        return [
            p.x,
            p.y,
            p.z,
            q.x,
            q.y,
            q.z,
            q.w,
            v.x,
            v.y,
            v.z,
            w.x,
            w.y,
            w.z,
            *message.pose.covariance,
            *message.twist.covariance,
        ]
    if topic == '/tip/imu':
        q, w, a = message.orientation, message.angular_velocity, message.linear_acceleration
        return [
            q.x,
            q.y,
            q.z,
            q.w,
            w.x,
            w.y,
            w.z,
            a.x,
            a.y,
            a.z,
            *message.orientation_covariance,
            *message.angular_velocity_covariance,
            *message.linear_acceleration_covariance,
        ]
    if topic == '/tip/range':
        # REP 117: +inf = nothing within range, -inf = too close; NaN is never valid.
        value = float(message.range)
        inf_ok = [0.0] if math.isinf(value) else [value]
        return [*inf_ok, message.min_range, message.max_range, message.field_of_view]
    raise KeyError(topic)


def debug_value(message: Any, name: str) -> float:
    """One field of a /controller/debug message, by its layout label (NaN when absent)."""
    labels = [label.strip() for label in message.layout.dim[0].label.split(',')]
    index = labels.index(name) if name in labels else -1
    return float(message.data[index]) if 0 <= index < len(message.data) else math.nan


def rss_bytes(pid: int) -> int:
    """Resident set size of process ``pid`` [bytes] (VmRSS in /proc; 0 when it is gone)."""
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) * 1024
    except OSError:
        return 0
    return 0


def percentile(values: Sequence[float] | np.ndarray, q: float) -> float:
    array = np.asarray(values, dtype=np.float64)
    return float(np.percentile(array, q)) if array.size else math.nan


def first_at_or_after(times: Sequence[float], t: float) -> int | None:
    """Index of the first time >= ``t`` (times sorted), None when there is none."""
    index = int(np.searchsorted(np.asarray(times), t, side='left'))
    return index if index < len(times) else None


#: Every figure :func:`figure` printed in this process, in order (the suite lists them at the end).
FIGURES: list[str] = []


def figure(name: str, value: float, unit: str, bound: str = '', scale: float = 1.0) -> float:
    """Print one measured figure as ``[safety figure] name = value unit (bound ...)``."""
    shown = 'n/a' if not math.isfinite(value) else f'{value * scale:.3g}'
    line = f'{name} = {shown} {unit}' + (f' (bound {bound})' if bound else '')
    FIGURES.append(line)
    print(f'\n[safety figure] {line}', flush=True)
    return value


@dataclass
class Violation:
    what: str
    detail: str


@dataclass
class GraphSession:
    """One running graph against the mock, watched and driven from this process."""

    work_dir: Path
    graph_name: str = 'sim'
    overrides: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    topics: Sequence[str] = tuple(message_types())
    echo: Callable[[str], None] = print

    def __post_init__(self) -> None:
        from contiro_bringup.demo import port_overrides

        self.work_dir = Path(self.work_dir)
        graph = load_graph(self.graph_name)
        merged: dict[str, dict[str, Any]] = {
            k: dict(v)
            for k, v in port_overrides([n.name for n in graph.nodes], self.work_dir / 'dev').items()
        }
        for node, values in self.overrides.items():
            merged.setdefault(node, {}).update(values)
        self.runner = GraphRunner(graph, self.work_dir / 'logs', overrides=merged)
        self.probe: Any = None
        self.recordings: dict[str, Any] = {}
        self._publishers: dict[str, Any] = {}
        # time.time() - time.monotonic(): receive times -> system clock (= ROS time here).
        self.wall_offset_s = time.time() - time.monotonic()
        self.started_s = math.nan

    # --- life cycle ------------------------------------------------------------------------
    def start(self, ready_timeout_s: float = 120.0) -> float:
        """Start the graph and the probe; returns the start-up time [s]."""
        from contiro_ros_common.probe import RosProbe

        started = time.monotonic()
        self.runner.start()
        self.runner.wait_ready(timeout_s=ready_timeout_s)
        self.probe = RosProbe('contiro_safety_probe')
        types = message_types()
        for topic in self.topics:
            self.recordings[topic] = self.probe.record(topic, types[topic], recording_qos(topic))
        self.started_s = time.monotonic()
        return self.started_s - started

    def stop(self) -> dict[str, int]:
        """SIGINT every node (the bridge first); returns the exit codes."""
        if self.probe is not None:
            self.probe.close()
            self.probe = None
        return self.runner.stop()

    def unclean_exits(self, codes: Mapping[str, int]) -> dict[str, int]:
        """Nodes that did not exit 0 on SIGINT (the ones killed on purpose excepted)."""
        return {n: c for n, c in codes.items() if c != 0 and n not in self.runner.killed}

    def logs(self, tail_chars: int = 2500) -> str:
        return '\n'.join(
            f'----- {name} -----\n{process.output()[-tail_chars:]}'
            for name, process in self.runner.processes.items()
        )

    def dump_stacks(self, settle_s: float = 0.5) -> str:
        """Every running node's Python thread stacks, as each wrote them to its log on
        SIGUSR1 (``node_main.enable_stack_dump``): what a node was doing when a test gave up
        on it (a stuck lock shows as a thread waiting in ``acquire``)."""
        from contiro_ros_common.node_main import STACK_DUMP_SIGNAL

        running = {n: p for n, p in self.runner.processes.items() if p.is_running()}
        before = {n: len(p.output()) for n, p in running.items()}
        for process in running.values():
            process.signal(STACK_DUMP_SIGNAL)
        time.sleep(settle_s)
        probe_errors = self.probe.errors if self.probe is not None else []
        return '\n'.join(
            [
                f'----- {name} (pid {process.pid}) -----\n{process.output()[before[name] :]}'
                for name, process in running.items()
            ]
            + [f'----- probe: {len(probe_errors)} spin errors -----', *probe_errors[-5:]]
        )

    # --- time ------------------------------------------------------------------------------
    def now(self) -> float:
        return time.monotonic()

    def wall(self, monotonic_s: float) -> float:
        """A monotonic receive time on the system clock (ROS time of the graph) [s]."""
        return monotonic_s + self.wall_offset_s

    def sleep(self, duration_s: float, check: bool = True) -> None:
        """Sleep while watching that no node died."""
        deadline = time.monotonic() + duration_s
        while (left := deadline - time.monotonic()) > 0:
            if check:
                self.runner.check_alive()
            time.sleep(min(0.1, left))

    # --- recordings ------------------------------------------------------------------------
    def series(self, topic: str, since_s: float = -math.inf) -> tuple[list[Any], list[float]]:
        """Messages on ``topic`` received at or after ``since_s`` (monotonic), with the times."""
        messages, times = self.recordings[topic].snapshot()
        start = first_at_or_after(times, since_s)
        if start is None:
            return [], []
        return messages[start:], times[start:]

    def count(self, topic: str, since_s: float = -math.inf) -> int:
        return len(self.series(topic, since_s)[1])

    def wait_for(
        self,
        topic: str,
        predicate: Callable[[Any], bool] = lambda _m: True,
        since_s: float = -math.inf,
        timeout_s: float = 5.0,
    ) -> tuple[Any, float] | None:
        """The first message on ``topic`` received at or after ``since_s`` that satisfies
        ``predicate``, waiting up to ``timeout_s``; None when none came (a stalled stream is a
        failure for the caller, never a reason to skip)."""
        deadline = time.monotonic() + timeout_s
        checked = 0
        while True:
            messages, times = self.series(topic, since_s)
            for index in range(checked, len(messages)):
                if predicate(messages[index]):
                    return messages[index], times[index]
            checked = len(messages)
            if time.monotonic() >= deadline:
                return None
            self.runner.check_alive()
            time.sleep(0.02)

    def wait_streaming(self, topics: Iterable[str], timeout_s: float = 30.0) -> None:
        """Wait until every topic delivered a message in the last second (AssertionError
        naming the silent ones otherwise)."""
        deadline = time.monotonic() + timeout_s
        while True:
            now = time.monotonic()
            silent = [t for t in topics if self.count(t, now - 1.0) == 0]
            if not silent:
                return
            if now > deadline:
                raise AssertionError(f'no messages for {timeout_s:.0f} s on {silent}')
            self.runner.check_alive()
            time.sleep(0.1)

    def diagnostics(
        self, node: str, since_s: float = -math.inf
    ) -> list[tuple[float, float, int, str]]:
        """``(stamp_s, receive_s, level, message)`` of every /diagnostics status of ``node``."""
        from contiro_ros_common.conversions import stamp_to_s

        name = DIAGNOSTIC_NAMES.get(node, node)
        out = []
        messages, times = self.series('/diagnostics', since_s)
        for array, received in zip(messages, times, strict=True):
            for status in array.status:
                if status.name == name or status.name.lstrip('/') == name.lstrip('/'):
                    level = status.level[0] if isinstance(status.level, bytes) else status.level
                    out.append(
                        (stamp_to_s(array.header.stamp), received, int(level), status.message)
                    )
        return out

    def diagnostic_values(
        self, node: str, key: str, since_s: float = -math.inf
    ) -> list[tuple[float, str]]:
        """``(receive_s, value)`` of one key of ``node``'s /diagnostics status, per report."""
        name = DIAGNOSTIC_NAMES.get(node, node).lstrip('/')
        messages, times = self.series('/diagnostics', since_s)
        return [
            (received, value.value)
            for array, received in zip(messages, times, strict=True)
            for status in array.status
            if status.name.lstrip('/') == name
            for value in status.values
            if value.key == key
        ]

    def debug_fields(
        self, names: Sequence[str], since_s: float = -math.inf
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Receive times and the values of /controller/debug fields (by their layout labels),
        all from one snapshot of the recording (so the arrays have one length)."""
        messages, times = self.series('/controller/debug', since_s)
        if not messages:
            return np.zeros(0), {name: np.zeros(0) for name in names}
        labels = messages[0].layout.dim[0].label.split(',') if messages[0].layout.dim else []
        labels = [label.strip() for label in labels]
        values = {}
        for name in names:
            if name not in labels:
                raise KeyError(f'/controller/debug has no field {name!r} (fields {labels})')
            index = labels.index(name)
            values[name] = np.array(
                [m.data[index] if len(m.data) > index else math.nan for m in messages]
            )
        return np.asarray(times), values

    def debug_field(self, name: str, since_s: float = -math.inf) -> tuple[np.ndarray, np.ndarray]:
        """Receive times and values of one /controller/debug field (by its layout label)."""
        times, values = self.debug_fields([name], since_s)
        return times, values[name]

    def tracking_error(self, since_s: float = -math.inf) -> tuple[np.ndarray, np.ndarray]:
        """Receive times and the controller's tracking error norm [rad] (/controller/debug
        error_x/y); NaN where the law did not run (hold, stop, estop)."""
        times, v = self.debug_fields(['error_x_rad', 'error_y_rad', 'mode'], since_s)
        error = np.hypot(v['error_x_rad'], v['error_y_rad'])
        error[v['mode'] != 1.0] = math.nan
        return times, error

    # --- faults ----------------------------------------------------------------------------
    def _publisher(self, topic: str, message_type: Any, qos: Any = None) -> Any:
        if topic not in self._publishers:
            self._publishers[topic] = self.probe.publisher(topic, message_type, qos)
        return self._publishers[topic]

    def fault(self, command: str, ack_timeout_s: float = 2.0) -> tuple[float, str]:
        """Send ``command`` on /mock/fault; returns ``(t_s, source)``: the system time the fault
        took effect (the stamp of its /mock/fault_events message) or, when the mock reports no
        event within ``ack_timeout_s``, the time it was sent (an earlier time: figures measured
        from it are upper bounds)."""
        from rclpy.qos import QoSProfile
        from std_msgs.msg import String

        from contiro_ros_common.conversions import stamp_to_s

        publisher = self._publisher('/mock/fault', String, QoSProfile(depth=10))
        deadline = time.monotonic() + 5.0
        while publisher.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.02)
        sent = time.monotonic()
        publisher.publish(String(data=command))
        reported = self.probe.publisher_count('/mock/fault_events') > 0
        event = (
            None
            if not reported
            else self.wait_for(
                '/mock/fault_events',
                lambda m: bool(m.status) and m.status[0].message.strip() == command.strip(),
                since_s=sent,
                timeout_s=ack_timeout_s,
            )
        )
        if event is None:
            self.echo(f'[safety] no /mock/fault_events for {command!r}: timing from its send time')
            return self.wall(sent), 'sent'
        return stamp_to_s(event[0].header.stamp), 'event'

    def estop(self, engaged: bool) -> float:
        """Publish /estop (latched); returns the system time it was sent."""
        from std_msgs.msg import Bool

        from contiro_ros_common.qos import LATCHED_QOS

        publisher = self._publisher('/estop', Bool, LATCHED_QOS)
        deadline = time.monotonic() + 5.0
        while publisher.get_subscription_count() < 2 and time.monotonic() < deadline:
            time.sleep(0.02)  # the bridge and the controller
        sent = time.time()
        publisher.publish(Bool(data=engaged))
        return sent

    def call(self, service: str, service_type: Any, request: Any, timeout_s: float = 5.0) -> Any:
        """Call a service of the graph; AssertionError when it is not there or does not answer."""
        client = self.probe.node.create_client(service_type, service)
        try:
            if not client.wait_for_service(timeout_sec=timeout_s):
                raise AssertionError(f'service {service} not available')
            future = client.call_async(request)
            deadline = time.monotonic() + timeout_s
            while not future.done():
                if time.monotonic() > deadline:
                    raise AssertionError(f'service {service} did not answer in {timeout_s} s')
                time.sleep(0.01)
            return future.result()
        finally:
            self.probe.node.destroy_client(client)

    def enable_torque(self, on: bool = True) -> Any:
        from std_srvs.srv import SetBool

        return self.call('/dynamixel_bridge/enable_torque', SetBool, SetBool.Request(data=on))

    def reset_fault(self) -> Any:
        from std_srvs.srv import Trigger

        return self.call('/dynamixel_bridge/reset_fault', Trigger, Trigger.Request())

    def freeze(self, name: str) -> float:
        """SIGSTOP one node until :meth:`thaw`; returns the monotonic time it was stopped."""
        self.runner.processes[name].signal(signal.SIGSTOP)
        return time.monotonic()

    def thaw(self, name: str) -> float:
        self.runner.processes[name].signal(signal.SIGCONT)
        return time.monotonic()

    def rss(self) -> dict[str, int]:
        """Resident memory of every running node [bytes]."""
        return {
            name: rss_bytes(p.pid) for name, p in self.runner.processes.items() if p.is_running()
        }

    # --- servo torque (mock ground truth) --------------------------------------------------
    def torque_states(
        self, since_s: float = -math.inf
    ) -> list[tuple[float, float, list[float], list[float]]]:
        """``(stamp_s, receive_s, torque_enable[4], error_bits[4])`` per message of
        /mock/servo_torque_enable."""
        from contiro_ros_common.conversions import stamp_to_s

        messages, times = self.series('/mock/servo_torque_enable', since_s)
        return [
            (stamp_to_s(m.header.stamp), t, list(m.position), list(m.effort))
            for m, t in zip(messages, times, strict=True)
        ]

    def wait_torque(
        self,
        enabled: bool,
        since_s: float,
        timeout_s: float,
        stamped_after_s: float = -math.inf,
    ) -> tuple[float, float] | None:
        """First ``(stamp_s, receive_s)`` received at or after ``since_s`` where every servo's
        Torque Enable is ``enabled`` (all on / all off) and the state is stamped (changed) at
        or after ``stamped_after_s`` (system time; default: any stamp, so a state that has not
        changed for a while counts); None when it did not happen in time."""
        from contiro_ros_common.conversions import stamp_to_s

        want = 1.0 if enabled else 0.0
        found = self.wait_for(
            '/mock/servo_torque_enable',
            lambda m: (
                len(m.position) >= 4
                and all(v == want for v in m.position)
                and stamp_to_s(m.header.stamp) >= stamped_after_s
            ),
            since_s=since_s,
            timeout_s=timeout_s,
        )
        if found is None:
            return None
        return stamp_to_s(found[0].header.stamp), found[1]

    # --- shared checks ---------------------------------------------------------------------
    def violations(self, since_s: float = -math.inf) -> list[Violation]:
        """Everything that breaks the invariants of every case, since ``since_s``."""
        from contiro_model.rig import load_rig

        found: list[Violation] = []
        try:
            self.runner.check_alive()
        except Exception as died:  # NodeDied
            found.append(Violation('crash', str(died)))
        for topic in FINITE_TOPICS:
            if topic not in self.recordings:
                continue
            messages, _ = self.series(topic, since_s)
            bad = [
                m for m in messages if not all(math.isfinite(v) for v in message_floats(topic, m))
            ]
            if bad:
                found.append(Violation('non-finite', f'{len(bad)} messages on {topic}: {bad[0]}'))
        commands, command_times = (
            self.series('/servo/command', since_s)
            if '/servo/command' in self.recordings
            else ([], [])
        )
        worst = max((abs(v) for m in commands for v in m.position), default=0.0)
        if not worst < SERVO_ANGLE_LIMIT_RAD:
            outside = [
                (t, list(m.position))
                for m, t in zip(commands, command_times, strict=True)
                if not all(abs(v) < SERVO_ANGLE_LIMIT_RAD for v in m.position)
            ]
            first_t, first = outside[0]
            found.append(
                Violation(
                    'limits',
                    f'/servo/command angle {worst:.3f} rad (|angle| < pi accepted): '
                    f'{len(outside)} commands from {first_t - since_s:+.2f} s to '
                    f'{outside[-1][0] - since_s:+.2f} s, first {[round(v, 3) for v in first]}',
                )
            )
        torque_limit = load_rig().servo_torque_limit_nm
        worst_effort = max((abs(v) for m in commands for v in m.effort), default=0.0)
        if worst_effort > torque_limit:
            found.append(Violation('limits', f'/servo/command effort {worst_effort:.2f} N m'))
        bending = self.max_bending_rad(since_s)
        limit = load_rig().max_bending_rad + BENDING_MARGIN_RAD
        if bending > limit:
            found.append(Violation('limits', f'true bending {bending:.3f} rad > {limit:.3f}'))
        contact_messages, contact_times = self.series('/mock/contact', since_s)
        touching = [t for m, t in zip(contact_messages, contact_times, strict=True) if m.data]
        clearance = self.min_clearance_m(since_s)
        if touching or not clearance > 0.0:
            when = (
                f' from {touching[0] - since_s:+.2f} s to {touching[-1] - since_s:+.2f} s'
                if touching
                else ''
            )
            found.append(
                Violation(
                    'contact',
                    f'{len(touching)} contact samples{when}, min clearance '
                    f'{1e3 * clearance:.1f} mm',
                )
            )
        return found

    def max_bending_rad(self, since_s: float = -math.inf) -> float:
        states, _ = self.series('/mock/arm_state', since_s)
        return max((math.hypot(m.position[0], m.position[1]) for m in states), default=0.0)

    def min_clearance_m(self, since_s: float = -math.inf) -> float:
        values = [m.data for m in self.series('/mock/min_clearance', since_s)[0]]
        return min(values) if values else math.nan

    def assert_invariants(
        self, since_s: float = -math.inf, what: str = '', events: Mapping[str, float] | None = None
    ) -> None:
        """Assert :meth:`violations` is empty since ``since_s``; ``events`` (name -> monotonic
        time) are named in the message, relative to ``since_s``, to place what went wrong."""
        problems = self.violations(since_s)
        self.echo(
            f'[safety] {what}: min clearance {1e3 * self.min_clearance_m(since_s):.1f} mm, '
            f'max true bending {self.max_bending_rad(since_s):.3f} rad'
        )
        timeline = ', '.join(f'{name} {t - since_s:+.2f} s' for name, t in (events or {}).items())
        assert not problems, (
            f'{what}: '
            + '; '.join(f'{p.what}: {p.detail}' for p in problems)
            + (f' (events: {timeline})' if timeline else '')
        )


# --- the flooder -----------------------------------------------------------------------------


class Flooder:
    """Processes that republish every input topic at ``rate_factor`` x its live rate.

    Content: copies of the newest LIVE message of each stream (per obstacle for the obstacle
    topics), header stamps unchanged. Each live message is published ``rate_factor - 1`` more
    times, spread evenly over the interval it took the stream to deliver it, and then no more:
    the flood carries no invented data (the arm's state, the plan and the commands stay true),
    it never keeps a dead stream alive (a killed controller's last command is not repeated past
    one period), and a node judging age by the stamp sees the copies as old as the original.
    The topics are shared out over ``processes`` processes (one Python thread publishes a few
    thousand messages a second at most).
    """

    def __init__(
        self,
        env: Mapping[str, str],
        duration_s: float,
        rate_factor: int = 10,
        topics: Sequence[str] = FLOOD_TOPICS,
        log_dir: Path | None = None,
        processes: int = 2,
    ) -> None:
        self.processes: list[subprocess.Popen[bytes]] = []
        self._logs: list[Any] = []
        for index in range(processes):
            share = list(topics[index::processes])
            if not share:
                continue
            command = [
                sys.executable,
                '-m',
                'contiro_bringup.faults',
                'flood',
                '--duration',
                str(duration_s),
                '--copies',
                str(rate_factor - 1),
                *share,
            ]
            log: Any = subprocess.DEVNULL
            if log_dir is not None:
                log = open(Path(log_dir) / f'flooder{index}.log', 'wb')  # noqa: SIM115
                self._logs.append(log)
            self.processes.append(
                subprocess.Popen(
                    command,
                    env=dict(env),
                    stdout=subprocess.PIPE,
                    stderr=log,
                    start_new_session=True,
                )
            )

    def running(self) -> bool:
        return any(p.poll() is None for p in self.processes)

    def result(self, timeout_s: float) -> dict[str, Any]:
        """Wait for the flood to end; the merged report (per topic: live and sent counts)."""
        merged: dict[str, Any] = {'topics': {}, 'duration_s': 0.0}
        deadline = time.monotonic() + timeout_s
        try:
            for process in self.processes:
                try:
                    out, _ = process.communicate(timeout=max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    os.killpg(process.pid, signal.SIGKILL)
                    process.wait()
                    raise
                if process.returncode != 0:
                    raise RuntimeError(f'flooder exited {process.returncode}')
                lines = [line for line in out.decode().splitlines() if line.startswith('{')]
                report = json.loads(lines[-1])
                merged['topics'].update(report['topics'])
                merged['duration_s'] = max(merged['duration_s'], report['duration_s'])
        finally:
            for log in self._logs:
                log.close()
        return merged


def _frame_key(message: Any) -> str:
    child = getattr(message, 'child_frame_id', '')
    if child:
        return str(child)
    header = getattr(message, 'header', None)
    return str(header.frame_id) if header is not None else ''


def flood(topics: Sequence[str], duration_s: float, copies: int) -> dict[str, Any]:
    """Run the flood in this process (the ``flood`` command); returns the per-topic report."""
    from collections import deque

    import rclpy
    from rclpy.serialization import deserialize_message

    from contiro_ros_common.node_main import make_executor, spin_until_shutdown
    from contiro_ros_common.qos import qos_for_topic

    types = message_types()
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('contiro_flooder', context=context)
    lock = threading.Lock()
    # (topic, frame) -> [message, copies left, next due (monotonic), spacing]
    pending: dict[tuple[str, str], list[Any]] = {}
    last_live: dict[tuple[str, str], float] = {}
    live = dict.fromkeys(topics, 0)
    sent = dict.fromkeys(topics, 0)
    publishers = {}
    stop = threading.Event()
    flooding = threading.Event()

    # Messages are taken and sent serialized (raw): a copy costs no (de)serialization, so one
    # process keeps up with thousands of copies a second. Our own copies come back to our
    # subscriptions byte for byte: a message equal to a recent one is not live.
    recent: dict[str, deque[bytes]] = {t: deque(maxlen=16) for t in topics}
    keyed = {'/obstacles/odom', '/camera/obstacles'}  # one stream per obstacle

    def subscribe(topic: str) -> None:
        def on_message(raw: bytes) -> None:
            now = time.monotonic()
            with lock:
                if raw in recent[topic]:
                    return
                recent[topic].append(raw)
                if flooding.is_set():
                    live[topic] += 1
            frame = _frame_key(deserialize_message(raw, types[topic])) if topic in keyed else ''
            key = (topic, frame)
            with lock:
                previous = last_live.get(key)
                last_live[key] = now
                interval = min(max(now - previous, 1e-3), 1.0) if previous is not None else 0.01
                # Copies a starved flooder has not sent yet are not dropped: they go out as
                # copies of the newer message (at most one interval's worth is carried over).
                left = min(pending[key][1], copies) if key in pending else 0
                spacing = interval / (copies + left + 1)
                pending[key] = [raw, copies + left, now + spacing, spacing]

        node.create_subscription(types[topic], topic, on_message, qos_for_topic(topic), raw=True)
        publishers[topic] = node.create_publisher(types[topic], topic, qos_for_topic(topic))

    for topic in topics:
        subscribe(topic)
    executor = make_executor(context=context)
    executor.add_node(node)

    def spin() -> None:
        try:
            spin_until_shutdown(executor, context, wake_s=0.05)
        except Exception:  # the context was shut down under us: the flood is over
            pass

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    time.sleep(1.0)  # discovery, and one interval per stream measured before the flood
    flooding.set()
    started = time.monotonic()
    end = started + duration_s
    while (now := time.monotonic()) < end and not stop.is_set():
        due = []
        next_due = now + 0.002
        with lock:
            for key, entry in pending.items():
                if entry[1] > 0 and entry[2] <= now:
                    due.append((key[0], entry[0]))
                    entry[1] -= 1
                    entry[2] += entry[3]
                if entry[1] > 0:
                    next_due = min(next_due, entry[2])
        for topic, message in due:
            publishers[topic].publish(message)
            sent[topic] += 1
        pause = next_due - time.monotonic()
        if pause > 0:
            time.sleep(pause)
    elapsed = time.monotonic() - started
    flooding.clear()
    rclpy.try_shutdown(context=context)
    spinner.join(timeout=2.0)
    executor.shutdown(timeout_sec=1.0)
    node.destroy_node()
    return {
        'duration_s': elapsed,
        'copies': copies,
        'topics': {t: {'live': live[t], 'sent': sent[t]} for t in topics},
    }


def control_run(duration_s: float, work_dir: Path | None = None) -> int:
    """The graph the safety suite runs, for ``duration_s`` with no fault: prints the minimum
    clearance, contacts and exit codes; 0 when every invariant held and every node exited 0."""
    import tempfile

    directory = work_dir or Path(tempfile.mkdtemp(prefix='contiro-control-'))
    session = GraphSession(directory, overrides=MOVING_O_PATH, echo=print)
    problems: list[Violation] = []
    try:
        session.start()
        since = session.now()
        session.sleep(duration_s)
        problems = session.violations(since)
        contacts = sum(1 for m in session.series('/mock/contact', since)[0] if m.data)
        print(
            f'[contiro] control run {duration_s:.0f} s: min clearance '
            f'{1e3 * session.min_clearance_m(since):.1f} mm, {contacts} contact samples, max '
            f'true bending {session.max_bending_rad(since):.3f} rad',
            flush=True,
        )
    finally:
        codes = session.stop()
    print(f'[contiro] exit codes {codes}; logs in {directory / "logs"}')
    for problem in problems:
        print(f'[contiro] {problem.what}: {problem.detail}')
    return 0 if not problems and not session.unclean_exits(codes) else 1


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='python -m contiro_bringup.faults')
    commands = parser.add_subparsers(dest='command', required=True)
    flood_parser = commands.add_parser('flood', help='republish input topics, N copies each')
    flood_parser.add_argument('--duration', type=float, default=10.0, help='flood length [s]')
    flood_parser.add_argument('--copies', type=int, default=9, help='copies per live message')
    flood_parser.add_argument('topics', nargs='*', default=list(FLOOD_TOPICS))
    control_parser = commands.add_parser(
        'control', help='the sim graph on the repeated O path with no fault: the invariants'
    )
    control_parser.add_argument('--duration', type=float, default=60.0, help='run length [s]')
    control_parser.add_argument('--work-dir', type=Path, default=None, help='ports and logs')
    args = parser.parse_args(argv)
    if args.command == 'control':
        return control_run(args.duration, args.work_dir)
    if args.duration <= 0 or args.copies < 1:
        parser.error('--duration must be > 0 and --copies >= 1')
    unknown = sorted(set(args.topics) - set(message_types()))
    if unknown:
        parser.error(f'unknown topic(s) {unknown}')
    report = flood(args.topics, args.duration, args.copies)
    print(json.dumps(report), flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
