"""rosbag2 record -> info -> play round trip against real node processes."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest
import yaml

from contiro_ros_common.process import wait_until

SMOKE = Path(__file__).resolve().parents[1] / 'support' / 'smoke_nodes.py'


@pytest.mark.ros
def test_record_info_play_round_trip(launcher, probe, tmp_path: Path) -> None:
    from std_msgs.msg import String

    from contiro_bringup.bag import BagPlayer, BagRecorder, bag_info, read_messages

    bag_path = tmp_path / 'chatter_bag'
    recorder = BagRecorder(bag_path, topics=['/smoke/chatter'])
    launcher.start('talker', '', command=[sys.executable, str(SMOKE), 'talker'])
    assert wait_until(lambda: recorder.counts.get('/smoke/chatter', 0) >= 10, timeout_s=20.0)
    launcher.stop_all()
    counts = recorder.close()
    assert counts['/smoke/chatter'] >= 10

    metadata = yaml.safe_load((bag_path / 'metadata.yaml').read_text())
    info = metadata['rosbag2_bagfile_information']
    assert info['version'] == 9
    assert info['storage_identifier'] == 'mcap'
    assert info['ros_distro'] == 'jazzy'  # as rosbag2 on Jazzy writes it (bag_format)
    (topic,) = info['topics_with_message_count']
    assert topic['topic_metadata']['type'] == 'std_msgs/msg/String'
    assert topic['topic_metadata']['offered_qos_profiles'], 'QoS offers must be recorded'
    assert topic['message_count'] == counts['/smoke/chatter']

    summary = bag_info(bag_path)
    assert summary['message_count'] == counts['/smoke/chatter']
    recorded = [m.data for _, _, m in read_messages(bag_path)]
    # every message up to the stop is in the bag, in order, none twice
    numbers = [int(text.split()[1]) for text in recorded]
    assert numbers == sorted(set(numbers))

    replay = probe.record('/replayed/chatter', String)
    player = BagPlayer(bag_path, rate=4.0, remap={'/smoke/chatter': '/replayed/chatter'})
    started = time.monotonic()
    try:
        published = player.play(wait_for_subscribers_s=10.0)
    finally:
        player.close()
    assert published == len(recorded)
    wait_until(lambda: replay.count() >= len(recorded), timeout_s=5.0)
    got = [m.data for m in replay.snapshot()[0]]
    assert got == recorded
    span_s = summary['duration_s']
    assert time.monotonic() - started >= span_s / 4.0  # paced at rate 4, not dumped at once


@pytest.mark.parametrize('topic', ['/servo/command', '/tip/imu', '/obstacles/odom', '/estop'])
def test_the_recorder_matches_each_topic_but_keeps_a_deep_history(topic: str) -> None:
    from contiro_bringup.bag import RECORDING_DEPTH, recording_qos
    from contiro_ros_common.qos import qos_for_topic

    offered = qos_for_topic(topic)
    recorded = recording_qos(offered)
    assert recorded.reliability == offered.reliability
    assert recorded.durability == offered.durability
    assert recorded.depth == max(offered.depth, RECORDING_DEPTH) >= 500
