"""Start a graph of contiro nodes, one process each, from a graph description (YAML).

A graph file (config/graphs/*.yaml) lists nodes in start order::

    name: sim
    nodes:
      - name: mock_hardware              # node name (also the log prefix)
        package: contiro_mock_hardware   # for the ros2 launch file
        executable: mock_hardware_node
        params: [rig.yaml, mock_hardware.yaml]   # relative to the config directory
        parameters: {interface: serial}          # -p overrides
        ready: [/mock/tip_pose]                  # topics whose publishers mean "up"
        safe_stop: false                         # stopped first on shutdown (the bridge)
        lifecycle: auto                          # managed: the launcher drives its lifecycle
        nice: 0                                  # 0..19: raise for nodes off the control path
        rt_priority: 0                           # 1..99: SCHED_FIFO when permitted (see below)
        host: rig                                # a split graph: the computer it runs on

A managed node (``lifecycle: managed``; the drivers and the bridge are lifecycle nodes) starts
with ``autostart:=false``; once every process runs, the launcher configures and then activates
each managed node in graph order, before it waits for the ready topics, and on shutdown it
deactivates the safe-stop ones (the bridge: torque off) before it stops any process.

A graph split over computers names a ``host`` for every node (all or none); ``contiro up GRAPH
--host NAME`` starts that host's nodes only (:meth:`Graph.for_host`). docs/architecture.md,
"Two computers", has the network set-up.

``ros2 launch contiro_bringup graph.launch.py graph:=sim`` reads the same file, so the two
ways of starting the graph cannot drift apart.
"""

from __future__ import annotations

import functools
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from contiro_ros_common.process import (
    NodeProcess,
    config_dir,
    node_command,
    reserve_domain_id,
    ros_environment,
)


@dataclass(frozen=True)
class NodeSpec:
    name: str
    package: str
    executable: str
    params: tuple[str, ...] = ()
    parameters: Mapping[str, Any] = field(default_factory=dict)
    ready: tuple[str, ...] = ()
    safe_stop: bool = False
    #: Scheduling niceness (0..19, as ``nice -n``). Nodes off the 100 Hz control path (the
    #: replanner, recorders) get a higher value so that, on a busy machine, the kernel runs the
    #: sensor -> observer -> controller -> bridge chain first. Raising niceness needs no root.
    nice: int = 0
    #: SCHED_FIFO priority (1..99, as ``chrt -f``; 0 = the normal scheduler). Needs
    #: CAP_SYS_NICE or an rtprio limit (``/etc/security/limits.conf``); where the kernel refuses
    #: it the node runs on the normal scheduler and the launcher says so once.
    rt_priority: int = 0
    #: The computer this node runs on in a split graph ('' = the graph is not split).
    host: str = ''
    #: A lifecycle node the launcher configures and activates (``lifecycle: managed``) rather
    #: than one that does so itself at start (``auto``).
    managed: bool = False

    def prefixed(self, command: Sequence[str], realtime_allowed: bool = True) -> list[str]:
        """``command`` under ``chrt -f`` (real-time priority) or ``nice -n`` as configured."""
        if self.rt_priority and realtime_allowed:
            return ['chrt', '-f', str(self.rt_priority), *command]
        return ['nice', '-n', str(self.nice), *command] if self.nice else list(command)


@functools.cache
def realtime_scheduling_allowed(priority: int = 1) -> bool:
    """Whether this process may start children at SCHED_FIFO ``priority`` (tried with
    ``chrt -f PRIORITY true``: an rtprio limit below it refuses)."""
    import shutil
    import subprocess

    if shutil.which('chrt') is None:
        return False
    probe = subprocess.run(['chrt', '-f', str(priority), 'true'], capture_output=True, check=False)
    return probe.returncode == 0


