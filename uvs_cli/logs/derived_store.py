"""The type store of the derived channels alone (/uvs/cmd, /uvs/state, /uvs/quality,
/uvs/annotations, /uvs/camera_info), built from the few standard definitions they use.

rosbags' stock ROS stores are built from every distribution's module: ~0.2 s of a core the
first time a process serialises anything. Writing OUT needs only these types, so OutputWriter
takes them from here; every other type (a simulated camera's images, a bag conversion of the
input) still comes from the stock store (schemas.typestore). tests/logs/test_derived_store.py
checks that these definitions are the stock ones, field for field, and that the schema texts
and message bytes written are the same either way.
"""

from __future__ import annotations

from functools import lru_cache

from rosbags.typesys.msg import get_types_from_msg

from .messages import SERVO_STATE_MSG, SERVO_STATE_TYPE
from .msg_types import foxglove_msgs, self_contained

# the standard definitions (common_interfaces), as .msg texts; ROS 1's Header has a seq and
# its time is the built-in one
_COMMON = {
    "geometry_msgs/msg/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/Twist": "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n",
    "geometry_msgs/msg/TwistStamped": "std_msgs/Header header\ngeometry_msgs/Twist twist\n",
    "diagnostic_msgs/msg/KeyValue": "string key\nstring value\n",
    "diagnostic_msgs/msg/DiagnosticStatus": ("byte OK=0\nbyte WARN=1\nbyte ERROR=2\nbyte STALE=3\n"
                                             "byte level\nstring name\nstring message\n"
                                             "string hardware_id\ndiagnostic_msgs/KeyValue[] values\n"),
}
# /uvs/camera_info: ROS 1 spells the matrices in capitals
_CAMERA_INFO = ("std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n"
                "float64[] {d}\nfloat64[9] {k}\nfloat64[9] {r}\nfloat64[12] {p}\n"
                "uint32 binning_x\nuint32 binning_y\nsensor_msgs/RegionOfInterest roi\n")
_ROI = "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n"
_HEADER = {"ros2": "builtin_interfaces/Time stamp\nstring frame_id\n",
           "ros1": "uint32 seq\ntime stamp\nstring frame_id\n"}

@lru_cache(maxsize=None)
def derived_typestore(family: str):
    """A store of the derived channels' types for ``family`` (json: ROS 2's field structure),
    with ServoState and foxglove_msgs/ImageAnnotations as schemas.typestore registers them."""
    ros1 = family == "ros1"
    types: dict = dict(get_types_from_msg(_HEADER["ros1" if ros1 else "ros2"], "std_msgs/msg/Header"))
    for name, text in _COMMON.items():
        types.update(get_types_from_msg(text, name))
    types.update(get_types_from_msg(SERVO_STATE_MSG, SERVO_STATE_TYPE))
    types.update(get_types_from_msg(_ROI, "sensor_msgs/msg/RegionOfInterest"))
    names = dict(d="D", k="K", r="R", p="P") if ros1 else dict(d="d", k="k", r="r", p="p")
    types.update(get_types_from_msg(_CAMERA_INFO.format(**names), "sensor_msgs/msg/CameraInfo"))
    types.update(foxglove_msgs(ros1))
    ts = self_contained(types)   # the same store a log's own complete schemas decode with
    if ts is None:
        raise RuntimeError("the derived channels' types refer to a type they do not define")
    return ts


def knows(family: str, type_name: str) -> bool:
    """Whether the derived store has ``type_name`` (pkg/msg/Type)."""
    return type_name in derived_typestore(family).fielddefs
