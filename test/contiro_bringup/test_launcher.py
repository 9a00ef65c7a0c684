"""contiro up: graph files are checked, nodes start as processes, readiness by topics, a dying
node is named, the stop is clean; graph.launch.py builds the same nodes for ros2 launch."""

from __future__ import annotations

import importlib.util
import os
import sys
import time
import types
from dataclasses import replace
from pathlib import Path

import pytest
import yaml

from contiro_bringup.launcher import GraphRunner, NodeDied, launch_arguments, load_graph, run_graph

REPO = Path(__file__).resolve().parents[2]


def write_graph(tmp_path: Path, nodes: list[dict]) -> Path:
    path = tmp_path / 'graph.yaml'
    path.write_text(yaml.safe_dump({'name': 'test', 'nodes': nodes}))
    return path


MOCK = {
    'name': 'mock_hardware',
    'package': 'contiro_mock_hardware',
    'executable': 'mock_hardware_node',
    'params': ['rig.yaml', 'mock_hardware.yaml'],
    'parameters': {'interface': 'topics'},
    'ready': ['/mock/tip_pose'],
}


@pytest.mark.parametrize('name', ['sim', 'sim_topics', 'real_rig', 'sim_split', 'real_rig_split'])
def test_shipped_graphs_load(name: str) -> None:
    graph = load_graph(name)
    assert graph.nodes
    names = [n.name for n in graph.nodes]
    assert len(names) == len(set(names))
    assert {'observer', 'replanner', 'controller'} <= set(names)
    if name != 'sim_topics':
        assert graph.node('dynamixel_bridge').safe_stop
    # on the rig the launcher drives the hardware nodes' lifecycle
    managed = {s.name for s in graph.nodes if s.managed}
    hardware = {'dynamixel_bridge', 'gy95t', 'hcsr04', 'encoder'}
    assert managed == (hardware if name.startswith('real_rig') else set()), name


@pytest.mark.parametrize(
    ('node', 'words'),
    [
        ({'name': 'x', 'package': 'p'}, '"executable" is required'),
        ({'name': 'x', 'package': 'p', 'executable': 'e', 'params': ['nope.yaml']}, 'nope.yaml'),
        ({'name': 'x', 'package': 'p', 'executable': 'e', 'colour': 'red'}, 'unknown key'),
        ({'name': 'x', 'package': 'p', 'executable': 'e', 'nice': -5}, '"nice"'),
        ({'name': 'x', 'package': 'p', 'executable': 'e', 'nice': 20}, '"nice"'),
        ({'name': 'x', 'package': 'p', 'executable': 'e', 'nice': 'low'}, '"nice"'),
        ({'name': 'x', 'package': 'p', 'executable': 'e', 'rt_priority': 100}, '"rt_priority"'),
        ({'name': 'x', 'package': 'p', 'executable': 'e', 'rt_priority': 5, 'nice': 5}, 'not both'),
        ({'name': 'x', 'package': 'p', 'executable': 'e', 'lifecycle': 'manual'}, '"lifecycle"'),
    ],
)
def test_bad_graphs_are_refused_with_the_reason(tmp_path: Path, node: dict, words: str) -> None:
    with pytest.raises(ValueError, match=words):
        load_graph(write_graph(tmp_path, [node]))


def test_a_niced_node_runs_under_nice_in_both_launchers(tmp_path: Path) -> None:
    graph = load_graph(write_graph(tmp_path, [dict(MOCK, nice=7), dict(MOCK, name='other')]))
    niced, plain = graph.nodes
    assert niced.prefixed(['exe', '--ros-args']) == ['nice', '-n', '7', 'exe', '--ros-args']
    assert plain.prefixed(['exe']) == ['exe']
    assert launch_arguments(niced, REPO / 'config')['prefix'] == 'nice -n 7'
    assert 'prefix' not in launch_arguments(plain, REPO / 'config')


def test_a_realtime_node_runs_under_chrt_only_where_permitted(tmp_path: Path) -> None:
    (spec,) = load_graph(write_graph(tmp_path, [dict(MOCK, rt_priority=30)])).nodes
    assert spec.prefixed(['exe'], realtime_allowed=True) == ['chrt', '-f', '30', 'exe']
    assert spec.prefixed(['exe'], realtime_allowed=False) == ['exe']
    assert launch_arguments(spec, REPO / 'config', realtime_allowed=True)['prefix'] == 'chrt -f 30'
    assert 'prefix' not in launch_arguments(spec, REPO / 'config', realtime_allowed=False)


