"""The ``contiro`` command: run graphs, record and replay bags, run the demo.

contiro up GRAPH [--duration S]       start a graph (config/graphs/GRAPH.yaml)
           [--host NAME] [--peer ADDR]  ... one host's part of a split graph, its peer's address
           [--set NODE.PARAM=VALUE]     ... with a parameter overridden (repeatable)
           [--view [--view-port N]]     ... and the live view for Foxglove (ws://127.0.0.1:N)
contiro graph GRAPH                   print what a graph starts
contiro bag record OUT [TOPIC ...]    record topics (all when none) until SIGINT/SIGTERM
                 [--flush-interval S] [--verbose]
contiro bag reindex BAG               recover a bag whose recorder was killed
contiro bag play BAG [--rate R] [--topics ...] [--remap a:=b] [--loop] [--clock]
contiro bag info BAG
contiro demo                          the main job: full graph on the mock, then a report
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
import time
from datetime import datetime
from pathlib import Path

from contiro_ros_common.process import reserve_domain_id

#: same value as contiro_bringup.bag.DEFAULT_FLUSH_INTERVAL_S, which imports rclpy (slow for --help)
DEFAULT_FLUSH_INTERVAL_S = 1.0


def parse_overrides(items: list[str], node_names: list[str]) -> dict[str, dict[str, object]]:
    """``NODE.PARAM=VALUE`` items as launcher overrides; VALUE is read as YAML (``1.0`` a
    float, ``true`` a bool, ``[1, 2]`` a list, anything else a string)."""
    import yaml

    overrides: dict[str, dict[str, object]] = {}
    for item in items:
        key, sep, text = item.partition('=')
        node, dot, name = key.partition('.')
        if not sep or not dot or not node or not name:
            raise ValueError(f'--set {item!r}: expected NODE.PARAM=VALUE')
        if node not in node_names:
            raise ValueError(f'--set {item!r}: no node {node!r} (nodes: {", ".join(node_names)})')
        try:
            value = yaml.safe_load(text) if text else ''
        except yaml.YAMLError as error:
            raise ValueError(f'--set {item!r}: {error}') from None
        overrides.setdefault(node, {})[name] = value
    return overrides


def _up(args: argparse.Namespace) -> int:
    import os

    from contiro_bringup.launcher import load_graph, run_graph

    graph = load_graph(args.graph)
    if args.view:
        graph = graph.with_viewer(args.view_port, args.host)
    try:
        overrides = parse_overrides(args.set, [n.name for n in graph.nodes])
        if args.host:
            graph = graph.for_host(args.host)
    except ValueError as error:
        print(f'contiro up: {error}', file=sys.stderr)
        return 2
    if args.peer:
        # unicast discovery of the other host; loopback discovery stays as it is (launcher)
        os.environ['ROS_STATIC_PEERS'] = ';'.join(args.peer)
    log_dir = Path(args.log_dir or f'runs/{datetime.now():%Y%m%d-%H%M%S}-{graph.name}/logs')
    return run_graph(
        graph, log_dir, args.duration, echo=None if args.quiet else print, overrides=overrides
    )


def _graph(args: argparse.Namespace) -> int:
    from contiro_bringup.launcher import describe, load_graph

    for line in describe(load_graph(args.graph)):
        print(line)
    return 0


def _wait_for_signal() -> threading.Event:
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    return stop


def _bag_record(args: argparse.Namespace) -> int:
    from contiro_bringup.bag import BagRecorder

    stop = _wait_for_signal()

    def report_flush(counts: dict[str, int]) -> None:
        # One line per flush: what a SIGKILL from now on cannot lose.
        listed = ' '.join(f'{topic}={count}' for topic, count in sorted(counts.items()))
        print(f'flushed {sum(counts.values())} messages: {listed}', flush=True)

    from rosbags.rosbag2 import WriterError

    try:
        recorder = BagRecorder(
            args.output,
            topics=args.topics or None,
            storage=args.storage,
            flush_interval_s=args.flush_interval,
            on_flush=report_flush if args.verbose else None,
        )
    except WriterError as error:  # the output exists: a bag is never overwritten
        print(f'contiro bag record: {error}', file=sys.stderr)
        return 2
    print(f'recording to {args.output} (SIGINT or SIGTERM to stop)', flush=True)
    started = time.monotonic()
    while not stop.is_set():
        if args.duration is not None and time.monotonic() - started >= args.duration:
            break
        stop.wait(0.1)
    counts = recorder.close()
    for topic, count in sorted(counts.items()):
        print(f'  {topic:32s} {count:8d}')
    print(f'wrote {sum(counts.values())} messages on {len(counts)} topics to {args.output}')
    return 0


def _bag_reindex(args: argparse.Namespace) -> int:
    from contiro_bringup.bag_recover import reindex_bag

    try:
        result = reindex_bag(args.bag, force=args.force)
    except (OSError, ValueError) as error:
        print(f'contiro bag reindex: {error}', file=sys.stderr)
        return 1
    if not result.rewritten:
        print(f'{args.bag}: complete already ({result.message_count} messages), left as it is')
        return 0
    for scan in result.scans:
        state = 'complete' if scan.terminated else 'unterminated'
        print(
            f'{scan.path.name}: {state}, {scan.messages} messages in {scan.chunks} chunks, '
            f'{scan.good_bytes} of {scan.size_bytes} bytes used; stopped at: {scan.stop_reason}'
        )
    for topic, count in sorted(result.counts.items()):
        print(f'  {topic:32s} {count:8d}')
    kept = ', '.join(p.name for p in result.kept)
    print(f'rewrote {args.bag} with {result.message_count} messages (old files kept: {kept})')
    return 0


def _bag_play(args: argparse.Namespace) -> int:
    from contiro_bringup.bag import BagPlayer

    remap = dict(item.split(':=', 1) for item in args.remap)
    stop = _wait_for_signal()
    player = BagPlayer(
        args.bag,
        rate=args.rate,
        topics=args.topics or None,
        remap=remap,
        publish_clock=args.clock,
        loop=args.loop,
    )
    try:
        count = player.play(should_stop=stop.is_set, wait_for_subscribers_s=args.wait)
    finally:
        player.close()
    print(f'published {count} messages')
    return 0


def _bag_info(args: argparse.Namespace) -> int:
    from contiro_bringup.bag import bag_info
    from contiro_bringup.bag_recover import needs_reindex

    try:
        unfinished = needs_reindex(args.bag)
    except (OSError, ValueError):
        unfinished = False  # not MCAP (sqlite3) or not a bag: the reader says what is wrong
    if unfinished:
        print(
            f'{args.bag}: not closed (recorder killed?): recover it with '
            f'`contiro bag reindex {args.bag}`',
            file=sys.stderr,
        )
        return 1
    info = bag_info(args.bag)
    print(f'bag:       {info["path"]}')
    print(f'duration:  {info["duration_s"]:.3f} s')
    print(f'messages:  {info["message_count"]}')
    for topic in sorted(info['topics'].values(), key=lambda t: t.topic):
        qos = topic.qos[0] if topic.qos else None
        offered = f'{qos.reliability.name}/{qos.durability.name}/depth {qos.depth}' if qos else '-'
        print(f'  {topic.topic:32s} {topic.type_name:36s} {topic.count:8d}  {offered}')
    return 0


def _demo(args: argparse.Namespace) -> int:
    from contiro_bringup.demo import run_demo

    graph = 'sim_lockstep' if args.lockstep else args.graph
    return run_demo(duration_s=args.duration, output_root=Path(args.output), graph_name=graph)


def _non_negative(text: str) -> float:
    value = float(text)
    if not (value >= 0.0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f'must be a finite number >= 0, got {text}')
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='contiro', description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    commands = parser.add_subparsers(dest='command', required=True)

    up = commands.add_parser('up', help='start a graph, one process per node')
    up.add_argument('graph')
    up.add_argument('--duration', type=float, default=None, help='stop after S seconds')
    up.add_argument('--log-dir', default=None)
    up.add_argument('--quiet', action='store_true', help='do not echo node output')
    up.add_argument(
        '--host',
        default='',
        help="a split graph: start this host's nodes only (needs ROS_DOMAIN_ID)",
    )
    up.add_argument(
        '--peer',
        action='append',
        default=[],
        metavar='ADDR',
        help='the other host (IP or name) for DDS discovery (ROS_STATIC_PEERS); repeatable',
    )
    up.add_argument(
        '--view',
        action='store_true',
        help='also serve the live view to Foxglove (viewer_node, ws://127.0.0.1:PORT)',
    )
    up.add_argument('--view-port', type=int, default=8765, help='its port (default %(default)s)')
    up.add_argument(
        '--set',
        action='append',
        default=[],
        metavar='NODE.PARAM=VALUE',
        help='override a node parameter (VALUE as YAML); repeatable',
    )
    up.set_defaults(func=_up)

    graph = commands.add_parser('graph', help='print the nodes of a graph')
    graph.add_argument('graph')
    graph.set_defaults(func=_graph)

    bag = commands.add_parser('bag', help='rosbag2 record / play / info (MCAP)')
    verbs = bag.add_subparsers(dest='verb', required=True)
    record = verbs.add_parser('record')
    record.add_argument('output')
    record.add_argument('topics', nargs='*')
    record.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap')
    record.add_argument('--duration', type=float, default=None)
    record.add_argument(
        '--flush-interval',
        type=_non_negative,
        default=DEFAULT_FLUSH_INTERVAL_S,
        help='write out what was received every S seconds, the most a SIGKILL loses '
        '(default %(default)s; 0: only at the end)',
    )
    record.add_argument('--verbose', action='store_true', help='print a line per flush')
    record.set_defaults(func=_bag_record)
    reindex = verbs.add_parser('reindex', help='recover a bag whose recorder was killed')
    reindex.add_argument('bag')
    reindex.add_argument('--force', action='store_true', help='rewrite a complete bag too')
    reindex.set_defaults(func=_bag_reindex)
    play = verbs.add_parser('play')
    play.add_argument('bag')
    play.add_argument('--rate', type=float, default=1.0)
    play.add_argument('--topics', nargs='*', default=[])
    play.add_argument('--remap', nargs='*', default=[], help='old:=new')
    play.add_argument('--loop', action='store_true')
    play.add_argument('--clock', action='store_true', help='publish /clock from the bag')
    play.add_argument('--wait', type=float, default=2.0, help='wait for subscribers [s]')
    play.set_defaults(func=_bag_play)
    info = verbs.add_parser('info')
    info.add_argument('bag')
    info.set_defaults(func=_bag_info)

    demo = commands.add_parser('demo', help='the main job: run the mock rig and report')
    demo.add_argument(
        '--duration', type=float, default=20.0, help='seconds (of /clock on a sim-time graph)'
    )
    demo.add_argument('--output', default='runs')
    demo.add_argument('--graph', default='sim', help='graph to run (default %(default)s)')
    demo.add_argument(
        '--lockstep',
        action='store_true',
        help='run the sim_lockstep graph: the mock waits for every control cycle',
    )
    demo.set_defaults(func=_demo)
    return parser


def main(argv: list[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    # A command that talks DDS holds its own domain unless the caller chose one.
    import os

    if getattr(args, 'host', '') and 'ROS_DOMAIN_ID' not in os.environ:
        # each host would take a free domain of its own, and the halves would never meet
        print(
            'contiro up --host: set ROS_DOMAIN_ID (the same value on every host of the graph)',
            file=sys.stderr,
        )
        sys.exit(2)
    if 'ROS_DOMAIN_ID' not in os.environ:
        reservation = reserve_domain_id()
        os.environ['ROS_DOMAIN_ID'] = str(reservation.domain_id)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    sys.exit(args.func(args))


if __name__ == '__main__':
    main()
