"""Machine-independent cost: CPU instructions per controller step and per STO-MPC plan.

    .venv/bin/python bench/bench_instructions.py [--json PATH]

Wall-clock figures move with the machine and its load (these VMs vary by +-30 %); instruction
counts do not. Each workload runs twice under ``valgrind --tool=callgrind`` (same set-up and
warm-up, ``n_small`` and ``n_large`` calls); the difference of the two totals divided by
``n_large - n_small`` is the cost of one call, with start-up, imports and compilation cancelled
out. Workloads: the ADO-RITSMC and FNTSMC steps at the rig's 100 Hz on the V path, and one
STO-MPC plan (K = 1024, N = 20) of the bench_planner scenario. Needs valgrind (Debian package).
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

BENCH_DIR = Path(__file__).resolve().parent
WORKLOADS = {
    # name: (n_small, n_large) calls
    'controller_ado_ritsmc_step': (200, 1200),
    'controller_fntsmc_step': (200, 1200),
    'sto_mpc_plan_k1024_n20': (4, 14),
}
WARMUP_CALLS = 20


def _controller_calls(kind: str, calls: int) -> None:
    from contiro_control.fntsmc import FntsmcController
    from contiro_control.ritsmc import AdoRitsmcController
    from contiro_model import references
    from contiro_model.rig import load_rig

    rig = load_rig()
    path = references.v_trajectory(rig=rig)
    controller = AdoRitsmcController(rig) if kind == 'ado' else FntsmcController(rig)
    dt = rig.control_period_s
    total = WARMUP_CALLS + calls
    t = np.arange(total) * dt
    u_ref, du_ref, ddu_ref = path.sample(t)
    rng = np.random.default_rng(0)
    u = u_ref + 1e-3 * rng.standard_normal(u_ref.shape)
    du = du_ref + 1e-2 * rng.standard_normal(du_ref.shape)
    accel = np.zeros(3)
    controller.reset(u[0], du[0])
    # The node's path: the lean compiled step where there is one (issue 12), else step().
    lean = getattr(controller, 'step_into', None)
    if lean is not None:
        from contiro_control.kernels import OUT_SIZE

        out = np.zeros(OUT_SIZE)
        step = lambda *a: lean(out, *a)  # noqa: E731
    else:
        step = controller.step
    for k in range(total):
        if k == WARMUP_CALLS:
            started = time.perf_counter()
        step(t[k], u[k], du[k], u_ref[k], du_ref[k], ddu_ref[k], accel, dt)
    print(f'{kind}: {calls} steps, {1e6 * (time.perf_counter() - started) / calls:.1f} us each')


def _planner_calls(calls: int) -> None:
    sys.path.insert(0, str(BENCH_DIR))
    from bench_planner import T_START_S, scenario

    from contiro_model.rig import load_rig
    from contiro_planner.planner import make_planner

    rig = load_rig()
    planner = make_planner('sto_mpc', rig, num_samples=1024, horizon_steps=20)
    ref, obstacles = scenario(rig)
    u, du, _ = ref.sample(np.array(T_START_S))
    for i in range(3 + calls):
        t = T_START_S + i * planner.step_s
        plan = planner.plan(t, u, du, ref, obstacles(t))
        u, du = plan.u[1], plan.du[1]


def run_workload(name: str, calls: int) -> None:
    if name == 'controller_ado_ritsmc_step':
        _controller_calls('ado', calls)
    elif name == 'controller_fntsmc_step':
        _controller_calls('fntsmc', calls)
    elif name == 'sto_mpc_plan_k1024_n20':
        _planner_calls(calls)
    else:
        raise SystemExit(f'unknown workload {name!r}')


def callgrind_total(name: str, calls: int) -> int:
    """Instructions (Ir) of one run of ``name`` with ``calls`` calls under callgrind."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / 'callgrind.out'
        command = [
            'valgrind',
            '--tool=callgrind',
            f'--callgrind-out-file={out}',
            sys.executable,
            __file__,
            '--inner',
            name,
            str(calls),
        ]
        done = subprocess.run(command, capture_output=True, text=True, check=False)
        if done.returncode != 0:
            raise RuntimeError(f'{name}: valgrind failed:\n{done.stderr[-2000:]}')
        match = re.search(r'Collected\s*:\s*(\d+)', done.stderr)
        if match is None:
            raise RuntimeError(f'{name}: no instruction total in valgrind output')
        return int(match.group(1))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--json', type=Path, default=None, help='write the figures as JSON')
    parser.add_argument('--only', choices=sorted(WORKLOADS), default=None)
    parser.add_argument('--inner', nargs=2, metavar=('WORKLOAD', 'CALLS'), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.inner:
        run_workload(args.inner[0], int(args.inner[1]))
        return 0
    records = []
    print(f'{"workload":32s} {"instructions per call":>22s}')
    for name, (small, large) in WORKLOADS.items():
        if args.only and name != args.only:
            continue
        # valgrind's virtual CPU has other features than the host, so numba's on-disk cache
        # misses under it once: a priming run compiles and caches for it, then both measured
        # runs load the same code.
        callgrind_total(name, 1)
        per_call = (callgrind_total(name, large) - callgrind_total(name, small)) / (large - small)
        records.append({'name': name, 'instructions_per_call': per_call})
        print(f'{name:32s} {per_call:22,.0f}')
    if args.json is not None:
        args.json.write_text(json.dumps(records, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
