"""contiro_bringup.bag_format: bags read as rosbag2 on Jazzy wrote them: ``ros_distro: jazzy``
in metadata.yaml and in the MCAP's own copy of it, ``topic_type_hash`` on every channel, the
rest as rosbags writes it. Checked with the reference MCAP library as well as with rosbags."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from contiro_bringup.bag_format import ROS_DISTRO, open_writer

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
NEVER = QosTime(sec=0, nsec=0)
LATCHED = Qos(
    QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
    NEVER, NEVER, QosLiveliness.AUTOMATIC, NEVER, False,
)  # fmt: skip


def _write(path: Path) -> list[bytes]:
    string = TYPESTORE.types['std_msgs/msg/String']
    writer = open_writer(path)
    connection = writer.add_connection(
        '/t/text', 'std_msgs/msg/String', typestore=TYPESTORE, offered_qos_profiles=[LATCHED]
    )
    written = []
    for i in range(3):
        data = bytes(TYPESTORE.serialize_cdr(string(data=f'm{i}'), 'std_msgs/msg/String'))
        writer.write(connection, 1_000_000_000 + i, data)
        written.append(data)
    writer.close()
    return written


def test_a_bag_names_jazzy_and_each_channel_its_type_hash(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    bag = tmp_path / 'bag'
    written = _write(bag)
    type_hash = TYPESTORE.hash_rihs01('std_msgs/msg/String')
    assert type_hash.startswith('RIHS01_')

    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['ros_distro'] == ROS_DISTRO == 'jazzy'
    (topic,) = info['topics_with_message_count']
    assert topic['topic_metadata']['type_description_hash'] == type_hash

    (mcap_file,) = bag.glob('*.mcap')
    with mcap_file.open('rb') as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None
        (channel,) = summary.channels.values()
        assert channel.metadata['topic_type_hash'] == type_hash
        assert 'transient_local' in channel.metadata['offered_qos_profiles'].replace(' ', '_')
        records = {m.name: m.metadata for m in reader.iter_metadata()}
    assert f'ros_distro: {ROS_DISTRO}' in records['rosbag2']['serialized_metadata']
    assert 'rosbags' not in records['rosbag2']['serialized_metadata'].split('ros_distro:')[1]

    with Reader(bag) as bag_reader:
        (connection,) = bag_reader.connections
        assert connection.digest == type_hash
        (offer,) = connection.ext.offered_qos_profiles
        assert offer.durability == QosDurability.TRANSIENT_LOCAL
        assert [bytes(d) for _, _, d in bag_reader.messages()] == written


def test_a_bag_that_exists_is_never_overwritten(tmp_path: Path) -> None:
    from rosbags.rosbag2 import WriterError

    bag = tmp_path / 'bag'
    _write(bag)
    with pytest.raises(WriterError, match='exists'):
        open_writer(bag)
