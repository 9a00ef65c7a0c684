"""TfBroadcaster: nothing published (and said so) without tf2_msgs; with it (a stand-in
module here, as no tf2_msgs wheel exists), the tree as tf2_ros' broadcasters send it."""

from __future__ import annotations

import copy
import sys
import types
from typing import Any

import pytest

from contiro_model import frames
from contiro_ros_common import tf_broadcast
from contiro_ros_common.conversions import s_to_stamp
from contiro_ros_common.tf_broadcast import TfBroadcaster


class _Publisher:
    def __init__(self, topic: str, qos: Any) -> None:
        self.topic, self.qos, self.sent, self.objects = topic, qos, [], []

    def publish(self, message: Any) -> None:
        self.objects.append(message)
        self.sent.append(copy.deepcopy(message))


class _Node:
    def __init__(self) -> None:
        self.publishers: dict[str, _Publisher] = {}

    def create_publisher(self, message_type: Any, topic: str, qos: Any) -> _Publisher:
        self.publishers[topic] = _Publisher(topic, qos)
        return self.publishers[topic]


class _TFMessage:
    def __init__(self, transforms: list[Any] | None = None) -> None:
        self.transforms = list(transforms or [])


@pytest.fixture
def stand_in_tf2_msgs(monkeypatch: pytest.MonkeyPatch) -> None:
    package, module = types.ModuleType('tf2_msgs'), types.ModuleType('tf2_msgs.msg')
    module.TFMessage = _TFMessage  # type: ignore[attr-defined]
    package.msg = module  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, 'tf2_msgs', package)
    monkeypatch.setitem(sys.modules, 'tf2_msgs.msg', module)


def test_without_tf2_msgs_nothing_is_published_and_the_reason_is_given(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setitem(sys.modules, 'tf2_msgs.msg', None)  # import raises ImportError
    node = _Node()
    broadcaster = TfBroadcaster(node, frames.static_transforms(), s_to_stamp(1.0))
    assert not broadcaster.available
    assert broadcaster.reason == tf_broadcast.NOT_INSTALLED
    assert not broadcaster.publish(s_to_stamp(2.0), frames.tip_transform((0.1, 0.0), 0.6))
    assert node.publishers == {}


def test_with_tf2_msgs_the_tree_goes_out_as_tf2_ros_sends_it(stand_in_tf2_msgs: None) -> None:
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    node = _Node()
    static = frames.static_transforms((0.0, 0.0, 0.01), (0.0, 0.0, 1.0))
    broadcaster = TfBroadcaster(node, static, s_to_stamp(1.0))
    assert broadcaster.available and broadcaster.reason == tf_broadcast.PUBLISHING

    latched = node.publishers['/tf_static']
    assert latched.qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert latched.qos.reliability == ReliabilityPolicy.RELIABLE
    (sent,) = latched.sent  # once, all static transforms in one message
    assert [(t.header.frame_id, t.child_frame_id) for t in sent.transforms] == [
        ('world', 'base_link'),
        ('tip', 'tip_imu'),
        ('tip', 'tip_sonar'),
    ]
    assert sent.transforms[2].transform.translation.z == 0.01

    moving = node.publishers['/tf']
    assert moving.qos.durability == DurabilityPolicy.VOLATILE and moving.qos.depth == 100
    for k, u in enumerate([(0.1, 0.0), (0.0, -0.3)]):
        tip = frames.tip_transform(u, 0.6)
        assert broadcaster.publish(s_to_stamp(2.0 + k), tip)
        (entry,) = moving.sent[-1].transforms
        assert (entry.header.frame_id, entry.child_frame_id) == ('base_link', 'tip')
        assert entry.header.stamp.sec == 2 + k
        t, q = entry.transform.translation, entry.transform.rotation
        assert (t.x, t.y, t.z) == tip.translation_m
        assert (q.x, q.y, q.z, q.w) == tip.quaternion_xyzw
    assert moving.objects[0] is moving.objects[1], 'one message reused, not one per call'