def test_sim_rt_is_sim_with_priorities() -> None:
    """The real-time variant cannot drift from the sim graph: only the priorities differ."""
    sim, sim_rt = load_graph('sim'), load_graph('sim_rt')
    assert [s.name for s in sim.nodes] == [s.name for s in sim_rt.nodes]
    for plain, realtime in zip(sim.nodes, sim_rt.nodes, strict=True):
        assert replace(realtime, rt_priority=0) == plain
    ranks = {s.name: s.rt_priority for s in sim_rt.nodes if s.rt_priority}
    assert sorted(ranks, key=ranks.__getitem__, reverse=True) == [
        'mock_hardware',
        'controller',
        'observer',
        'encoder',
        'dynamixel_bridge',
    ]


@pytest.mark.parametrize(
    ('whole', 'split_name'), [('sim', 'sim_split'), ('real_rig', 'real_rig_split')]
)
def test_split_graphs_are_their_graph_on_two_hosts(whole: str, split_name: str) -> None:
    """A split graph cannot drift from its one-host graph: the same nodes, settings and start
    order on each host; the 100 Hz path and everything on the rig's ports on the rig."""
    sim, split = load_graph(whole), load_graph(split_name)
    assert split.hosts == ('rig', 'workstation')
    by_name = {s.name: s for s in sim.nodes}
    assert sorted(by_name) == sorted(s.name for s in split.nodes)
    for spec in split.nodes:
        assert replace(spec, host='') == by_name[spec.name], spec.name
    rig = [s.name for s in split.for_host('rig').nodes]
    assert rig == [n for n in by_name if n != 'replanner']
    assert [s.name for s in split.for_host('workstation').nodes] == ['replanner']
    assert split.for_host('rig').name == f'{split.name}@rig'


def test_hosts_of_a_split_graph_are_all_or_none(tmp_path: Path) -> None:
    both = [dict(MOCK, host='rig'), dict(MOCK, name='other', host='desk')]
    graph = load_graph(write_graph(tmp_path, both))
    assert graph.hosts == ('rig', 'desk')
    assert [s.name for s in graph.for_host('desk').nodes] == ['other']
    with pytest.raises(ValueError, match="no host 'lab'"):
        graph.for_host('lab')
    with pytest.raises(ValueError, match='names no hosts'):
        load_graph(write_graph(tmp_path, [MOCK])).for_host('rig')
    with pytest.raises(ValueError, match=r"not for \['other'\]"):
        load_graph(write_graph(tmp_path, [dict(MOCK, host='rig'), dict(MOCK, name='other')]))
    with pytest.raises(ValueError, match='"host" must be a name'):
        load_graph(write_graph(tmp_path, [dict(MOCK, host='rig 2')]))


def test_up_set_overrides_parse_values_as_yaml() -> None:
    from contiro_bringup.cli import parse_overrides

    nodes = ['replanner', 'controller']
    assert parse_overrides(
        ['replanner.task.kind=v', 'controller.rate_hz=50.0', 'controller.use_imu=false'], nodes
    ) == {'replanner': {'task.kind': 'v'}, 'controller': {'rate_hz': 50.0, 'use_imu': False}}
    for bad, words in (
        ('controller', 'NODE.PARAM=VALUE'),
        ('controller=1', 'NODE.PARAM=VALUE'),
        ('planner.x=1', "no node 'planner'"),
        ('controller.x=[1,', 'controller.x'),
    ):
        with pytest.raises(ValueError, match=words):
            parse_overrides([bad], nodes)


