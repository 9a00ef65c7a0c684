"""Full-graph timing on this machine: control-loop period jitter and sensor-to-command latency.

    .venv/bin/python bench/bench_graph.py [--quick] [--seconds 60] [--graph sim] [--json PATH]

Runs config/graphs/<graph>.yaml against the mock (private device dir and ROS domain), lets it
settle, then records for ``--seconds``:
- period jitter: |t_k - t_(k-1) - T| of the controller's /servo/command header stamps (node clock
  at publish), T = 1 / rig.control_rate_hz;
- sensor-to-command latency: for each /servo/command, its stamp minus the stamp of the newest
  /arm/state received before it. The observer stamps /arm/state with the receipt time of the
  sensor sample it was computed from (encoder board driver), so this spans driver receipt ->
  observer -> controller -> command publish.
Targets (issue 12): p99 jitter < 2 ms, p99 latency < 5 ms, the graph's nodes below 50 % of one
core in all and below 1 GB resident memory in all. ``--json PATH`` writes the headline figures
(``node_cpu_percent``, ``rss_mb``, ``jitter_p99_ms``, ``latency_p99_ms`` and more) as one JSON
object, to compare commits.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from contiro_bringup.demo import port_overrides
from contiro_bringup.launcher import GraphRunner, load_graph
from contiro_model.rig import load_rig
from contiro_ros_common.conversions import stamp_to_s
from contiro_ros_common.probe import RosProbe
from contiro_ros_common.qos import qos_for_topic

CPU_TARGET_PERCENT = 50.0
RSS_TARGET_MB = 1000.0
JITTER_TARGET_MS = 2.0
LATENCY_TARGET_MS = 5.0


def resident_mb(pid: int) -> float:
    """Resident set size of process ``pid`` [MB] from /proc (NaN when it is gone)."""
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float('nan')


def print_row(name: str, values: np.ndarray, target: str = '') -> None:
    """One table row: p50, p99 and max of ``values`` (already in the row's unit)."""
    p50, p99 = np.percentile(values, [50, 99])
    line = f'{name:38s} {p50:9.3f} {p99:9.3f} {values.max():9.3f}'
    print(f'{line}  {target}' if target else line)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--quick', action='store_true', help='15 s instead of 60 s')
    parser.add_argument('--seconds', type=float, default=60.0)
    parser.add_argument('--graph', default='sim')
    parser.add_argument('--json', type=Path, default=None, help='write the figures as JSON here')
    parser.add_argument('--settle', type=float, default=5.0, help='wait after start-up [s]')
    parser.add_argument(
        '--record',
        action='store_true',
        help='also record the demo topics to a bag in this process (as make demo does)',
    )
    args = parser.parse_args()
    seconds = 15.0 if args.quick else args.seconds
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from contiro_control.controller_node import DEBUG_FIELDS, MODE_ACTIVE

    STEP_FIELD = DEBUG_FIELDS.index('step_time_us')
    MODE_FIELD = DEBUG_FIELDS.index('mode')

    rig = load_rig()
    period = 1.0 / rig.control_rate_hz
    graph = load_graph(args.graph)
    device_dir = Path(tempfile.mkdtemp(prefix='contiro-bench-'))
    log_dir = Path(tempfile.mkdtemp(prefix='contiro-bench-logs-'))
    runner = GraphRunner(
        graph, log_dir, overrides=port_overrides([n.name for n in graph.nodes], device_dir)
    )
    lock = threading.Lock()
    latest_state_stamp = [float('nan')]
    commands: list[tuple[float, float]] = []  # (command stamp, newest state stamp)
    recording = threading.Event()

    received = {'/encoders/joint_states': 0, '/arm/state': 0}
    state_stamps: list[float] = []  # /arm/state stamps = encoder-driver receipt of the sample

    def on_state(message: JointState) -> None:
        with lock:
            latest_state_stamp[0] = stamp_to_s(message.header.stamp)
            if recording.is_set():
                received['/arm/state'] += 1
                state_stamps.append(latest_state_stamp[0])

    cycles: list[tuple[float, float]] = []  # (cycle start [s], control step [us]), active only

    def on_debug(message: Float64MultiArray) -> None:
        values = message.data
        if recording.is_set() and len(values) > STEP_FIELD and values[MODE_FIELD] == MODE_ACTIVE:
            with lock:
                cycles.append((values[0], values[STEP_FIELD]))

    def on_encoders(_message: JointState) -> None:
        if recording.is_set():
            with lock:
                received['/encoders/joint_states'] += 1

    def on_command(message: JointState) -> None:
        if recording.is_set():
            with lock:
                commands.append((stamp_to_s(message.header.stamp), latest_state_stamp[0]))

    probe = None
    recorder = None
    recorded = 0
    cpu_percent: dict[str, float] = {}
    rss: dict[str, float] = {}
    try:
        runner.start()
        ready_s = runner.wait_ready(90.0)
        probe = RosProbe('bench_graph_probe')
        probe.node.create_subscription(JointState, '/arm/state', on_state, 10)
        probe.node.create_subscription(JointState, '/servo/command', on_command, 10)
        probe.node.create_subscription(Float64MultiArray, '/controller/debug', on_debug, 100)
        encoders = '/encoders/joint_states'
        probe.node.create_subscription(JointState, encoders, on_encoders, qos_for_topic(encoders))
        time.sleep(args.settle)
        if args.record:
            from contiro_bringup.bag import BagRecorder
            from contiro_bringup.demo import RECORDED_TOPICS

            recorder = BagRecorder(log_dir / 'bag', topics=RECORDED_TOPICS)
            time.sleep(1.0)
        cpu_before = {name: p.cpu_time_s() for name, p in runner.processes.items()}
        bench_cpu_before = time.process_time()
        recording.set()
        started = time.monotonic()
        while time.monotonic() - started < seconds:
            runner.check_alive()
            time.sleep(0.2)
        recording.clear()
        rss = {name: resident_mb(p.pid) for name, p in runner.processes.items()}
        wall_s = time.monotonic() - started
        cpu_percent['bench process'] = 100.0 * (time.process_time() - bench_cpu_before) / wall_s
        cpu_percent.update(
            {
                name: 100.0 * (p.cpu_time_s() - cpu_before[name]) / wall_s
                for name, p in runner.processes.items()
            }
        )
    finally:
        if recorder is not None:
            recorded = sum(recorder.close().values())
        if probe is not None:
            probe.close()
        codes = runner.stop()
        shutil.rmtree(device_dir, ignore_errors=True)
    data = np.array(commands)
    if len(data) < 10:
        print(f'too few commands recorded ({len(data)}); exit codes {codes}', file=sys.stderr)
        return 1
    stamps = data[:, 0]
    periods = np.diff(stamps)
    jitter = np.abs(periods - period)
    latency = data[:, 0] - data[:, 1]
    latency = latency[np.isfinite(latency)]
    print(
        f'graph {graph.name}: {len(graph.nodes)} nodes, up in {ready_s:.1f} s, '
        f'{seconds:.0f} s recorded, {len(stamps)} commands ({len(stamps) / seconds:.1f} Hz)'
    )
    rates = ', '.join(f'{topic} {count / seconds:.1f} Hz' for topic, count in received.items())
    print(f'received upstream: {rates}')
    print(f'{"quantity":38s} {"p50":>9s} {"p99":>9s} {"max":>9s}  target')
    print_row('control period [ms]', 1e3 * periods, f'T = {1e3 * period:.1f}')
    print_row('period jitter |dt - T| [ms]', 1e3 * jitter, 'p99 < 2 ms')
    print_row('sensor-to-command latency [ms]', 1e3 * latency, 'p99 < 5 ms')
    if len(state_stamps) > 10:
        sample_jitter = np.abs(np.diff(np.sort(state_stamps)) - period)
        print_row('/arm/state stamp jitter [ms]', 1e3 * sample_jitter)
    if len(cycles) > 10:
        cycle = np.array(cycles)
        start_jitter = np.abs(np.diff(cycle[:, 0]) - period)
        print_row('cycle-start jitter (debug t_s) [ms]', 1e3 * start_jitter)
        print_row('control step [ms]', 1e-3 * cycle[:, 1])
    if args.record:
        print(f'recorded {recorded} messages in this process')
    shares = ', '.join(f'{name} {share:.0f}' for name, share in cpu_percent.items())
    node_cpu = sum(v for k, v in cpu_percent.items() if k != 'bench process')
    print(f'CPU [% of one core] while recording: {shares}; total {sum(cpu_percent.values()):.0f}')
    print(
        f'graph nodes: CPU {node_cpu:.0f} % of one core (target < {CPU_TARGET_PERCENT:.0f}), '
        f'resident {sum(rss.values()):.0f} MB (target <= {RSS_TARGET_MB:.0f}): '
        + ', '.join(f'{name} {mb:.0f}' for name, mb in rss.items())
    )
    print(f'node exit codes: {codes}')
    if args.json is not None:
        jitter_p99 = float(np.percentile(1e3 * jitter, 99))
        latency_p99 = float(np.percentile(1e3 * latency, 99)) if latency.size else float('nan')
        figures = {
            'graph': graph.name,
            'seconds': seconds,
            'command_rate_hz': len(stamps) / seconds,
            'node_cpu_percent': node_cpu,
            'node_cpu_percent_by_node': {k: v for k, v in cpu_percent.items()},
            'rss_mb': sum(rss.values()),
            'rss_mb_by_node': rss,
            'jitter_p50_ms': float(np.percentile(1e3 * jitter, 50)),
            'jitter_p99_ms': jitter_p99,
            'latency_p50_ms': float(np.percentile(1e3 * latency, 50)) if latency.size else None,
            'latency_p99_ms': latency_p99,
            'targets': {
                'node_cpu_percent': CPU_TARGET_PERCENT,
                'rss_mb': RSS_TARGET_MB,
                'jitter_p99_ms': JITTER_TARGET_MS,
                'latency_p99_ms': LATENCY_TARGET_MS,
            },
            'met': {
                'node_cpu_percent': node_cpu < CPU_TARGET_PERCENT,
                'rss_mb': sum(rss.values()) <= RSS_TARGET_MB,
                'jitter_p99_ms': jitter_p99 < JITTER_TARGET_MS,
                'latency_p99_ms': latency_p99 < LATENCY_TARGET_MS,
            },
            'upstream_rates_hz': {t: c / seconds for t, c in received.items()},
            'exit_codes': codes,
        }
        args.json.write_text(json.dumps(figures, indent=2))
    shutil.rmtree(log_dir, ignore_errors=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
