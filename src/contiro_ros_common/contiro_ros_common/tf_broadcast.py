"""/tf and /tf_static for the rig's frame tree (contiro_model.frames), where tf2_msgs exists.

tf2_msgs/TFMessage is not among the ROS 2 wheels this project installs from PyPI
(ros-jazzy-common-interfaces has no tf2_msgs), so on such a machine there is no /tf: the
broadcaster says so (``available`` False, ``reason``) and publishes nothing. On a full ROS 2
install tf2_msgs is there and the tree is published as tf2_ros' broadcasters do: the static
transforms once on /tf_static (transient local), the moving ones on /tf.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from builtin_interfaces.msg import Time as TimeMsg

from contiro_model.frames import FrameTransform
from contiro_ros_common.conversions import transform_stamped, write_transform
from contiro_ros_common.qos import TF_QOS, TF_STATIC_QOS

#: ``TfBroadcaster.reason`` (the observer reports it as ``tf`` on /diagnostics).
NOT_INSTALLED = 'tf2_msgs is not installed (no PyPI wheel): /tf is not published'
PUBLISHING = 'publishing /tf and /tf_static'


class TfBroadcaster:
    """Publishes ``static`` once on /tf_static and one moving transform per :meth:`publish`."""

    def __init__(self, node: Any, static: Sequence[FrameTransform], stamp: TimeMsg) -> None:
        try:
            from tf2_msgs.msg import TFMessage
        except ImportError:
            self.available = False
            self.reason = NOT_INSTALLED
            return
        self.available = True
        self.reason = PUBLISHING
        self._static_publisher = node.create_publisher(TFMessage, '/tf_static', TF_STATIC_QOS)
        self._static_publisher.publish(
            TFMessage(transforms=[transform_stamped(stamp, t) for t in static])
        )
        self._publisher = node.create_publisher(TFMessage, '/tf', TF_QOS)
        self._message = TFMessage(transforms=[transform_stamped(stamp, static[0])])

    def publish(self, stamp: TimeMsg, transform: FrameTransform) -> bool:
        """Publish ``transform`` on /tf stamped ``stamp``; False (nothing sent) without tf2."""
        if not self.available:
            return False
        write_transform(self._message.transforms[0], stamp, transform)
        self._publisher.publish(self._message)
        return True