def test_up_host_needs_a_chosen_domain(monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    """Each host would otherwise reserve a free domain of its own and never meet the other."""
    from contiro_bringup import cli

    monkeypatch.delenv('ROS_DOMAIN_ID', raising=False)
    with pytest.raises(SystemExit) as stopped:
        cli.main(['up', 'sim_split', '--host', 'rig'])
    assert stopped.value.code == 2
    assert 'ROS_DOMAIN_ID' in capsys.readouterr().err


def test_the_replanner_is_the_niced_node_of_the_shipped_graphs() -> None:
    for name in ('sim', 'sim_rt', 'sim_topics', 'real_rig', 'sim_split', 'real_rig_split'):
        graph = load_graph(name)
        assert {s.name: s.nice for s in graph.nodes if s.nice} == {'replanner': 10}, name


@pytest.mark.ros
def test_runner_starts_waits_and_stops_cleanly(tmp_path: Path) -> None:
    graph = load_graph(write_graph(tmp_path, [dict(MOCK, nice=3)]))
    runner = GraphRunner(graph, tmp_path / 'logs')
    try:
        runner.start()
        assert runner.wait_ready(timeout_s=60.0) < 60.0
        runner.check_alive()
        # nice execs the node: same pid, and the node runs at the graph's niceness
        pid = runner.processes['mock_hardware'].pid
        assert os.getpriority(os.PRIO_PROCESS, pid) - os.getpriority(os.PRIO_PROCESS, 0) == 3
    finally:
        codes = runner.stop()
    assert codes == {'mock_hardware': 0}, runner.processes['mock_hardware'].output()
    assert not runner.processes['mock_hardware'].is_running()


@pytest.mark.ros
def test_a_realtime_node_gets_sched_fifo_or_a_warning(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from contiro_bringup.launcher import realtime_scheduling_allowed

    graph = load_graph(write_graph(tmp_path, [dict(MOCK, rt_priority=5)]))
    runner = GraphRunner(graph, tmp_path / 'logs')
    try:
        runner.start()
        runner.wait_ready(timeout_s=60.0)
        policy = os.sched_getscheduler(runner.processes['mock_hardware'].pid)
    finally:
        codes = runner.stop()
    assert codes == {'mock_hardware': 0}
    if realtime_scheduling_allowed(5):
        assert policy == os.SCHED_FIFO
    else:
        assert policy == os.SCHED_OTHER
        assert 'rt_priority ignored' in capsys.readouterr().err


@pytest.mark.ros
def test_a_node_that_dies_is_named(tmp_path: Path) -> None:
    broken = dict(MOCK, name='mock_hardware', parameters={'interface': 'carrier-pigeon'})
    graph = load_graph(write_graph(tmp_path, [broken]))
    runner = GraphRunner(graph, tmp_path / 'logs')
    runner.start()
    try:
        with pytest.raises(NodeDied) as died:
            runner.wait_ready(timeout_s=60.0)
    finally:
        runner.stop()
    assert died.value.name == 'mock_hardware'
    assert died.value.code == 2  # start-up refused
    assert 'interface' in died.value.tail


@pytest.mark.ros
def test_managed_nodes_are_brought_up_and_the_bridge_deactivated_first(tmp_path: Path) -> None:
    """The mock with the bridge and an encoder driver as managed nodes: the launcher starts them
    unconfigured, configures and activates them, the bridge drives the servos; on stop it
    deactivates the bridge (torque off) while every process still runs, then stops them."""
    from lifecycle_msgs.msg import TransitionEvent
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool

    from contiro_ros_common.lifecycle import get_state
    from contiro_ros_common.probe import RosProbe
    from contiro_ros_common.process import wait_until

    dev = tmp_path / 'dev'
    bridge = {
        'name': 'dynamixel_bridge',
        'package': 'contiro_drivers',
        'executable': 'dynamixel_bridge',
        'params': ['rig.yaml', 'dynamixel_bridge.yaml'],
        'parameters': {'port': str(dev / 'dynamixel')},
        'ready': ['/servo/joint_states'],
        'safe_stop': True,
        'lifecycle': 'managed',
    }
    encoder = {
        'name': 'encoder',
        'package': 'contiro_drivers',
        'executable': 'encoder_node',
        'params': ['rig.yaml', 'encoder.yaml'],
        'parameters': {'port': str(dev / 'encoders')},
        'ready': ['/encoders/joint_states'],
        'lifecycle': 'managed',
    }
    mock = dict(MOCK, parameters={'interface': 'serial', 'device_dir': str(dev)})
    graph = load_graph(write_graph(tmp_path, [mock, bridge, encoder]))
    assert [s.name for s in graph.nodes if s.managed] == ['dynamixel_bridge', 'encoder']
    runner = GraphRunner(graph, tmp_path / 'logs')
    probe = None
    try:
        runner.start()
        runner.wait_ready(timeout_s=90.0)
        probe = RosProbe('managed_graph_probe')
        assert get_state(probe.node, 'dynamixel_bridge') == 'active'
        assert get_state(probe.node, 'encoder') == 'active'
        transitions = probe.record('/dynamixel_bridge/transition_event', TransitionEvent)
        output = probe.record('/servo/output_active', Bool)
        commands = probe.publisher('/servo/command', JointState)
        names = ['servo_0', 'servo_1', 'servo_2', 'servo_3']

        def driven() -> bool:
            commands.publish(JointState(name=names, position=[0.0] * 4))  # hold straight
            last = output.last()
            return last is not None and bool(last.data)

        assert wait_until(driven, 20.0), 'an active bridge drives the servos'
        topic = '/dynamixel_bridge/transition_event'
        assert wait_until(lambda: probe.publisher_count(topic) > 0, 10.0), 'no transition events'
        time.sleep(0.5)  # discovery is asymmetric: the writer may match the probe a little later
    finally:
        codes = runner.stop()
    log = runner.processes['dynamixel_bridge'].output()
    assert codes == {'dynamixel_bridge': 0, 'encoder': 0, 'mock_hardware': 0}, log[-3000:]
    assert probe is not None
    try:
        # the bridge went through deactivate (torque off) before it was signalled
        events = [(e.start_state.label, e.goal_state.label) for e in transitions.snapshot()[0]]
        assert ('deactivating', 'inactive') in events, events
        assert output.last().data is False
    finally:
        probe.close()


@pytest.mark.ros
def test_run_graph_returns_after_its_duration(tmp_path: Path) -> None:
    graph = load_graph(write_graph(tmp_path, [MOCK]))
    ticks: list[float] = []
    code = run_graph(graph, tmp_path / 'logs', duration_s=1.0, on_tick=ticks.append, echo=None)
    assert code == 0
    assert ticks and ticks[-1] >= 1.0


@pytest.mark.ros
def test_kill_and_restart_one_node(tmp_path: Path) -> None:
    """A killed node is not reported as died; restarted, it runs the same command again with
    its first log kept; stop() then returns 0 for it."""
    graph = load_graph(write_graph(tmp_path, [MOCK]))
    runner = GraphRunner(graph, tmp_path / 'logs')
    try:
        runner.start()
        runner.wait_ready(timeout_s=60.0)
        first = runner.processes['mock_hardware']
        with pytest.raises(RuntimeError, match='still running'):
            runner.restart('mock_hardware')
        assert runner.kill('mock_hardware') == -9
        assert not first.is_running()
        runner.check_alive()  # killed on purpose: not a death
        with pytest.raises(RuntimeError, match='not running'):
            runner.pause('mock_hardware', 0.01)
        second = runner.restart('mock_hardware')
        assert second.pid != first.pid and second.command == first.command
        assert second.log_path.parent.name == 'restart1' and first.log_path.is_file()
        runner.wait_ready(timeout_s=60.0)
        runner.check_alive()
    finally:
        codes = runner.stop()
    assert codes == {'mock_hardware': 0}, runner.processes['mock_hardware'].output()
    with pytest.raises(KeyError):
        runner.kill('nobody')


def _process_state(pid: int) -> str:
    return Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]


@pytest.mark.ros
def test_pause_stops_a_node_for_the_given_time_then_continues(tmp_path: Path) -> None:
    import threading

    graph = load_graph(write_graph(tmp_path, [MOCK]))
    runner = GraphRunner(graph, tmp_path / 'logs')
    states: list[str] = []
    try:
        runner.start()
        runner.wait_ready(timeout_s=60.0)
        pid = runner.processes['mock_hardware'].pid
        watcher = threading.Thread(
            target=lambda: (time.sleep(0.1), states.append(_process_state(pid))), daemon=True
        )
        watcher.start()
        stopped_s = runner.pause('mock_hardware', 0.3)
        watcher.join()
        states.append(_process_state(pid))
        runner.check_alive()
    finally:
        codes = runner.stop()
    assert 0.3 <= stopped_s < 2.0
    assert states[0] == 'T', states  # stopped while paused
    assert states[1] != 'T', states  # running again after
    assert codes == {'mock_hardware': 0}


def _fake_launch_modules(monkeypatch: pytest.MonkeyPatch) -> list[dict]:
    """Stand-ins for launch / launch_ros (not installable here) that record what is built."""
    created: list[dict] = []
    launch = types.ModuleType('launch')
    launch.LaunchDescription = lambda entities: entities
    actions = types.ModuleType('launch.actions')
    actions.DeclareLaunchArgument = lambda name, **kw: ('arg', name, kw)
    actions.OpaqueFunction = lambda function: ('opaque', function)
    actions.SetEnvironmentVariable = lambda name, value: ('env', name, value)
    actions.Shutdown = lambda **kw: ('shutdown', kw)
    substitutions = types.ModuleType('launch.substitutions')
    substitutions.EnvironmentVariable = lambda name, **kw: ('environment', name, kw)

    class LaunchConfiguration:
        def __init__(self, name: str) -> None:
            self.name = name

        def perform(self, context: dict) -> str:
            return context[self.name]

    substitutions.LaunchConfiguration = LaunchConfiguration
    launch_ros = types.ModuleType('launch_ros')
    ros_actions = types.ModuleType('launch_ros.actions')
    ros_actions.Node = lambda **kw: created.append(kw) or kw
    for name, module in {
        'launch': launch,
        'launch.actions': actions,
        'launch.substitutions': substitutions,
        'launch_ros': launch_ros,
        'launch_ros.actions': ros_actions,
    }.items():
        monkeypatch.setitem(sys.modules, name, module)
    return created


@pytest.mark.parametrize(
    ('graph_name', 'host'), [('sim', ''), ('real_rig', ''), ('sim_split', 'workstation')]
)
def test_launch_file_builds_the_graph_nodes(
    monkeypatch: pytest.MonkeyPatch, graph_name: str, host: str
) -> None:
    created = _fake_launch_modules(monkeypatch)
    path = REPO / 'src' / 'contiro_bringup' / 'launch' / 'graph.launch.py'
    spec = importlib.util.spec_from_file_location('graph_launch', path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    opaque = next(e for e in description if e[0] == 'opaque')
    nodes = opaque[1]({'graph': graph_name, 'host': host})
    graph = load_graph(graph_name)
    if host:
        graph = graph.for_host(host)
    assert [n['name'] for n in created] == [s.name for s in graph.nodes]
    for spec_, built in zip(graph.nodes, nodes, strict=True):
        on_exit = built.pop('on_exit')  # any node that exits stops the graph, naming it
        reason = f'node {spec_.name} exited: the graph is stopped'
        assert on_exit == ('shutdown', {'reason': reason})
        assert built == launch_arguments(spec_, REPO / 'config')
        assert built['parameters'][0].endswith('rig.yaml')
    # as contiro up: loopback discovery, a chosen domain set before any node starts
    environment = [e[1:] for e in description if e[0] == 'env']
    assert ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST') in environment
    assert any(name == 'ROS_DOMAIN_ID' for name, _ in environment)
    order = [e[0] for e in description]
    assert order.index('env') < order.index('opaque')
    arguments = {e[1] for e in description if e[0] == 'arg'}
    assert arguments == {'graph', 'host', 'domain_id'}


def test_with_viewer_adds_the_live_view_node() -> None:
    sim = load_graph('sim').with_viewer(9000)
    viewer = sim.node('viewer')
    assert (viewer.package, viewer.executable) == ('contiro_bringup', 'viewer_node')
    assert viewer.nice == 10
    assert viewer.params == ('rig.yaml', 'viewer.yaml') and viewer.parameters == {'port': 9000}
    assert [s.name for s in sim.nodes[:-1]] == [s.name for s in load_graph('sim').nodes]
    split = load_graph('sim_split').with_viewer(host='workstation')
    assert [s.name for s in split.for_host('workstation').nodes] == ['replanner', 'viewer']
    assert 'viewer' not in [s.name for s in split.for_host('rig').nodes]
