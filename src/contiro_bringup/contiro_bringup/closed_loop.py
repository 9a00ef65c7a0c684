"""One closed-loop run of a graph against the mock: start, record, stop, summarise.

Shared by the integration test (test/integration/test_graph.py) and the repeated-run bench
(bench/bench_closed_loop.py), so both judge the same thing the same way. The recorder runs in
the calling process; under :func:`contiro_bringup.starve.starved` it is pinned with the graph,
as it is under ``taskset -c 0 contiro demo``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from contiro_bringup.launcher import GraphRunner
from contiro_bringup.starve import starved

__all__ = [
    'RecordedRun',
    'command_latencies_s',
    'lockstep_steps',
    'mock_real_time_factors',
    'record_run',
    'summarize_run',
]


@dataclass
class RecordedRun:
    bag: Path
    counts: dict[str, int]
    codes: dict[str, int]
    leftovers: list[str]
    runner: GraphRunner


@dataclass(frozen=True)
class AcceptanceBounds:
    """Issue 12's closed-loop targets for the mock's plant: the bending control's RMSE against
    the plan (the CC tip of the true bending) [m], the true tip's [m], the peak lateral
    vibration [g]. The true tip adds the plant's flexible deflection, which the CC-model
    controllers cannot see through the encoders: within 10 mm on the CC plant, 15 mm on the
    MuJoCo chain (pinned runs measured 9.5-11.6 mm there, bending part 4.9-5.5 mm)."""

    bending_rmse_m: float
    tip_rmse_m: float
    peak_vibration_g: float


def acceptance_bounds(physics: str | None = None) -> AcceptanceBounds:
    """The bounds for ``physics`` (default: config/mock_hardware.yaml's)."""
    if physics is None:
        from contiro_model.rig import read_ros_params_yaml
        from contiro_ros_common.process import config_dir

        physics = str(read_ros_params_yaml(config_dir() / 'mock_hardware.yaml')['physics'])
    if physics not in ('mujoco', 'cc'):
        raise ValueError(f"physics must be 'mujoco' or 'cc', got {physics!r}")
    return AcceptanceBounds(0.010, 0.015 if physics == 'mujoco' else 0.010, 2.0)


def record_run(
    work_dir: Path,
    task_kind: str,
    duration_s: float,
    graph_name: str = 'sim',
    cpus: set[int] | None = None,
    busy_loops: int = 0,
    busy_own_session: bool = True,
) -> RecordedRun:
    """Run ``graph_name`` on task ``task_kind`` for ``duration_s`` [s; of /clock on a graph
    on sim time] after it is up, recorded to ``work_dir/bag``; the graph (and this process)
    pinned to ``cpus`` with ``busy_loops`` spinning processes beside it (each in a session of
    its own unless ``busy_own_session`` is False; see :func:`contiro_bringup.starve.starved`)."""
    from contiro_bringup.bag import BagRecorder
    from contiro_bringup.demo import RECORDED_TOPICS, port_overrides
    from contiro_bringup.launcher import load_graph
    from contiro_bringup.run_clock import RunClock, publishes_clock
    from contiro_ros_common.probe import RosProbe

    graph = load_graph(graph_name)
    device_dir = work_dir / 'dev'
    overrides = port_overrides([n.name for n in graph.nodes], device_dir)
    overrides.setdefault('replanner', {})['task.kind'] = task_kind
    runner = GraphRunner(graph, work_dir / 'logs', overrides=overrides)
    recorder = None
    probe = None
    with starved(cpus, busy_loops, busy_own_session):
        try:
            runner.start()
            runner.wait_ready(timeout_s=90.0)
            recorder = BagRecorder(work_dir / 'bag', topics=RECORDED_TOPICS)
            if publishes_clock(graph):
                probe = RosProbe('contiro_run_clock')
            run_clock = RunClock(probe)
            run_clock.start()
            while run_clock.elapsed_s() < duration_s:
                runner.check_alive()
                time.sleep(0.2)
        finally:
            if probe is not None:
                probe.close()
            counts = recorder.close() if recorder is not None else {}
            codes = runner.stop()
    leftovers = [name for name, p in runner.processes.items() if p.is_running()]
    return RecordedRun(work_dir / 'bag', counts, codes, leftovers, runner)


def summarize_run(run: RecordedRun, task_kind: str) -> tuple[Any, dict[str, Any]]:
    """``(series, summary)`` of a recorded run (``contiro_bringup.report`` figures)."""
    from contiro_bringup.report import load_series, summarize
    from contiro_model.rig import load_rig
    from contiro_planner.tasks import task_reference

    rig = load_rig()
    series = load_series(run.bag)
    return series, summarize(series, rig, task_reference({'task.kind': task_kind}, rig))


def command_latencies_s(bag: Path) -> np.ndarray:
    """Per /servo/command: its stamp minus the stamp of the newest /arm/state received before it."""
    from contiro_bringup.bag import read_messages
    from contiro_ros_common.conversions import stamp_to_s

    latest_state_stamp = math.nan
    latencies = []
    for topic, _received_ns, message in read_messages(bag, ['/arm/state', '/servo/command']):
        stamp = stamp_to_s(message.header.stamp)
        if topic == '/arm/state':
            latest_state_stamp = stamp
        elif math.isfinite(latest_state_stamp):
            latencies.append(stamp - latest_state_stamp)
    return np.array(latencies)


def mock_real_time_factors(bag: Path) -> np.ndarray:
    """The mock's measured real-time factors (sim seconds per wall second, one per /diagnostics
    report of the mock, ~1 Hz) in ``bag``. Below 1 the machine could not run the simulated rig
    in real time and the mock slowed its clock (``pacing.SimPacer``): every device stream then
    slows with it."""
    from contiro_bringup.bag import read_messages

    values = [
        float(kv.value)
        for _, _, message in read_messages(bag, ['/diagnostics'])
        for status in message.status
        for kv in status.values
        if kv.key == 'real_time_factor'
    ]
    return np.array(values)


def lockstep_steps(bag: Path) -> tuple[int, int]:
    """``(steps, timeouts)`` of a lockstep mock in ``bag``: its sim steps taken on a bus cycle
    of the bridge and those taken after a wall timeout without one (the newest /diagnostics
    report; ``(0, 0)`` without a lockstep mock)."""
    from contiro_bringup.bag import read_messages

    steps = timeouts = 0
    for _, _, message in read_messages(bag, ['/diagnostics']):
        for status in message.status:
            values = {kv.key: kv.value for kv in status.values}
            if 'lockstep_steps' in values:
                steps = int(values['lockstep_steps'])
                timeouts = int(values['lockstep_timeouts'])
    return steps, timeouts
