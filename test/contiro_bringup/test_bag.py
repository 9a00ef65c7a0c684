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


REPLAY_BAG = Path(__file__).resolve().parents[1] / 'data' / 'replay_bag'


def _recorded_camera_points() -> list[tuple[str, tuple[float, float, float]]]:
    """The shipped bag's /camera/obstacles as it was written (PointStamped, id in frame_id),
    read with rosbags' own typestore, independent of contiro's reader."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    out = []
    with Reader(REPLAY_BAG) as reader:
        (connection,) = [c for c in reader.connections if c.topic == '/camera/obstacles']
        assert connection.msgtype == 'geometry_msgs/msg/PointStamped', 'a bag from before 2026-12'
        for c, _, data in reader.messages(connections=[connection]):
            m = typestore.deserialize_cdr(data, c.msgtype)
            out.append((m.header.frame_id, (m.point.x, m.point.y, m.point.z)))
    return out


def test_a_bag_from_before_the_camera_format_change_reads_in_todays_format() -> None:
    from contiro_bringup.bag import read_messages

    recorded = _recorded_camera_points()
    read = read_messages(REPLAY_BAG, topics=['/camera/obstacles'])
    assert len(read) == len(recorded) > 100
    for (_, _, message), (obstacle_id, xyz) in zip(read, recorded, strict=True):
        assert type(message).__name__ == 'TransformStamped'
        assert message.header.frame_id == 'world'
        assert message.child_frame_id == obstacle_id
        t = message.transform.translation
        assert (t.x, t.y, t.z) == xyz
        assert message.transform.rotation.w == 1.0
    assert {i for i, _ in recorded} == {'static_0', 'slider_0'}


@pytest.mark.ros
def test_a_bag_from_before_the_camera_format_change_plays_in_todays_format(probe) -> None:
    from geometry_msgs.msg import TransformStamped

    from contiro_bringup.bag import BagPlayer

    recorded = _recorded_camera_points()[:60]
    played = probe.record('/camera/obstacles', TransformStamped)
    player = BagPlayer(REPLAY_BAG, rate=4.0, topics=['/camera/obstacles'])
    try:
        player.play(should_stop=lambda: player.published >= 60, wait_for_subscribers_s=10.0)
    finally:
        player.close()
    assert wait_until(lambda: played.count() >= 60, timeout_s=5.0), played.count()
    got = [
        (
            m.child_frame_id,
            (m.transform.translation.x, m.transform.translation.y, m.transform.translation.z),
        )
        for m in played.snapshot()[0]
    ]
    assert got[:60] == recorded
    assert {m.header.frame_id for m in played.snapshot()[0]} == {'world'}
