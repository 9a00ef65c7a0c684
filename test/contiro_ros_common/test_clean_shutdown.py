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
"""

from __future__ import annotations

import signal
from collections.abc import Iterator

import pytest

from contiro_bringup.launcher import GraphRunner, load_graph
from contiro_ros_common.process import config_dir, wait_until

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
