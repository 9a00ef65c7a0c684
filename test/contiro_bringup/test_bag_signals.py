"""Issue 13 case 8: ``contiro bag record`` stopped by SIGTERM / SIGINT and killed by SIGKILL.

Real processes: a talker (this file run as a script) publishes numbered messages at 100 Hz
(JointState) and 20 Hz (PointStamped), stamped with the wall clock at publication; a
``contiro bag record --verbose`` process records them and prints a line per flush.

- SIGTERM / SIGINT: exit 0, the MCAP file has its footer, ``metadata.yaml`` is there, rosbags'
  reader and the independent ``mcap`` reader see the counts the recorder printed, numbers run
  without a gap up to the stop.
- SIGKILL: the file is left unterminated; ``contiro bag reindex`` rewrites it; the bag then
  holds at least what the recorder's last flush line counted, numbers without gaps or
  repeats, receive stamps in order, and the newest message is at most ``flush interval +
  1 s`` older than the kill (the measured loss is printed).
"""

from __future__ import annotations

import re
import signal
import sys
import time
from pathlib import Path

import pytest
import yaml

from contiro_ros_common.process import wait_until

JOINT_TOPIC = '/bagtest/joint_states'
POINT_TOPIC = '/bagtest/point'
RATES_HZ = {JOINT_TOPIC: 100.0, POINT_TOPIC: 20.0}
FLUSH_INTERVAL_S = 1.0
#: Allowance on top of the flush interval for the recorder's reception lag and the flush
#: thread's scheduling on a loaded 2-core machine. A recorder that does not flush loses the
#: whole recording (>= 3 flush intervals here) and fails this bound and the count check.
LAG_ALLOWANCE_S = 1.0
_FLUSH_LINE = re.compile(r'^flushed (\d+) messages:(.*)$')


def _talker(rates: dict[str, float]) -> None:
    """Publish numbered messages on each topic at its rate until SIGINT."""
    import rclpy
    from geometry_msgs.msg import PointStamped
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = rclpy.create_node('bag_signal_talker')
    # Reliable with a deep history: the recorder can fall behind without a gap in the numbers.
    qos = QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE
    )
    publishers = {
        topic: node.create_publisher(
            JointState if topic.endswith('joint_states') else PointStamped, topic, qos
        )
        for topic in rates
    }
    numbers = dict.fromkeys(rates, 0)
    due = {topic: time.monotonic() for topic in rates}
    print('talking', flush=True)
    while rclpy.ok():
        now = time.monotonic()
        for topic, rate in rates.items():
            if now < due[topic]:
                continue
            due[topic] += 1.0 / rate
            numbers[topic] += 1
            stamp_ns = time.time_ns()
            if topic.endswith('joint_states'):
                message = JointState(name=['number'], position=[float(numbers[topic])])
            else:
                message = PointStamped()
                message.point.x = float(numbers[topic])
            message.header.stamp.sec, message.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
            publishers[topic].publish(message)
        time.sleep(max(0.0, min(due.values()) - time.monotonic()))
    rclpy.try_shutdown()


def _number(message: object) -> int:
    position = getattr(message, 'position', None)
    if position is not None:
        return int(position[0])
    return int(message.point.x)  # type: ignore[attr-defined]


def _stamp_s(message: object) -> float:
    stamp = message.header.stamp  # type: ignore[attr-defined]
    return float(stamp.sec + 1e-9 * stamp.nanosec)


def _flush_lines(output: str) -> list[dict[str, int]]:
    flushes = []
    for line in output.splitlines():
        match = _FLUSH_LINE.match(line.strip())
        if match:
            counts = dict(item.split('=') for item in match.group(2).split())
            flushes.append({topic: int(count) for topic, count in counts.items()})
    return flushes


def _start(launcher, bag: Path, flush_interval_s: float = FLUSH_INTERVAL_S) -> tuple:
    talker = launcher.start('talker', '', command=[sys.executable, __file__, 'talk'])
    contiro = str(Path(sys.executable).with_name('contiro'))
    recorder = launcher.start(
        'recorder',
        '',
        command=[
            contiro,
            'bag',
            'record',
            str(bag),
            *RATES_HZ,
            '--flush-interval',
            str(flush_interval_s),
            '--verbose',
        ],
    )

    # Recording for real: three flushes with messages on every topic (>= 3 s of data).
    def recording() -> bool:
        flushes = _flush_lines(recorder.output())
        return len(flushes) >= 3 and all(flushes[-1].get(t, 0) > 0 for t in RATES_HZ)

    assert wait_until(recording, timeout_s=60.0), recorder.output()[-2000:]
    return talker, recorder


def _by_topic(bag: Path) -> dict[str, list[tuple[int, object]]]:
    from contiro_bringup.bag import read_messages

    out: dict[str, list[tuple[int, object]]] = {t: [] for t in RATES_HZ}
    for topic, stamp_ns, message in read_messages(bag):
        out[topic].append((stamp_ns, message))
    return out


def _check_sequences(messages: dict[str, list[tuple[int, object]]]) -> None:
    for topic, items in messages.items():
        numbers = [_number(m) for _, m in items]
        assert numbers, f'{topic}: nothing recorded'
        # every number from the first received one on, once, in order
        assert numbers == list(range(numbers[0], numbers[0] + len(numbers))), topic
        receive = [stamp for stamp, _ in items]
        assert receive == sorted(receive), f'{topic}: receive stamps out of order'
        sent = [_stamp_s(m) for _, m in items]
        assert sent == sorted(sent), f'{topic}: publication stamps out of order'


def _independent_counts(mcap_file: Path) -> dict[str, int]:
    """Per-topic counts by the ``mcap`` package's reader."""
    from mcap.reader import make_reader  # the reference MCAP library (requirements.txt)

    counts: dict[str, int] = {}
    with mcap_file.open('rb') as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        for _, channel, _ in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        assert summary.statistics.message_count == sum(counts.values())
    return counts