@dataclass(frozen=True)
class Graph:
    name: str
    nodes: tuple[NodeSpec, ...]
    description: str = ''

    def node(self, name: str) -> NodeSpec:
        for spec in self.nodes:
            if spec.name == name:
                return spec
        raise KeyError(name)

    @property
    def hosts(self) -> tuple[str, ...]:
        """The hosts of a split graph in order of first appearance (empty if not split)."""
        return tuple(dict.fromkeys(s.host for s in self.nodes if s.host))

    def with_viewer(self, port: int = 8765, host: str = '') -> Graph:
        """This graph with the live view (viewer_node, config/viewer.yaml) added; in a split
        graph on ``host`` (where the viewer's user sits: any host can serve it)."""
        viewer = NodeSpec(
            name='viewer',
            package='contiro_bringup',
            executable='viewer_node',
            params=('rig.yaml', 'viewer.yaml'),
            parameters={'port': port},
            nice=10,  # off the 100 Hz path, as the replanner
            host=host if self.hosts else '',
        )
        return Graph(name=self.name, nodes=(*self.nodes, viewer), description=self.description)

    def for_host(self, host: str) -> Graph:
        """The part of a split graph that runs on ``host``, as a graph of its own."""
        if not self.hosts:
            raise ValueError(f'graph {self.name!r} names no hosts: it runs on one computer')
        if host not in self.hosts:
            raise ValueError(
                f'graph {self.name!r} has no host {host!r} (hosts: {", ".join(self.hosts)})'
            )
        return Graph(
            name=f'{self.name}@{host}',
            nodes=tuple(s for s in self.nodes if s.host == host),
            description=self.description,
        )


def graph_path(name_or_path: str | Path) -> Path:
    """A graph file by path, or by name in config/graphs/."""
    path = Path(name_or_path)
    if path.suffix in ('.yaml', '.yml') and path.is_file():
        return path
    candidate = config_dir() / 'graphs' / f'{name_or_path}.yaml'
    if candidate.is_file():
        return candidate
    raise FileNotFoundError(f'no graph {name_or_path!r} (looked for {path} and {candidate})')


def load_graph(name_or_path: str | Path) -> Graph:
    """Read and check a graph description; errors name the node and the key."""
    path = graph_path(name_or_path)
    document = yaml.safe_load(path.read_text(encoding='utf-8'))
    if not isinstance(document, dict) or not isinstance(document.get('nodes'), list):
        raise ValueError(f'{path}: a graph needs a list under "nodes"')
    nodes = []
    seen: set[str] = set()
    for index, entry in enumerate(document['nodes']):
        where = f'{path}: nodes[{index}]'
        if not isinstance(entry, dict):
            raise ValueError(f'{where} must be a mapping')
        for key in ('name', 'package', 'executable'):
            if not isinstance(entry.get(key), str) or not entry[key]:
                raise ValueError(f'{where}: "{key}" is required')
        unknown = set(entry) - {
            'name',
            'package',
            'executable',
            'params',
            'parameters',
            'ready',
            'safe_stop',
            'nice',
            'rt_priority',
            'host',
            'lifecycle',
        }
        if unknown:
            raise ValueError(f'{where}: unknown key(s) {sorted(unknown)}')
        if entry['name'] in seen:
            raise ValueError(f'{where}: duplicate node name {entry["name"]!r}')
        seen.add(entry['name'])
        nice = _int_in_range(entry, 'nice', 0, 19, where)
        rt_priority = _int_in_range(entry, 'rt_priority', 0, 99, where)
        if rt_priority and nice:
            raise ValueError(f'{where}: give either "nice" or "rt_priority", not both')
        host = entry.get('host', '')
        if not isinstance(host, str) or (host and not host.replace('_', '').isalnum()):
            raise ValueError(f'{where}: "host" must be a name (letters, digits, _), got {host!r}')
        lifecycle = entry.get('lifecycle', 'auto')
        if lifecycle not in ('auto', 'managed'):
            raise ValueError(f'{where}: "lifecycle" is auto or managed, got {lifecycle!r}')
        for params_file in entry.get('params', []):
            if not (config_dir() / params_file).is_file():
                raise ValueError(f'{where}: params file {params_file!r} not in {config_dir()}')
        nodes.append(
            NodeSpec(
                name=entry['name'],
                package=entry['package'],
                executable=entry['executable'],
                params=tuple(entry.get('params', [])),
                parameters=dict(entry.get('parameters', {}) or {}),
                ready=tuple(entry.get('ready', [])),
                safe_stop=bool(entry.get('safe_stop', False)),
                nice=nice,
                rt_priority=rt_priority,
                host=host,
                managed=lifecycle == 'managed',
            )
        )
    named = [spec.name for spec in nodes if spec.host]
    if named and len(named) != len(nodes):
        unnamed = [spec.name for spec in nodes if not spec.host]
        raise ValueError(f'{path}: a split graph names a "host" for every node; not for {unnamed}')
    return Graph(
        name=str(document.get('name', path.stem)),
        nodes=tuple(nodes),
        description=str(document.get('description', '')),
    )


