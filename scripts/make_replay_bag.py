#!/usr/bin/env python3
"""Record the replay-regression bag (test/data/replay_bag) from the mock rig.

Regenerate with::

    cd /work/main && .venv/bin/python scripts/make_replay_bag.py            # ~30 s
    .venv/bin/python scripts/make_replay_bag.py --duration 8 --output /tmp/bag

What it does (config/graphs/sim_topics.yaml, everything seeded: mock ``seed``, replanner
``seed``):

1. starts observer, replanner and controller first, so every recorded topic already exists
   (the nodes subscribe to the sensor topics) and the recorder is matched before any data flows;
2. starts the recorder on the sensor inputs (/servo/joint_states, /encoders/joint_states,
   /tip/imu, /tip/range, /camera/obstacles) and the node outputs (/arm/state,
   /obstacles/odom, /planner/reference, /servo/command), then the mock;
3. after ``duration`` seconds of estimates it stops, and keeps only the window that starts with
   the sensor sample the observer's first /arm/state was computed from (its stamp).

Why the window starts there and not "once the arm moves": every node of the replay must start
from the same initial conditions as in the recording. The observer's arm differentiator starts
at its first sample, the replanner anchors its task at its first /arm/state + ``start_delay_s``
(then blends from that pose over ``blend_s``), and the controller starts with a bumpless blend
from its first state. A bag cut mid-task would make the replayed replanner start the task anew.
With the default 8 s the arm holds for 1 s (``start_delay_s``), blends onto the O path for 3 s
and follows it for 4 s.

The recording is closed-loop against wall-clock timing, so a regenerated bag is not bit-equal to
the shipped one (noise is seeded; scheduling is not); the regression compares a replay with the
bag it was given, so any fresh bag is as good.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_OUTPUT = REPO / 'test' / 'data' / 'replay_bag'


def record_once(args: argparse.Namespace, attempt: int) -> str | None:
    """One recording; the trimmed bag in ``args.output``, or None if it has to be redone."""
    from contiro_bringup.bag import BagRecorder
    from contiro_bringup.launcher import Graph, GraphRunner, NodeDied, load_graph
    from contiro_bringup.replay import INPUT_TOPICS, OUTPUT_TOPICS, trim_to_first_state

    graph = load_graph('sim_topics')
    mock = Graph(f'{graph.name}_mock', tuple(n for n in graph.nodes if n.name == 'mock_hardware'))
    nodes = Graph(f'{graph.name}_nodes', tuple(n for n in graph.nodes if n.name != 'mock_hardware'))
    topics = list(INPUT_TOPICS) + list(OUTPUT_TOPICS)
    work = Path(tempfile.mkdtemp(prefix='contiro-replay-bag-'))
    overrides = {
        'mock_hardware': {'seed': args.seed, 'device_dir': str(work / 'dev')},
        'replanner': {'seed': args.seed},
    }
    node_runner = GraphRunner(nodes, work / 'logs', overrides=overrides)
    mock_runner = GraphRunner(mock, work / 'logs', overrides=overrides)
    recorder = None
    failed = False
    try:
        node_runner.start()
        node_runner.wait_ready(timeout_s=60.0)
        recorder = BagRecorder(work / 'raw', topics=topics)
        deadline = time.monotonic() + 20.0
        while set(recorder.counts) != set(topics):
            if time.monotonic() > deadline:
                missing = sorted(set(topics) - set(recorder.counts))
                raise TimeoutError(f'recorder never saw {missing}')
            node_runner.check_alive()
            time.sleep(0.1)
        time.sleep(2.0)  # let the recorder's subscriptions match the nodes' publishers
        mock_runner.start()
        mock_runner.wait_ready(timeout_s=60.0)
        deadline = time.monotonic() + 30.0
        while recorder.counts['/arm/state'] == 0:
            if time.monotonic() > deadline:
                raise TimeoutError('no /arm/state from the observer')
            time.sleep(0.05)
        started = time.monotonic()
        while time.monotonic() - started < args.duration + 1.0:
            node_runner.check_alive()
            mock_runner.check_alive()
            time.sleep(0.1)
    except (NodeDied, TimeoutError) as error:
        print(f'[make_replay_bag] {error}', file=sys.stderr)
        if isinstance(error, NodeDied):
            print(error.tail, file=sys.stderr)
        failed = True
    finally:
        counts = recorder.close() if recorder is not None else {}
        node_runner.stop()
        mock_runner.stop()
    if failed:
        print(f'[make_replay_bag] attempt {attempt} failed; logs in {work}', file=sys.stderr)
        return None
    print(f'[make_replay_bag] attempt {attempt}: recorded {counts}')
    if args.output.exists():
        shutil.rmtree(args.output)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    try:
        window = trim_to_first_state(work / 'raw', args.output, args.duration, require_exact=True)
    except ValueError as error:
        print(f'[make_replay_bag] attempt {attempt}: {error}; recording again', file=sys.stderr)
        shutil.rmtree(args.output, ignore_errors=True)
        return None
    finally:
        if args.keep_work:
            print(f'[make_replay_bag] raw recording and logs kept in {work}')
        else:
            shutil.rmtree(work, ignore_errors=True)
    return window


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--output', type=Path, default=DEFAULT_OUTPUT)
    parser.add_argument('--duration', type=float, default=8.0, help='bag length [s]')
    parser.add_argument('--seed', type=int, default=0, help='mock noise and planner seed')
    parser.add_argument('--keep-work', action='store_true', help='keep the raw bag and logs')
    parser.add_argument('--attempts', type=int, default=5, help='retries if the start was missed')
    args = parser.parse_args(argv)

    import os

    from contiro_ros_common.process import reserve_domain_id

    reservation = reserve_domain_id()
    os.environ['ROS_DOMAIN_ID'] = str(reservation.domain_id)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.pop('ROS_LOCALHOST_ONLY', None)

    from contiro_bringup.bag import bag_info

    for attempt in range(1, args.attempts + 1):
        window = record_once(args, attempt)
        if window is not None:
            break
    else:
        reservation.release()
        print(f'[make_replay_bag] no usable recording in {args.attempts} attempts', file=sys.stderr)
        return 1
    reservation.release()
    info = bag_info(args.output)
    size = sum(p.stat().st_size for p in args.output.iterdir())
    print(
        f'[make_replay_bag] {args.output}: {info["duration_s"]:.2f} s, '
        f'{info["message_count"]} messages, {size / 1024:.0f} KiB; {window}'
    )
    for name, topic in sorted(info['topics'].items()):
        print(f'  {name:28s} {topic.count:6d}  {topic.type_name}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
