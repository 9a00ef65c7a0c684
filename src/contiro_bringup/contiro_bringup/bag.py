"""rosbag2 record, play and info on top of ``rosbags`` (MCAP) and rclpy raw messages.

There is no ``ros2 bag`` on these machines; these tools write the same format it reads: an
MCAP file plus ``metadata.yaml`` (rosbag2 version 9), ``pkg/msg/Type`` names, message
definitions from the Jazzy type store, and ``offered_qos_profiles`` on every topic so that
``ros2 bag play`` and Foxglove reproduce the original QoS (a latched /estop stays latched).

Stopping the recorder
---------------------
SIGTERM or SIGINT to ``contiro bag record`` (or ``BagRecorder.close()``): the recorder stops
taking messages, writes every message it took, closes the MCAP file (summary, footer) and
writes ``metadata.yaml``; the process exits 0 and the bag is complete. The counts it prints
are the counts in the bag.

SIGKILL (or a crash): nothing runs at the end, so the MCAP file has no summary and no footer
and there is no ``metadata.yaml``. ``rosbags``' MCAP writer keeps the open chunk in memory
until it reaches 1 MiB (about 2.5 s of the full graph's topics, minutes for a few slow ones),
so the recorder closes the chunk and hands it to the operating system every
``flush_interval_s`` (default :data:`DEFAULT_FLUSH_INTERVAL_S` = 1 s; ``--flush-interval`` on
the command line). The page cache keeps written data when the process dies, so after a kill
the file holds every message up to the last flush, as complete chunks, followed by at most
one cut chunk. ``contiro bag reindex BAG`` (:mod:`contiro_bringup.bag_recover`) reads the
records in order, stops at the first cut or corrupt one, and rewrites the bag (MCAP with
summary + ``metadata.yaml``) from the complete chunks; the killed file is kept beside it as
``*.mcap.unterminated``. Worst case lost: the messages received during the last
``flush_interval_s`` (plus any still queued in the middleware). A power cut or kernel crash
is not covered (no fsync).

Measured (``test/contiro_bringup/test_bag_signals.py``, 100 Hz + 20 Hz talker, 1 s interval,
busy 2-core machine): after SIGKILL the recovered bag held every message the last flush counted,
without gaps, and its newest message was 0.51-0.59 s older than a kill 0.5 s after a flush,
0.91-0.94 s for a kill 0.9 s after one. A flush costs ~0.7 ms (median) per second of the full
graph's traffic; the recorder's CPU at the graph's rates was 7.0 % of a core with the 1 s
flush and 6.7 % without (within the run-to-run spread, load ~5.5).
"""

from __future__ import annotations

import importlib
import math
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rclpy
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Reader, StoragePlugin
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock

from contiro_bringup.bag_format import open_writer
from contiro_ros_common.node_main import make_executor, spin_until_shutdown
from contiro_ros_common.qos import qos_for_topic

_TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
_ZERO = QosTime(sec=0, nsec=0)


def legacy_upgrades() -> dict[tuple[str, str], tuple[str, Callable[[Any], Any]]]:
    """(topic, recorded type) -> (the type the graph uses now, a function that converts).

    A topic whose message format changed since a bag was recorded is read and played in
    today's format, so bags from before the change still replay (test/data/replay_bag is one).
    """
    from contiro_ros_common.conversions import obstacle_detection_from_point

    return {
        # 2026-12: the obstacle id moved from header.frame_id to child_frame_id (REP 105).
        ('/camera/obstacles', 'geometry_msgs/msg/PointStamped'): (
            'geometry_msgs/msg/TransformStamped',
            obstacle_detection_from_point,
        ),
    }


def message_class(type_name: str) -> Any:
    """``sensor_msgs/msg/Imu`` -> the rclpy message class."""
    package, kind, name = type_name.split('/')
    return getattr(importlib.import_module(f'{package}.{kind}'), name)