def _int_in_range(entry: Mapping[str, Any], key: str, low: int, high: int, where: str) -> int:
    value = entry.get(key, 0)
    if not isinstance(value, int) or isinstance(value, bool) or not low <= value <= high:
        raise ValueError(f'{where}: "{key}" must be an integer in {low}..{high}, got {value!r}')
    return value


class GraphNotUp(TimeoutError):
    """The graph did not come up: a ready topic without publisher, or a managed node that
    refused or did not answer a lifecycle transition."""


class NodeDied(RuntimeError):
    """A node of the graph exited while the graph was running."""

    def __init__(self, name: str, code: int | None, tail: str) -> None:
        super().__init__(f'node {name!r} exited with code {code}')
        self.name = name
        self.code = code
        self.tail = tail


class GraphRunner:
    """Runs a graph: start, wait until up, watch, and stop cleanly (safe-stop nodes first)."""

    def __init__(
        self,
        graph: Graph,
        log_dir: str | Path,
        domain_id: int | None = None,
        extra_env: Mapping[str, str] | None = None,
        echo: Callable[[str], None] | None = None,
        overrides: Mapping[str, Mapping[str, Any]] | None = None,
    ) -> None:
        self.graph = graph
        self.log_dir = Path(log_dir)
        # The graph and this process's own probes share one domain: the caller's, if set.
        self._reservation = None
        if domain_id is None and 'ROS_DOMAIN_ID' in os.environ:
            domain_id = int(os.environ['ROS_DOMAIN_ID'])
        else:
            self._reservation = reserve_domain_id(domain_id)
            domain_id = self._reservation.domain_id
            os.environ['ROS_DOMAIN_ID'] = str(domain_id)
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        self.domain_id = domain_id
        self.env = ros_environment(self.domain_id, extra_env)
        self.processes: dict[str, NodeProcess] = {}
        self._echo = echo
        self._overrides = overrides or {}
        self._echo_threads: list[threading.Thread] = []
        self._stopping = threading.Event()
        self._commands: dict[str, list[str]] = {}
        #: Nodes stopped on purpose (:meth:`kill`) and not restarted: not counted as died.
        self.killed: set[str] = set()
        self._restarts: dict[str, int] = {}

    def start(self) -> None:
        config = config_dir()
        highest = max((s.rt_priority for s in self.graph.nodes), default=0)
        realtime = highest > 0 and realtime_scheduling_allowed(highest)
        if highest > 0 and not realtime:
            print(
                f'[contiro] rt_priority ignored: this user may not use SCHED_FIFO {highest} '
                '(needs CAP_SYS_NICE or an rtprio limit); all nodes run on the normal scheduler',
                file=sys.stderr,
                flush=True,
            )
        for spec in self.graph.nodes:
            parameters = dict(spec.parameters)
            if spec.managed:
                parameters['autostart'] = False
            parameters.update(self._overrides.get(spec.name, {}))
            command = spec.prefixed(
                node_command(
                    spec.executable,
                    params_files=[config / p for p in spec.params],
                    parameters=parameters,
                    node_name=spec.name,
                ),
                realtime_allowed=realtime,
            )
            self._commands[spec.name] = command
            self._launch(spec.name, self.log_dir)

    def _launch(self, name: str, log_dir: Path) -> NodeProcess:
        process = NodeProcess(name, self._commands[name], self.env, log_dir)
        self.processes[name] = process
        if self._echo is not None:
            thread = threading.Thread(target=self._follow, args=(process,), daemon=True)
            thread.start()
            self._echo_threads.append(thread)
        return process

    def _running(self, name: str) -> NodeProcess:
        if name not in self.processes:
            raise KeyError(f'no node {name!r} in graph {self.graph.name!r}')
        process = self.processes[name]
        if not process.is_running():
            raise RuntimeError(f'node {name!r} is not running (exit {process.returncode})')
        return process

    def kill(self, name: str, signum: int = signal.SIGKILL, timeout_s: float = 10.0) -> int:
        """Kill one node (SIGKILL by default: no shutdown handler runs, as in a crash) and wait
        for it; it no longer counts as died in :meth:`check_alive`. Returns its exit code."""
        process = self._running(name)
        self.killed.add(name)
        process.signal(signum)
        code = process.wait(timeout_s)
        if code is None:
            raise TimeoutError(f'node {name!r} still running {timeout_s:.0f} s after {signum}')
        process.stop()  # closes its log (and kills anything left in its process group)
        return int(code)

    def restart(self, name: str) -> NodeProcess:
        """Start a killed (or exited) node again with the same command line; its output goes
        to ``<log_dir>/restart<N>/<name>.log`` so the first run's log is kept."""
        if name not in self._commands:
            raise KeyError(f'no node {name!r} in graph {self.graph.name!r}')
        old = self.processes[name]
        if old.is_running():
            raise RuntimeError(f'node {name!r} is still running: kill it first')
        old.stop()
        count = self._restarts[name] = self._restarts.get(name, 0) + 1
        process = self._launch(name, self.log_dir / f'restart{count}')
        self.killed.discard(name)
        if self.graph.node(name).managed:
            self.bring_up([name])
        return process

    def bring_up(self, names: Sequence[str] | None = None, timeout_s: float = 30.0) -> None:
        """Configure, then activate, the managed nodes (``names``, or all) in graph order."""
        from contiro_ros_common.lifecycle import change_state
        from contiro_ros_common.probe import RosProbe

        wanted = [
            s.name
            for s in self.graph.nodes
            if s.managed and s.name in self.processes and (names is None or s.name in names)
        ]
        if not wanted:
            return
        probe = RosProbe('contiro_lifecycle_manager')
        try:
            for transition in ('configure', 'activate'):
                for name in wanted:
                    self.check_alive()
                    try:
                        done = change_state(probe.node, name, transition, timeout_s)
                    except TimeoutError as error:
                        raise GraphNotUp(f'{name}: {transition}: {error}') from None
                    if not done:
                        raise GraphNotUp(f'{name} refused to {transition} (see its log)')
        finally:
            probe.close()

    def _deactivate_safe_stop_nodes(self, timeout_s: float = 5.0) -> None:
        """Deactivate the managed safe-stop nodes (the bridge: torque off) before anything
        stops; one that does not answer is stopped by its signal as any other node."""
        from contiro_ros_common.lifecycle import change_state
        from contiro_ros_common.probe import RosProbe

        names = [
            s.name
            for s in self.graph.nodes
            if s.managed
            and s.safe_stop
            and s.name in self.processes
            and self.processes[s.name].is_running()
        ]
        if not names:
            return
        probe = RosProbe('contiro_lifecycle_manager')
        try:
            for name in names:
                try:
                    if not change_state(probe.node, name, 'deactivate', timeout_s):
                        print(f'[contiro] {name} did not deactivate', file=sys.stderr)
                except TimeoutError as error:
                    print(f'[contiro] {name}: deactivate: {error}', file=sys.stderr)
        finally:
            probe.close()

    def pause(self, name: str, duration_s: float) -> float:
        """Freeze one node (SIGSTOP to its process group) for ``duration_s`` [s], then SIGCONT.
        Returns how long it was stopped, measured [s] (a busy machine oversleeps)."""
        process = self._running(name)
        process.signal(signal.SIGSTOP)
        stopped = time.monotonic()
        try:
            time.sleep(duration_s)
        finally:
            process.signal(signal.SIGCONT)
            resumed = time.monotonic()
        return resumed - stopped

    def _follow(self, process: NodeProcess) -> None:
        """Echo a node's log lines with a ``[name]`` prefix while the graph runs."""
        assert self._echo is not None
        offset = 0
        while not self._stopping.is_set() or process.is_running():
            try:
                with open(process.log_path, encoding='utf-8', errors='replace') as stream:
                    stream.seek(offset)
                    chunk = stream.read()
                    offset = stream.tell()
            except FileNotFoundError:
                chunk = ''
            for line in chunk.splitlines():
                self._echo(f'[{process.name}] {line}')
            if not chunk:
                if self._stopping.is_set() and not process.is_running():
                    break
                time.sleep(0.1)

    def check_alive(self) -> None:
        for name, process in self.processes.items():
            if name not in self.killed and not process.is_running():
                raise NodeDied(name, process.returncode, process.output()[-3000:])

    def wait_ready(self, timeout_s: float = 30.0) -> float:
        """Bring the managed nodes up, then wait until every node's ready topics have
        publishers; returns the time it took (``GraphNotUp`` after ``timeout_s``)."""
        from contiro_ros_common.probe import RosProbe

        started = time.monotonic()
        self.bring_up(timeout_s=timeout_s)
        wanted = {topic for spec in self.graph.nodes for topic in spec.ready}
        probe = RosProbe('contiro_launcher_probe')
        try:
            while True:
                self.check_alive()
                missing = [t for t in wanted if probe.publisher_count(t) == 0]
                if not missing:
                    return time.monotonic() - started
                if time.monotonic() - started > timeout_s:
                    owners = [s.name for s in self.graph.nodes if set(s.ready) & set(missing)]
                    raise GraphNotUp(
                        f'graph not up after {timeout_s:.0f} s: no publisher on '
                        f'{sorted(missing)} (nodes {owners})'
                    )
                time.sleep(0.1)
        finally:
            probe.close()

    def stop(self) -> dict[str, int]:
        """Stop safe-stop nodes (the servo bridge) first, then the rest in reverse order; the
        managed safe-stop nodes are deactivated before any process is signalled."""
        self._stopping.set()
        self._deactivate_safe_stop_nodes()
        order = [s.name for s in self.graph.nodes if s.safe_stop]
        order += [s.name for s in reversed(self.graph.nodes) if not s.safe_stop]
        codes = {name: self.processes[name].stop() for name in order if name in self.processes}
        for thread in self._echo_threads:
            thread.join(timeout=2.0)
        if self._reservation is not None:
            self._reservation.release()
        return codes


