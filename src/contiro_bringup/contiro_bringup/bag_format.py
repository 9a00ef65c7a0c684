"""What makes a contiro bag read as one rosbag2 itself wrote on Jazzy (issue 18).

``rosbags`` writes a correct rosbag2 (version 9) bag; two fields still tell a reader it did not
come from rosbag2:

* ``ros_distro`` in ``metadata.yaml`` (and in the copy of it the MCAP file carries as its
  ``rosbag2`` metadata record) says ``rosbags``; rosbag2 writes the distribution it runs on;
* each MCAP channel's user data has only ``offered_qos_profiles``; rosbag2's MCAP storage on
  Jazzy also records ``topic_type_hash``, the type's RIHS01 hash, which ``ros2 bag`` and other
  readers use to match a channel with a type without recomputing it.

:func:`open_writer` returns a ``rosbags`` writer with both filled in; the recorder
(:mod:`contiro_bringup.bag`) and the reindexer (:mod:`contiro_bringup.bag_recover`) write
through it. ROS-free.
"""

from __future__ import annotations

from collections.abc import Mapping
from io import BytesIO
from pathlib import Path
from types import MappingProxyType
from typing import Any, ClassVar

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import Channel, McapWriter, write_channel, write_string

#: The distribution the bags are written for (the wheels the graph runs on are Jazzy's).
ROS_DISTRO = 'jazzy'
_ROSBAGS_DISTRO_LINE = 'ros_distro: rosbags'


class _JazzyMcapWriter(McapWriter):
    """MCAP storage whose channels carry ``topic_type_hash`` and whose embedded metadata names
    :data:`ROS_DISTRO`."""

    def add_connection(self, connection: Any, offered_qos_profiles: str) -> None:
        user_data = BytesIO()
        for key, value in (
            ('offered_qos_profiles', offered_qos_profiles),
            ('topic_type_hash', str(connection.digest)),
        ):
            write_string(user_data, key)
            write_string(user_data, value)
        channel = Channel(
            connection.id,
            connection.msgtype,
            connection.topic,
            connection.ext.serialization_format,
            user_data.getvalue(),
        )
        self.channels.append(channel)
        self.channel_stats[connection.id] = 0
        write_channel(self.chunk.bio, channel, self.schemas)

    def close(self, version: int, metadata: str) -> None:
        super().close(version, _with_distro(metadata))


class _JazzyWriter(Writer):
    """``rosbags``' rosbag2 writer with the MCAP storage above; ``metadata.yaml`` names
    :data:`ROS_DISTRO`."""

    STORAGE_PLUGINS: ClassVar[Mapping[StoragePlugin, Any]] = MappingProxyType(
        {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: _JazzyMcapWriter}
    )

    def close(self) -> None:
        super().close()
        if self.metapath.exists():
            text = self.metapath.read_text(encoding='utf-8')
            self.metapath.write_text(_with_distro(text), encoding='utf-8')


def _with_distro(metadata_yaml: str) -> str:
    if _ROSBAGS_DISTRO_LINE not in metadata_yaml:
        raise ValueError(f'no {_ROSBAGS_DISTRO_LINE!r} in the metadata rosbags wrote')
    return metadata_yaml.replace(_ROSBAGS_DISTRO_LINE, f'ros_distro: {ROS_DISTRO}')


def open_writer(path: str | Path, storage_plugin: StoragePlugin = StoragePlugin.MCAP) -> Writer:
    """A new rosbag2 (version 9) bag at ``path``, opened for writing."""
    writer = _JazzyWriter(Path(path), version=9, storage_plugin=storage_plugin)
    writer.open()
    return writer