def to_bag_qos(profile: QoSProfile) -> Qos:
    """rclpy QoS -> the rosbag2 metadata record of it."""
    return Qos(
        history=QosHistory.KEEP_ALL
        if profile.history == HistoryPolicy.KEEP_ALL
        else QosHistory.KEEP_LAST,
        depth=int(profile.depth),
        reliability=QosReliability.BEST_EFFORT
        if profile.reliability == ReliabilityPolicy.BEST_EFFORT
        else QosReliability.RELIABLE,
        durability=QosDurability.TRANSIENT_LOCAL
        if profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
        else QosDurability.VOLATILE,
        deadline=_ZERO,
        lifespan=_ZERO,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=_ZERO,
        avoid_ros_namespace_conventions=False,
    )


def from_bag_qos(records: Iterable[Qos], topic: str) -> QoSProfile:
    """The QoS a player offers: the first recorded offer, or the graph's profile for the topic."""
    for record in records:
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=max(1, int(record.depth)),
            reliability=ReliabilityPolicy.BEST_EFFORT
            if record.reliability == QosReliability.BEST_EFFORT
            else ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL
            if record.durability == QosDurability.TRANSIENT_LOCAL
            else DurabilityPolicy.VOLATILE,
        )
    return qos_for_topic(topic)


#: How often the recorder hands what it received to the operating system [s]: the most a
#: SIGKILL of the recorder loses (module docstring).
DEFAULT_FLUSH_INTERVAL_S = 1.0


class BagRecorder:
    """Records topics of a live graph, as serialized CDR with receive stamps, into one bag.

    ``topics`` may name topics that do not exist yet: they are subscribed when they appear.
    Pass ``None`` to record every topic. Each message is written from its callback, so what
    was received before ``close()`` is in the bag. Every ``flush_interval_s`` (``None`` or 0:
    only at close) the open chunk is closed and written out, so a killed recorder leaves a
    file that ``contiro bag reindex`` recovers up to that flush; ``on_flush`` is then called
    with the per-topic counts written so far.
    """

    def __init__(
        self,
        output: str | Path,
        topics: Iterable[str] | None = None,
        storage: str = 'mcap',
        node_name: str = 'contiro_bag_recorder',
        flush_interval_s: float | None = DEFAULT_FLUSH_INTERVAL_S,
        on_flush: Callable[[dict[str, int]], None] | None = None,
    ) -> None:
        if flush_interval_s is not None and not 0.0 <= flush_interval_s < math.inf:
            raise ValueError(f'flush_interval_s must be finite and >= 0 s, got {flush_interval_s}')
        plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
        self.path = Path(output)
        self._writer = open_writer(self.path, plugin)
        self._wanted = set(topics) if topics is not None else None
        self._lock = threading.Lock()
        self._connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        #: per-topic counts as of the last flush: what a SIGKILL from now on cannot lose
        self.flushed: dict[str, int] = {}
        self.flushes = 0
        self._on_flush = on_flush
        self._closed = False
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(node_name, context=self.context)
        self._executor = make_executor(context=self.context)
        self._executor.add_node(self.node)
        self._discover()
        self.node.create_timer(0.2, self._discover)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()
        self._stop_flushing = threading.Event()
        self._flusher: threading.Thread | None = None
        if flush_interval_s:
            # Its own thread, not an executor timer: a flood of callbacks does not delay it.
            self._flusher = threading.Thread(
                target=self._flush_every, args=(flush_interval_s,), daemon=True
            )
            self._flusher.start()

    def _spin(self) -> None:
        try:
            spin_until_shutdown(self._executor, self.context)
        except Exception:  # context shut down while closing
            pass

    def _flush_every(self, interval_s: float) -> None:
        while not self._stop_flushing.wait(interval_s):
            try:
                self.flush()
            except OSError as error:  # e.g. disk full: keep recording, try again next time
                self.node.get_logger().error(f'bag flush failed: {error}')

    def flush(self) -> dict[str, int]:
        """Write out everything received so far (closes the open MCAP chunk); returns counts."""
        with self._lock:
            if self._closed:
                return dict(self.flushed)
            storage = self._writer.storage
            if isinstance(storage, McapWriter):
                # rosbags 0.11 keeps the open chunk in a BytesIO until 1 MiB; a chunk without
                # messages (only schema/channel records) waits for the first message.
                if storage.chunk.msgs:
                    storage.close_chunk()
                storage.bio.flush()
            elif isinstance(storage, Sqlite3Writer):
                storage.conn.commit()
            self.flushed = dict(self.counts)
            self.flushes += 1
            flushed = dict(self.flushed)
        if self._on_flush is not None:
            self._on_flush(flushed)
        return flushed

    def _discover(self) -> None:
        for topic, types in self.node.get_topic_names_and_types():
            if topic in self._connections or not types:
                continue
            if self._wanted is not None and topic not in self._wanted:
                continue
            internal = topic.startswith('/parameter_events') or topic == '/rosout'
            if internal and self._wanted is None:
                continue
            self._subscribe(topic, types[0])

    def _subscribe(self, topic: str, type_name: str) -> None:
        profile = qos_for_topic(topic)
        with self._lock:
            if self._closed:
                return
            self._connections[topic] = self._writer.add_connection(
                topic,
                type_name,
                typestore=_TYPESTORE,
                offered_qos_profiles=[to_bag_qos(profile)],
            )
            self.counts[topic] = 0
        self.node.create_subscription(
            message_class(type_name),
            topic,
            lambda data, t=topic: self._write(t, data),
            recording_qos(profile),
            raw=True,
        )

    def _write(self, topic: str, data: bytes) -> None:
        stamp_ns = self.node.get_clock().now().nanoseconds
        with self._lock:
            if self._closed:
                return
            self._writer.write(self._connections[topic], stamp_ns, data)
            self.counts[topic] += 1

    def close(self) -> dict[str, int]:
        """Stop receiving, then finish the bag (metadata.yaml written); returns counts."""
        self._stop_flushing.set()
        if self._flusher is not None and self._flusher is not threading.current_thread():
            self._flusher.join(timeout=5.0)
        with self._lock:
            if self._closed:
                return dict(self.counts)
            self._closed = True
            self._writer.close()
            self.flushed = dict(self.counts)
        # The context first: that ends the spin loop; then the executor and the node.
        rclpy.try_shutdown(context=self.context)
        self._thread.join(timeout=2.0)
        self._executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        return dict(self.counts)