def run_graph(
    graph: Graph,
    log_dir: Path,
    duration_s: float | None,
    on_tick: Callable[[float], None] | None = None,
    echo: Callable[[str], None] | None = print,
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
    ready_timeout_s: float = 60.0,
    on_ready: Callable[[GraphRunner], None] | None = None,
) -> int:
    """Run a graph until ``duration_s`` passes, Ctrl-C/SIGTERM, or a node dies.

    Returns 0 on a clean stop, 1 when a node died (named on stderr), 2 if it never came up.
    """
    runner = GraphRunner(graph, log_dir, echo=echo, overrides=overrides)
    stop_requested = threading.Event()

    def request_stop(signum: int, _frame: object) -> None:
        stop_requested.set()

    previous = {s: signal.signal(s, request_stop) for s in (signal.SIGINT, signal.SIGTERM)}
    code = 0
    try:
        runner.start()
        try:
            runner.wait_ready(ready_timeout_s)
        except TimeoutError as error:
            print(f'[contiro] {error}', file=sys.stderr)
            return 2
        print(
            f'[contiro] graph {graph.name} up: {len(graph.nodes)} nodes, '
            f'ROS_DOMAIN_ID {runner.domain_id}',
            flush=True,
        )
        if on_ready is not None:
            on_ready(runner)
        started = time.monotonic()
        while not stop_requested.is_set():
            runner.check_alive()
            elapsed = time.monotonic() - started
            if on_tick is not None:
                on_tick(elapsed)
            if duration_s is not None and elapsed >= duration_s:
                break
            time.sleep(0.1)
    except NodeDied as died:
        print(f'[contiro] {died}; last output:\n{died.tail}', file=sys.stderr)
        code = 1
    finally:
        codes = runner.stop()
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        bad = {n: c for n, c in codes.items() if c not in (0, -2, -15)}
        if bad and code == 0:
            print(f'[contiro] nodes exited uncleanly: {bad}', file=sys.stderr)
    return code


def launch_arguments(
    spec: NodeSpec, config: Path, realtime_allowed: bool | None = None
) -> dict[str, Any]:
    """What a launch_ros Node action needs for ``spec`` (used by graph.launch.py).

    ``realtime_allowed`` None: ask the kernel (as ``contiro up`` does).
    """
    if realtime_allowed is None:
        realtime_allowed = spec.rt_priority == 0 or realtime_scheduling_allowed(spec.rt_priority)
    parameters: list[Any] = [str(config / p) for p in spec.params]
    if spec.parameters:
        parameters.append(dict(spec.parameters))
    arguments: dict[str, Any] = {
        'package': spec.package,
        'executable': spec.executable,
        'name': spec.name,
        'parameters': parameters,
        'output': 'screen',
    }
    prefix = spec.prefixed([], realtime_allowed)
    if prefix:
        arguments['prefix'] = ' '.join(prefix)
    return arguments


def describe(graph: Graph) -> Sequence[str]:
    return [
        f'{s.name}: {s.package}/{s.executable} {" ".join(s.params)}'
        + (f'  (host {s.host})' if s.host else '')
        for s in graph.nodes
    ]