@pytest.mark.ros
@pytest.mark.parametrize('signum', [signal.SIGTERM, signal.SIGINT], ids=['SIGTERM', 'SIGINT'])
def test_a_stopped_recorder_leaves_a_complete_bag(launcher, tmp_path: Path, signum: int) -> None:
    from contiro_bringup.bag import bag_info
    from contiro_bringup.bag_recover import is_terminated, needs_reindex

    bag = tmp_path / 'stopped'
    _talker_process, recorder = _start(launcher, bag)
    stopped_at = time.time()
    recorder.signal(signum)
    code = recorder.wait(timeout_s=20.0)
    output = recorder.output()
    assert code == 0, output[-2000:]

    printed = {
        topic: int(count)
        for topic, count in re.findall(r'^\s+(/\S+)\s+(\d+)$', output, flags=re.MULTILINE)
    }
    total = re.search(r'^wrote (\d+) messages on (\d+) topics', output, flags=re.MULTILINE)
    assert total is not None, output[-2000:]
    assert set(printed) == set(RATES_HZ)
    assert int(total.group(1)) == sum(printed.values())

    (mcap_file,) = bag.glob('*.mcap')
    assert is_terminated(mcap_file)
    assert not needs_reindex(bag)
    metadata = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    in_metadata = {
        t['topic_metadata']['name']: t['message_count']
        for t in metadata['topics_with_message_count']
    }
    assert in_metadata == printed
    info = bag_info(bag)
    assert {t: topic.count for t, topic in info['topics'].items()} == printed
    independent = _independent_counts(mcap_file)
    assert independent == printed

    messages = _by_topic(bag)
    assert {t: len(items) for t, items in messages.items()} == printed
    _check_sequences(messages)
    tails = {t: stopped_at - _stamp_s(items[-1][1]) for t, items in messages.items()}
    print(
        f'\n{signal.Signals(signum).name}: exit {code}, {sum(printed.values())} messages '
        f'{printed}; newest message {max(tails.values()):.3f} s before the signal; '
        'the mcap reader agrees'
    )
    # The recording runs up to the signal (the counts above show that all of it is written).
    assert max(tails.values()) <= LAG_ALLOWANCE_S, tails


@pytest.mark.ros
@pytest.mark.parametrize('kill_after', [0.5, 0.9], ids=['mid-interval', 'just-before-a-flush'])
def test_a_killed_recorder_loses_at_most_the_last_flush_interval(
    launcher, tmp_path: Path, kill_after: float
) -> None:
    from contiro_bringup.bag import bag_info
    from contiro_bringup.bag_recover import is_terminated, needs_reindex

    bag = tmp_path / 'killed'
    _talker_process, recorder = _start(launcher, bag)
    # Kill a while after a flush line, so there is unflushed data to lose (0.9: the worst case).
    seen = len(_flush_lines(recorder.output()))
    assert wait_until(lambda: len(_flush_lines(recorder.output())) > seen, timeout_s=10.0)
    time.sleep(kill_after * FLUSH_INTERVAL_S)
    killed_at = time.time()
    recorder.signal(signal.SIGKILL)
    assert recorder.wait(timeout_s=10.0) == -signal.SIGKILL
    last_flush = _flush_lines(recorder.output())[-1]

    (mcap_file,) = bag.glob('*.mcap')
    assert not (bag / 'metadata.yaml').exists()
    assert not is_terminated(mcap_file)
    assert needs_reindex(bag)
    killed_size = mcap_file.stat().st_size

    contiro = str(Path(sys.executable).with_name('contiro'))
    reindex = launcher.start('reindex', '', command=[contiro, 'bag', 'reindex', str(bag)])
    assert reindex.wait(timeout_s=60.0) == 0, reindex.output()
    print('\n' + reindex.output().strip())
    assert not needs_reindex(bag)
    assert (bag / f'{mcap_file.name}.unterminated').stat().st_size == killed_size

    info = bag_info(bag)
    recovered = {t: topic.count for t, topic in info['topics'].items()}
    for topic in RATES_HZ:
        # everything the last flush line counted is there (it may hold a little more:
        # the line is printed after the flush)
        assert recovered.get(topic, 0) >= last_flush[topic], (topic, recovered, last_flush)
    independent = _independent_counts(next(bag.glob('*.mcap')))
    assert independent == recovered
    messages = _by_topic(bag)
    assert {t: len(items) for t, items in messages.items()} == recovered
    _check_sequences(messages)

    losses_s = {t: killed_at - _stamp_s(items[-1][1]) for t, items in messages.items()}
    lost = {t: round(losses_s[t] * RATES_HZ[t]) for t in RATES_HZ}
    print(
        f'SIGKILL {kill_after * FLUSH_INTERVAL_S:.1f} s after a flush line '
        f'(interval {FLUSH_INTERVAL_S} s): '
        f'recovered {recovered}, last flush line {last_flush}; newest recovered message '
        + ', '.join(f'{t} {losses_s[t]:.3f} s (~{lost[t]} msgs)' for t in RATES_HZ)
        + ' older than the kill'
    )
    assert max(losses_s.values()) <= FLUSH_INTERVAL_S + LAG_ALLOWANCE_S, losses_s


if __name__ == '__main__':
    if sys.argv[1:2] == ['talk']:
        rates = dict(RATES_HZ)
        for spec in sys.argv[2:]:  # extra topic=rate_hz pairs (the recorder bench)
            topic, rate = spec.split('=')
            rates[topic] = float(rate)
        try:
            _talker(rates)
        except KeyboardInterrupt:  # the launcher's SIGINT: a normal stop
            pass