@dataclass
class BagTopic:
    topic: str
    type_name: str
    count: int
    qos: list[Qos]


#: History the recorder keeps per topic: at 100 Hz, 5 s of samples wait in the middleware while
#: a busy machine keeps the recorder's thread off the CPU, instead of being overwritten.
RECORDING_DEPTH = 500


def recording_qos(profile: QoSProfile) -> QoSProfile:
    """The topic's own reliability and durability (so the recorder matches every publisher the
    nodes match) with a deep keep-last history: a depth-1 command topic is not thinned."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(profile.depth, RECORDING_DEPTH),
        reliability=profile.reliability,
        durability=profile.durability,
    )


def bag_info(path: str | Path) -> dict[str, Any]:
    """Duration, message count and per-topic type/count/QoS of a bag."""
    with Reader(Path(path)) as reader:
        topics = {
            c.topic: BagTopic(c.topic, c.msgtype, c.msgcount, list(c.ext.offered_qos_profiles))
            for c in reader.connections
        }
        return {
            'path': str(path),
            'duration_s': reader.duration * 1e-9,
            'start_ns': reader.start_time,
            'message_count': reader.message_count,
            'storage': ','.join(sorted({p.suffix for p in Path(path).glob('*.*')})),
            'topics': topics,
        }


def read_messages(
    path: str | Path, topics: Iterable[str] | None = None
) -> list[tuple[str, int, Any]]:
    """Every message of a bag (optionally of some topics) as (topic, stamp_ns, rclpy message),
    in today's format (:func:`legacy_upgrades`)."""
    wanted = set(topics) if topics is not None else None
    upgrades = legacy_upgrades()
    out: list[tuple[str, int, Any]] = []
    with Reader(Path(path)) as reader:
        connections = [c for c in reader.connections if wanted is None or c.topic in wanted]
        classes = {c.topic: message_class(c.msgtype) for c in connections}
        convert = {
            c.topic: upgrades[(c.topic, c.msgtype)][1]
            for c in connections
            if (c.topic, c.msgtype) in upgrades
        }
        for connection, stamp_ns, data in reader.messages(connections=connections):
            message = deserialize_message(bytes(data), classes[connection.topic])
            if connection.topic in convert:
                message = convert[connection.topic](message)
            out.append((connection.topic, stamp_ns, message))
    return out


