"""Where each node of the running graph spends its CPU: py-spy on every process at once.

    .venv/bin/python bench/profile_graph.py [--graph sim] [--seconds 15] [--rate 200]
        [--nodes controller,observer] [--out DIR] [--top 12]

Starts the graph against the mock (private device dir and ROS domain), lets it settle, then
samples every node process (or ``--nodes``) with ``py-spy record --nonblocking`` for
``--seconds``. Writes each node's collapsed stacks to ``DIR/<node>.txt`` (open them in
speedscope or flamegraph.pl) and prints, per node, its CPU share over the window and the
functions with the most samples, by self time and inclusive. Native time (rclpy's C++
executor, DDS, numba kernels) is charged to the Python frame that called into it.
"""

from __future__ import annotations

import argparse
import collections
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from contiro_bringup.demo import port_overrides
from contiro_bringup.launcher import GraphRunner, load_graph


def summarize(path: Path, seconds: float, rate_hz: float, top: int) -> list[str]:
    """Text lines: share of a core, then the top functions by self and inclusive samples."""
    own: collections.Counter[str] = collections.Counter()
    inclusive: collections.Counter[str] = collections.Counter()
    total = 0
    for line in path.read_text().splitlines():
        stack, _, count = line.rpartition(' ')
        if not stack or not count.isdigit():
            continue
        n = int(count)
        total += n
        frames = stack.split(';')
        own[frames[-1]] += n
        for frame in set(frames):
            if not frame.startswith(('Thread.', 'threading.', '<module>')):
                inclusive[frame] += n
    if total == 0:
        return ['  no samples']
    lines = [f'  {100.0 * total / (rate_hz * seconds):.0f} % of one core sampled; self:']
    lines += [f'  {100 * n / total:5.1f} % {f[:140]}' for f, n in own.most_common(top)]
    lines.append('  inclusive:')
    lines += [f'  {100 * n / total:5.1f} % {f[:140]}' for f, n in inclusive.most_common(top)]
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--graph', default='sim')
    parser.add_argument('--seconds', type=float, default=15.0)
    parser.add_argument('--rate', type=float, default=200.0, help='py-spy samples per second')
    parser.add_argument('--settle', type=float, default=5.0)
    parser.add_argument('--nodes', default='', help='comma-separated node names (default: all)')
    parser.add_argument('--out', type=Path, default=None, help='keep the stacks here')
    parser.add_argument('--top', type=int, default=12)
    args = parser.parse_args()
    py_spy = shutil.which('py-spy') or str(Path(sys.executable).with_name('py-spy'))
    if not Path(py_spy).exists():
        print('py-spy not found (pip install py-spy)', file=sys.stderr)
        return 2
    graph = load_graph(args.graph)
    wanted = [n for n in args.nodes.split(',') if n] or [n.name for n in graph.nodes]
    out = args.out or Path(tempfile.mkdtemp(prefix='contiro-profile-'))
    out.mkdir(parents=True, exist_ok=True)
    device_dir = Path(tempfile.mkdtemp(prefix='contiro-profile-dev-'))
    runner = GraphRunner(
        graph, out / 'logs', overrides=port_overrides([n.name for n in graph.nodes], device_dir)
    )
    samplers: dict[str, subprocess.Popen[bytes]] = {}
    try:
        runner.start()
        runner.wait_ready(90.0)
        time.sleep(args.settle)
        for name in wanted:
            samplers[name] = subprocess.Popen(
                [
                    py_spy,
                    'record',
                    '--pid',
                    str(runner.processes[name].pid),
                    '--duration',
                    str(int(args.seconds)),
                    '--rate',
                    str(int(args.rate)),
                    '--nonblocking',
                    '--format',
                    'raw',
                    '--output',
                    str(out / f'{name}.txt'),
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
            )
        for name, sampler in samplers.items():
            _, err = sampler.communicate(timeout=args.seconds + 30.0)
            if sampler.returncode != 0:
                print(f'{name}: py-spy failed: {err.decode(errors="replace")[-500:]}')
        runner.check_alive()
    finally:
        runner.stop()
        shutil.rmtree(device_dir, ignore_errors=True)
    for name in wanted:
        path = out / f'{name}.txt'
        print(f'== {name} ({path})')
        print(
            '\n'.join(summarize(path, args.seconds, args.rate, args.top) if path.exists() else [])
        )
    return 0


if __name__ == '__main__':
    sys.exit(main())
