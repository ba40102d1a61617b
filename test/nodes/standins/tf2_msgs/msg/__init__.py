"""``tf2_msgs/msg/TFMessage`` as a plain class: ``transforms``, a list of
``geometry_msgs/TransformStamped``. It has no ROS type support, so rclpy cannot
subscribe it: tests hand it to the callbacks directly."""

from dataclasses import dataclass, field

from geometry_msgs.msg import TransformStamped


@dataclass
class TFMessage:
    """``geometry_msgs/TransformStamped[] transforms``."""

    transforms: list[TransformStamped] = field(default_factory=list)
