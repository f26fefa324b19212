"""Type stores for writing bags, including the Livox driver's custom message.

The Livox ``CustomMsg`` is not part of any ROS distribution; bags recorded with the Livox driver embed
its definition, which :class:`rosbags.highlevel.AnyReader` registers on its own. For *writing* we
register it from the ``.msg`` text below (the layout of ``livox_ros_driver/msg/CustomMsg``).
"""

from __future__ import annotations

from functools import cache

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

LIVOX_CUSTOM_MSG = "livox_ros_driver/msg/CustomMsg"
LIVOX_CUSTOM_POINT = "livox_ros_driver/msg/CustomPoint"

LIVOX_CUSTOM_MSG_TEXT = """\
std_msgs/Header header
uint64 timebase
uint32 point_num
uint8 lidar_id
uint8[3] rsvd
CustomPoint[] points
"""

LIVOX_CUSTOM_POINT_TEXT = """\
uint32 offset_time
float32 x
float32 y
float32 z
uint8 reflectivity
uint8 tag
uint8 line
"""


#: tf2_msgs/TFMessage, missing from rosbags' ROS1 Noetic store (ROS2 Humble has it)
TF_MESSAGE_TEXT = "geometry_msgs/TransformStamped[] transforms\n"


def _with_livox(store: Typestore) -> Typestore:
    types = {}
    if "tf2_msgs/msg/TFMessage" not in store.fielddefs:
        types.update(get_types_from_msg(TF_MESSAGE_TEXT, "tf2_msgs/msg/TFMessage"))
    types.update(get_types_from_msg(LIVOX_CUSTOM_POINT_TEXT, LIVOX_CUSTOM_POINT))
    types.update(get_types_from_msg(LIVOX_CUSTOM_MSG_TEXT, LIVOX_CUSTOM_MSG))
    store.register(types)
    return store


@cache
def typestore_for(ros_version: int) -> Typestore:
    """A type store with the standard messages of ROS1 Noetic (1) or ROS2 Humble (2) plus Livox types."""
    if ros_version == 1:
        return _with_livox(get_typestore(Stores.ROS1_NOETIC))
    if ros_version == 2:
        return _with_livox(get_typestore(Stores.ROS2_HUMBLE))
    raise ValueError(f"ros_version must be 1 or 2, got {ros_version}")
