"""Every node of the sim graph stops on SIGINT with exit code 0 and without an exception.

The whole ``sim`` graph (mock rig on ptys, the three drivers, the bridge, observer, replanner,
controller) is started once for this module, and runs until the loop is closed (servo commands
flow). Then each test sends SIGINT to one node while the rest keep running (so its timers,
subscriptions and device threads are all live when the signal arrives), waits for it to exit
and checks its exit code and its whole output for 'Traceback', 'Exception' and '[FATAL]' (the
EventsExecutor logs ``[FATAL] Exception in 'timers' callback`` when a callback raises, e.g.
a publish on a context that rclpy's signal handler has already shut down). The nodes are
stopped in the order of the graph runner's stop (consumers before producers, the mock last),
so that every node still gets its inputs when it is stopped.

Without the graph: a node whose middleware teardown hangs (as Fast DDS once did for the
controller on a loaded CI machine: SIGINT and SIGTERM had no effect, the stop needed SIGKILL)
still does its safe stop first and then exits within ``TEARDOWN_BOUND_S``, with the stack of
the hang in its log.
"""

from __future__ import annotations

import signal
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from contiro_bringup.launcher import GraphRunner, load_graph
from contiro_ros_common.node_main import EXECUTOR_ENV, TEARDOWN_BOUND_S
from contiro_ros_common.process import NodeProcess, config_dir, wait_until

pytestmark = [pytest.mark.ros, pytest.mark.slow]

GRAPH = load_graph('sim')
# Consumers first, so that each node is stopped while its inputs still arrive; the mock last.
STOP_ORDER = (
    'controller',
    'replanner',
    'observer',
    'encoder',
    'hcsr04',
    'gy95t',
    'dynamixel_bridge',
    'mock_hardware',
)
FORBIDDEN = ('Traceback', 'Exception', '[FATAL]')
SIGINT_EXIT_TIMEOUT_S = 15.0


def test_the_stop_order_covers_every_node_of_the_graph() -> None:
    assert sorted(STOP_ORDER) == sorted(spec.name for spec in GRAPH.nodes)


@pytest.fixture(scope='module')
def graph(tmp_path_factory: pytest.TempPathFactory) -> Iterator[GraphRunner]:
    from sensor_msgs.msg import JointState

    from contiro_ros_common.probe import RosProbe

    root = tmp_path_factory.mktemp('clean_shutdown')
    devices = root / 'dev'
    ports = {
        'dynamixel_bridge': 'dynamixel',
        'gy95t': 'gy95t',
        'hcsr04': 'sonar',
        'encoder': 'encoders',
    }
    overrides: dict[str, dict[str, object]] = {
        'mock_hardware': {'device_dir': str(devices)},
        **{name: {'port': str(devices / link)} for name, link in ports.items()},
    }
    runner = GraphRunner(
        GRAPH,
        root / 'logs',
        extra_env={'CONTIRO_CONFIG_DIR': str(config_dir())},
        overrides=overrides,
    )
    runner.start()
    probe = RosProbe('clean_shutdown_probe')
    try:
        runner.wait_ready(timeout_s=120.0)
        commands = probe.record('/servo/command', JointState)
        # The loop is closed: the controller's timer publishes, the bridge writes.
        assert wait_until(lambda: commands.count() >= 50, timeout_s=60.0), _outputs(runner)
        yield runner
    finally:
        probe.close()
        runner.stop()


def _outputs(runner: GraphRunner) -> str:
    return '\n'.join(
        f'----- {name} -----\n{process.output()[-3000:]}'
        for name, process in runner.processes.items()
    )


@pytest.mark.parametrize('name', STOP_ORDER)
def test_sigint_stops_the_node_cleanly(graph: GraphRunner, name: str) -> None:
    process = graph.processes[name]
    assert process.is_running(), f'{name} died before its SIGINT:\n{process.output()[-4000:]}'
    process.signal(signal.SIGINT)
    code = process.wait(SIGINT_EXIT_TIMEOUT_S)
    output = process.output()
    process.stop()  # escalates (SIGTERM, SIGKILL) if SIGINT did not end it; closes the log
    assert code == 0, f'{name}: exit {code} after SIGINT\n{output[-4000:]}'
    found = [word for word in FORBIDDEN if word in output]
    assert not found, f'{name} printed {found} around its SIGINT:\n{output[-6000:]}'


# A node whose teardown never returns where argv[1] says: in its own destroy_node, or in the
# executor's shutdown (the classic executor's, patched: the C++ EventsExecutor cannot be).
HANGING_NODE = """
import sys
import threading

from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import String

from contiro_ros_common.node_main import run_node
from contiro_ros_common.qos import COMMAND_QOS


def hang(*_args, **_kwargs):
    print('teardown hangs', flush=True)
    threading.Event().wait()


class Hangs(Node):
    def __init__(self):
        super().__init__('teardown_hangs')
        self.publisher = self.create_publisher(String, '/smoke/hangs', COMMAND_QOS)
        self.create_timer(0.01, lambda: self.publisher.publish(String(data='x')))

    def shutdown(self):
        print('safe stop done', flush=True)

    def destroy_node(self):
        if sys.argv[1] == 'destroy_node':
            hang()
        super().destroy_node()


if sys.argv[1] == 'executor_shutdown':
    SingleThreadedExecutor.shutdown = hang
sys.exit(run_node(Hangs, sys.argv[2:]))
"""
# The watchdog acts TEARDOWN_BOUND_S after the safe stop; the rest is the exit on a loaded
# machine (0.15-0.51 s measured for a whole node exit) and this process's polling.
EXIT_MARGIN_S = 3.0


@pytest.mark.parametrize(
    ('hang_in', 'executor'), [('destroy_node', 'events'), ('executor_shutdown', 'classic')]
)
def test_a_hanging_teardown_ends_within_its_bound_after_the_safe_stop(
    launcher: Any, probe: Any, tmp_path: Path, hang_in: str, executor: str
) -> None:
    from std_msgs.msg import String

    recording = probe.record('/smoke/hangs', String)
    env = dict(launcher.env, **{EXECUTOR_ENV: executor})
    node = NodeProcess('hangs', [sys.executable, '-c', HANGING_NODE, hang_in], env, tmp_path)
    launcher.processes.append(node)
    assert wait_until(lambda: recording.count() >= 20, timeout_s=30.0), node.output()
    node.signal(signal.SIGINT)
    sent = time.monotonic()
    code = node.wait(TEARDOWN_BOUND_S + EXIT_MARGIN_S)
    took_s = time.monotonic() - sent
    output = node.output()
    print(f'[shutdown] teardown hanging in {hang_in}: exit {code} after {took_s:.2f} s')
    assert code == 1, f'exit {code} {took_s:.1f} s after SIGINT (watchdog: 1)\n{output[-4000:]}'
    assert took_s >= TEARDOWN_BOUND_S, f'exited after {took_s:.2f} s, before the bound'
    assert output.index('safe stop done') < output.index('teardown hangs'), output[-4000:]
    # faulthandler's dump: the main thread's stack names the call that hung
    assert 'Timeout' in output and 'in hang' in output, output[-4000:]
