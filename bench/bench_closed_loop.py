"""Closed loop on a starved machine, repeated: the figures of issue 12's part 5.

    .venv/bin/python bench/bench_closed_loop.py [--runs 10] [--cpus 0] [--busy-loops 2]
        [--task o] [--seconds 20] [--graph sim|sim_lockstep] [--json PATH]

Each run starts the ``--graph`` (default ``sim``, the demo's graph; ``sim_lockstep``: the mock
waits for every control cycle, ``--seconds`` then count on /clock, and the mock's real-time
factor and its steps on the wall timeout are printed too) with it and this process's recorder
pinned
to ``--cpus``, with ``--busy-loops`` spinning processes on the whole machine beside it (each in
a session of its own, as a program started from another terminal; ``--same-session`` puts them
in this one, where the kernel's session autogrouping does not shield the graph), records
``--seconds`` after start-up and summarises the bag like ``contiro demo``'s report. Printed per
run and over all runs: tip vs plan RMSE and its bending part, contact samples (target 0),
minimum clearance, peak lateral vibration, planner solve p99, command rate and
state-to-command latency p50 / p99; "ok" when a run meets the integration test's bounds
(``closed_loop.acceptance_bounds``: bending <= 10 mm, tip <= 15 mm on the MuJoCo chain and
10 mm on the CC plant, vibration <= 2 g, no contact).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from contiro_bringup.closed_loop import (
    acceptance_bounds,
    command_latencies_s,
    lockstep_steps,
    mock_real_time_factors,
    record_run,
    summarize_run,
)
from contiro_bringup.starve import parse_cpus


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--runs', type=int, default=10)
    parser.add_argument('--cpus', default='0', help="CPU list for the graph, e.g. '0' or 'all'")
    parser.add_argument('--busy-loops', type=int, default=0)
    parser.add_argument(
        '--same-session',
        action='store_true',
        help='busy loops in this session (default: each in its own, like another program)',
    )
    parser.add_argument('--task', default='o', choices=['o', 'v'])
    parser.add_argument('--seconds', type=float, default=20.0)
    parser.add_argument('--graph', default='sim', help='graph to run (default %(default)s)')
    parser.add_argument('--json', type=Path, default=None)
    args = parser.parse_args()
    cpus = None if args.cpus == 'all' else parse_cpus(args.cpus)
    bounds = acceptance_bounds()  # the integration test's, for the mock's configured plant
    rows = []
    print(
        f'closed loop, graph {args.graph}, task {args.task}, pinned to CPUs {args.cpus}, '
        f'{args.busy_loops} busy loops ({"same" if args.same_session else "own"} session), '
        f'{args.seconds:.0f} s per run'
    )
    header = (
        'run  rmse_mm  bend_mm  contacts  clear_mm  vib_g  solve_p99_ms  cmd_hz  lat_p50  '
        'lat_p99  rtf   timeouts  ok'
    )
    print(header)
    for k in range(args.runs):
        work = Path(tempfile.mkdtemp(prefix='contiro-closed-loop-'))
        try:
            run = record_run(
                work,
                args.task,
                args.seconds,
                args.graph,
                cpus=cpus,
                busy_loops=args.busy_loops,
                busy_own_session=not args.same_session,
            )
            _, summary = summarize_run(run, args.task)
            latency = command_latencies_s(run.bag)
            commands = run.counts.get('/servo/command', 0)
            factors = mock_real_time_factors(run.bag)
            steps, timeouts = lockstep_steps(run.bag)
        finally:
            shutil.rmtree(work, ignore_errors=True)
        row = {
            'tracking_rmse_mm': 1e3 * summary['tracking_rmse_m'],
            'bending_rmse_mm': 1e3 * summary['bending_rmse_m'],
            'contact_samples': int(summary['contact_samples']),
            'min_clearance_mm': 1e3 * summary['min_clearance_m'],
            'peak_vibration_g': float(summary.get('peak_vibration_g', math.nan)),
            'solve_p99_ms': 1e3 * float(summary.get('solve_p99_s', math.nan)),
            'command_rate_hz': commands / args.seconds,
            'latency_p50_ms': float(1e3 * np.percentile(latency, 50)) if latency.size else None,
            'latency_p99_ms': float(1e3 * np.percentile(latency, 99)) if latency.size else None,
            'exit_codes': run.codes,
            'mock_real_time_factor': float(np.mean(factors)) if factors.size else None,
            'lockstep_steps': steps,
            'lockstep_timeouts': timeouts,
        }
        row['met'] = bool(
            row['tracking_rmse_mm'] <= 1e3 * bounds.tip_rmse_m
            and row['bending_rmse_mm'] <= 1e3 * bounds.bending_rmse_m
            and row['contact_samples'] == 0
            and row['peak_vibration_g'] <= bounds.peak_vibration_g
        )
        rows.append(row)
        print(
            f'{k:3d}  {row["tracking_rmse_mm"]:7.2f}  {row["bending_rmse_mm"]:7.2f}  '
            f'{row["contact_samples"]:8d}  '
            f'{row["min_clearance_mm"]:8.1f}  {row["peak_vibration_g"]:5.2f}  '
            f'{row["solve_p99_ms"]:12.1f}  {row["command_rate_hz"]:6.1f}  '
            f'{row["latency_p50_ms"] or math.nan:7.1f}  {row["latency_p99_ms"] or math.nan:7.1f}  '
            f'{row["mock_real_time_factor"] or math.nan:4.2f}  {timeouts:8d}  '
            f'{"yes" if row["met"] else "NO"}',
            flush=True,
        )
    rmse = np.array([r['tracking_rmse_mm'] for r in rows])
    bending = np.array([r['bending_rmse_mm'] for r in rows])
    vib = np.array([r['peak_vibration_g'] for r in rows])
    met = sum(r['met'] for r in rows)
    print(
        f'over {len(rows)} runs: tip vs plan RMSE {rmse.min():.2f}-{rmse.max():.2f} mm '
        f'(median {np.median(rmse):.2f}; target <= {1e3 * bounds.tip_rmse_m:.0f}), bending part '
        f'{bending.min():.2f}-{bending.max():.2f} mm (target <= '
        f'{1e3 * bounds.bending_rmse_m:.0f}), peak vibration '
        f'{vib.min():.2f}-{vib.max():.2f} g (target <= {bounds.peak_vibration_g:.0f}), runs with '
        f'contact {sum(r["contact_samples"] > 0 for r in rows)}; all targets met in {met}'
    )
    if args.json is not None:
        args.json.write_text(
            json.dumps(
                {
                    'graph': args.graph,
                    'task': args.task,
                    'cpus': args.cpus,
                    'busy_loops': args.busy_loops,
                    'busy_loops_own_session': not args.same_session,
                    'seconds': args.seconds,
                    'runs': rows,
                    'runs_meeting_all_targets': met,
                },
                indent=2,
            )
        )
    return 0


if __name__ == '__main__':
    sys.exit(main())
