"""The main job: the full graph against the mock rig, recorded, then a report.

``contiro demo`` starts config/graphs/sim.yaml (mock on pseudo-terminals, real drivers and
bridge, observer, STO-MPC replanner, ADO-RITSMC controller) with its ports in a private
directory, records the run to a bag, shows a live status line, stops everything cleanly and
writes runs/<timestamp>/report.md with its plots.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

from tqdm import tqdm

from contiro_bringup.launcher import GraphRunner, NodeDied, load_graph
from contiro_bringup.run_clock import RunClock, publishes_clock
from contiro_model.rig import load_rig

RECORDED_TOPICS = [
    '/mock/tip_pose',
    '/mock/arm_state',
    '/mock/obstacles',
    '/mock/min_clearance',
    '/mock/contact',
    '/mock/tip_specific_force',
    '/mock/cable_tensions',
    '/arm/state',
    '/arm/tip_pose',
    '/obstacles/odom',
    '/planner/reference',
    '/planner/stats',
    '/planner/task_tip',
    '/servo/command',
    '/servo/joint_states',
    '/tip/imu',
    '/tip/range',
    '/camera/obstacles',  # an observer input: replay needs it (contiro_bringup.replay)
    '/encoders/joint_states',
    '/controller/debug',
    '/diagnostics',
    '/servo/output_active',
    '/estop',
    '/mock/fault_events',
    '/mock/servo_torque_enable',
]
PORT_PARAMETERS = {
    'dynamixel_bridge': 'dynamixel',
    'gy95t': 'gy95t',
    'hcsr04': 'sonar',
    'encoder': 'encoders',
}


def progress_bar(duration_s: float) -> tqdm:
    """The run's progress line (tqdm): the caller sets ``bar.n`` in seconds of the run's clock
    (sim or wall) and the status text as the description."""
    return tqdm(
        total=round(duration_s, 1),
        file=sys.stdout,
        bar_format='[{bar:30}] {n:5.1f}/{total:.0f} s  {desc}',
        ascii=' #',
        dynamic_ncols=False,
    )


def port_overrides(graph_nodes: list[str], device_dir: Path) -> dict[str, dict[str, object]]:
    """Point the mock and every driver at one private device directory."""
    overrides: dict[str, dict[str, object]] = {'mock_hardware': {'device_dir': str(device_dir)}}
    for node, device in PORT_PARAMETERS.items():
        if node in graph_nodes:
            overrides[node] = {'port': str(device_dir / device)}
    return overrides


def task_reference(rig: object) -> object:
    """The task path the replanner follows (read from config/replanner.yaml)."""
    from contiro_planner.tasks import task_reference_from_yaml

    return task_reference_from_yaml(rig)  # type: ignore[arg-type]


def run_demo(
    duration_s: float = 20.0, output_root: Path = Path('runs'), graph_name: str = 'sim'
) -> int:
    """``duration_s``: of wall time, or of /clock on a graph that runs on sim time (the
    lockstep graph)."""
    from std_msgs.msg import Float64

    from contiro_bringup.bag import BagRecorder
    from contiro_bringup.report import write_report
    from contiro_ros_common.probe import RosProbe

    run_dir = output_root / f'{datetime.now():%Y%m%d-%H%M%S}'
    run_dir.mkdir(parents=True, exist_ok=True)
    device_dir = Path(tempfile.mkdtemp(prefix='contiro-dev-'))
    graph = load_graph(graph_name)
    overrides = port_overrides([n.name for n in graph.nodes], device_dir)
    runner = GraphRunner(graph, run_dir / 'logs', overrides=overrides)
    print(
        f'[contiro] demo: graph {graph.name} ({len(graph.nodes)} nodes), '
        f'ROS_DOMAIN_ID {runner.domain_id}, output {run_dir}',
        flush=True,
    )
    code = 0
    recorder = None
    probe = None
    notes: list[str] = []
    try:
        runner.start()
        ready_s = runner.wait_ready(timeout_s=90.0)
        print(f'[contiro] graph up after {ready_s:.1f} s; running {duration_s:.0f} s', flush=True)
        recorder = BagRecorder(run_dir / 'bag', topics=RECORDED_TOPICS)
        probe = RosProbe('contiro_demo_status')
        clearance = probe.record('/mock/min_clearance', Float64)
        run_clock = RunClock(probe if publishes_clock(graph) else None)
        run_clock.start()
        wall_started_s = time.monotonic()
        with progress_bar(duration_s) as bar:
            while (elapsed := run_clock.elapsed_s()) < duration_s:
                runner.check_alive()
                last = clearance.last()
                shown = f'{1e3 * last.data:6.1f} mm' if last is not None else '   n/a'
                bar.n = round(elapsed, 1)
                bar.set_description_str(
                    f'{"sim  " if run_clock.sim_time else ""}clearance {shown}  '
                    f'messages {sum(recorder.counts.values()):7d}',
                    refresh=False,
                )
                bar.refresh()
                time.sleep(0.25)
            bar.n = round(duration_s, 1)  # the run is over: the bar shows it full
            bar.refresh()
        wall_s = time.monotonic() - wall_started_s
        if run_clock.sim_time:
            notes.append(
                f'sim time: {duration_s:.0f} s of /clock in {wall_s:.1f} s of wall time '
                f'(real-time factor {duration_s / wall_s:.2f})'
            )
    except NodeDied as died:
        print(f'\n[contiro] {died}; last output:\n{died.tail}', file=sys.stderr)
        code = 1
    except TimeoutError as error:
        print(f'\n[contiro] {error}', file=sys.stderr)
        code = 2
    finally:
        if probe is not None:
            probe.close()
        counts = recorder.close() if recorder is not None else {}
        exit_codes = runner.stop()
        shutil.rmtree(device_dir, ignore_errors=True)
    print(f'[contiro] recorded {sum(counts.values())} messages; node exit codes {exit_codes}')
    if code != 0 or recorder is None:
        return code
    rig = load_rig()
    report = write_report(
        run_dir,
        run_dir / 'bag',
        rig,
        task_reference(rig),
        title=f'contiro demo: {graph.name} graph, {duration_s:.0f} s on the mock rig',
        notes=[
            f'node exit codes after the stop: {exit_codes}',
            f'graph came up in {ready_s:.1f} s',
            *notes,
        ],
    )
    print(f'[contiro] report: {report}')
    return 0