class BagPlayer:
    """Publishes a bag's messages back at their recorded pace (times ``rate``)."""

    def __init__(
        self,
        path: str | Path,
        rate: float = 1.0,
        topics: Iterable[str] | None = None,
        remap: Mapping[str, str] | None = None,
        publish_clock: bool = False,
        loop: bool = False,
        node_name: str = 'contiro_bag_player',
    ) -> None:
        if not rate > 0.0:
            raise ValueError(f'rate must be positive, got {rate}')
        self.path = Path(path)
        self.rate = rate
        self.loop = loop
        self._wanted = set(topics) if topics is not None else None
        self._remap = dict(remap or {})
        self._publish_clock = publish_clock
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(node_name, context=self.context)
        self._publishers: dict[str, Any] = {}
        self._upgrades = legacy_upgrades()
        # topic -> raw bytes in the recorded format -> the message in today's format
        self._convert: dict[str, Callable[[bytes], Any]] = {}
        self._clock_publisher = (
            self.node.create_publisher(Clock, '/clock', 10) if publish_clock else None
        )
        self.published = 0

    def _publisher_for(self, connection: Any) -> Any:
        if connection.topic not in self._publishers:
            target = self._remap.get(connection.topic, connection.topic)
            type_name = connection.msgtype
            upgrade = self._upgrades.get((connection.topic, type_name))
            if upgrade is not None:
                old_class = message_class(type_name)
                type_name, convert = upgrade
                self._convert[connection.topic] = lambda raw: convert(
                    deserialize_message(raw, old_class)
                )
            self._publishers[connection.topic] = self.node.create_publisher(
                message_class(type_name),
                target,
                from_bag_qos(connection.ext.offered_qos_profiles, connection.topic),
            )
        return self._publishers[connection.topic]

    def play(
        self,
        should_stop: Callable[[], bool] = lambda: False,
        wait_for_subscribers_s: float = 0.0,
    ) -> int:
        """Play the bag (once, or until stopped when looping); returns messages published.

        With ``wait_for_subscribers_s`` > 0, playback starts once every publisher has matched a
        subscriber (or that time has passed), so the first messages are not lost to discovery.
        """
        with Reader(self.path) as reader:
            connections = [
                c
                for c in reader.connections
                if (self._wanted is None or c.topic in self._wanted) and c.topic != '/clock'
            ]
            for connection in connections:
                self._publisher_for(connection)
            deadline = time.monotonic() + wait_for_subscribers_s
            while time.monotonic() < deadline and any(
                p.get_subscription_count() == 0 for p in self._publishers.values()
            ):
                time.sleep(0.02)
            if wait_for_subscribers_s > 0.0:
                # Discovery is asymmetric: the reader may match the writer a little later.
                time.sleep(0.3)
            while True:
                start_wall = time.monotonic()
                first_ns: int | None = None
                for connection, stamp_ns, data in reader.messages(connections=connections):
                    if should_stop():
                        return self.published
                    if first_ns is None:
                        first_ns = stamp_ns
                    due = start_wall + (stamp_ns - first_ns) * 1e-9 / self.rate
                    delay = due - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                    if self._clock_publisher is not None:
                        clock = Clock()
                        clock.clock.sec, clock.clock.nanosec = divmod(stamp_ns, 1_000_000_000)
                        self._clock_publisher.publish(clock)
                    convert = self._convert.get(connection.topic)
                    raw = bytes(data)
                    self._publishers[connection.topic].publish(
                        raw if convert is None else convert(raw)
                    )
                    self.published += 1
                if not self.loop or should_stop():
                    return self.published

    def close(self, ack_timeout_s: float = 2.0) -> None:
        """Wait until reliable subscribers acknowledged what was published, then stop."""
        from rclpy.duration import Duration

        for publisher in self._publishers.values():
            publisher.wait_for_all_acked(Duration(seconds=ack_timeout_s))
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
