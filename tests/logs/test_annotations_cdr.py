"""The hand-written CDR of foxglove ImageAnnotations is byte for byte rosbags' serialisation."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from uvs_cli.logs.annotations_cdr import encode_image_annotations
from uvs_cli.logs.schemas import FOXGLOVE_ANNOTATIONS_TYPE, to_msg, typestore
from uvs_cli.logs.writer import _ros_times

f64 = st.floats(allow_nan=False, width=64)
time = st.fixed_dictionaries({"sec": st.integers(-2**31, 2**31 - 1), "nsec": st.integers(0, 2**32 - 1)})
point = st.fixed_dictionaries({"x": f64, "y": f64})
color = st.fixed_dictionaries({"r": f64, "g": f64, "b": f64, "a": f64})
# Foxglove schemas 2.1: metadata key-value lists on the message and on every annotation
metadata = st.lists(st.fixed_dictionaries({"key": st.text(max_size=6), "value": st.text(max_size=8)}), max_size=3)
circle = st.fixed_dictionaries({"timestamp": time, "position": point, "diameter": f64, "thickness": f64,
                                "fill_color": color, "outline_color": color, "metadata": metadata})
points = st.fixed_dictionaries({"timestamp": time, "type": st.integers(0, 4), "points": st.lists(point, max_size=5),
                                "outline_color": color, "outline_colors": st.lists(color, max_size=3),
                                "fill_color": color, "thickness": f64, "metadata": metadata})
text = st.fixed_dictionaries({"timestamp": time, "position": point, "text": st.text(max_size=12),
                              "font_size": f64, "text_color": color, "background_color": color,
                              "metadata": metadata})
annotations = st.fixed_dictionaries({"timestamp": time, "circles": st.lists(circle, max_size=4),
                                     "points": st.lists(points, max_size=4), "texts": st.lists(text, max_size=3),
                                     "metadata": metadata})


def _rosbags(ann: dict) -> bytes:
    ts = typestore("ros2")
    obj = to_msg(ts, FOXGLOVE_ANNOTATIONS_TYPE, _ros_times(ann))
    return bytes(ts.serialize_cdr(obj, obj.__msgtype__))


@settings(max_examples=200, deadline=None)
@given(annotations)
def test_same_bytes_as_rosbags(ann):
    assert encode_image_annotations(ann) == _rosbags(ann)


def test_a_replay_frames_annotations():
    """A real frame's dict (numpy floats from the measurement) and the empty message."""
    from uvs_cli.logs.image_annotations import image_annotations

    ann = image_annotations(1_700_000_000_123_456_789, size=(800, 600), status="no_target")
    assert encode_image_annotations(ann) == _rosbags(ann)
    ann["circles"] = [{"timestamp": {"sec": 1, "nsec": 2}, "position": {"x": np.float64(1.5), "y": 2.0},
                       "diameter": 4.0, "thickness": 2.0, "fill_color": {"r": 0, "g": 0, "b": 0, "a": 0},
                       "outline_color": {"r": 1.0, "g": 1.0, "b": 1.0, "a": 0.8}, "metadata": []}]
    assert encode_image_annotations(ann) == _rosbags(ann)
    assert encode_image_annotations({"circles": [], "points": [], "texts": []}) == \
        _rosbags({"circles": [], "points": [], "texts": []})


status = st.fixed_dictionaries({"level": st.integers(0, 3), "name": st.text(max_size=8),
                                "message": st.text(max_size=40), "hardware_id": st.text(max_size=5),
                                "values": st.lists(st.fixed_dictionaries({"key": st.text(max_size=20),
                                                                          "value": st.text(max_size=20)}),
                                                   max_size=50)})


@settings(max_examples=200, deadline=None)
@given(status)
def test_diagnostic_status_same_bytes_as_rosbags(msg):
    """/uvs/quality's DiagnosticStatus, from an empty record up (no pairs, empty strings)."""
    from uvs_cli.logs.annotations_cdr import encode_diagnostic_status
    from uvs_cli.logs.writer import QUALITY_TYPE

    ts = typestore("ros2")
    obj = to_msg(ts, QUALITY_TYPE, msg)
    assert encode_diagnostic_status(msg) == bytes(ts.serialize_cdr(obj, obj.__msgtype__))


def test_a_rounding_error_is_shown_as_zero():
    """At the goal |e| is 0 up to the last bits of ln α: printed to three digits, 2.2e-16 or
    1e-15 would change the text with another CPU's rounding. Shown as 0; 1e-9 is shown."""
    from uvs_cli.logs.image_annotations import image_annotations

    def shown(e: float) -> tuple[str, str]:
        ann = image_annotations(0, status="ok", e_norm=e)
        return ann["texts"][0]["text"], ann["metadata"][1]["value"]

    assert shown(2.22e-16) == shown(9.99e-16) == shown(0.0) == ("ok  |e| = 0", "0")
    assert shown(1e-9) == ("ok  |e| = 1e-09", "1e-09")


def _rosbags_of(type_name: str, msg: dict) -> bytes:
    from uvs_cli.logs.schemas import full_name, store_for

    ts = store_for("ros2", full_name(type_name))
    obj = to_msg(ts, type_name, msg)
    return bytes(ts.serialize_cdr(obj, obj.__msgtype__))


# any double, NaN and infinities too: the bytes, not the numbers, are compared
anyf = st.floats(width=64)
header = st.fixed_dictionaries({"stamp": st.fixed_dictionaries({"sec": st.integers(-2**31, 2**31 - 1),
                                                                "nanosec": st.integers(0, 2**32 - 1)}),
                                "frame_id": st.text(max_size=9)})   # every length mod 4 and 8
xyz = st.fixed_dictionaries({"x": anyf, "y": anyf, "z": anyf})


@settings(max_examples=200, deadline=None)
@given(st.fixed_dictionaries({"header": header, "twist": st.fixed_dictionaries({"linear": xyz, "angular": xyz})}))
def test_twist_stamped_same_bytes_as_rosbags(msg):
    """/uvs/cmd's TwistStamped."""
    from uvs_cli.logs.annotations_cdr import encode_twist_stamped

    assert encode_twist_stamped(msg) == _rosbags_of("geometry_msgs/msg/TwistStamped", msg)


def _arr(n: int):
    return st.lists(anyf, min_size=n, max_size=n).map(lambda v: np.array(v, float))


@settings(max_examples=200, deadline=None)
@given(header, st.booleans(), st.text(max_size=30), st.integers(0, 5), st.data())
def test_servo_state_same_bytes_as_rosbags(head, valid, status, families, data):
    """/uvs/state's ServoState, from no vanishing point (a frame without a target) up."""
    from uvs_cli.logs.annotations_cdr import encode_servo_state
    from uvs_cli.logs.messages import SERVO_STATE_TYPE, STATE_SIZES

    msg = {"header": head, "valid": valid, "status": status, "q0": data.draw(anyf),
           "vanishing_points": data.draw(_arr(3 * families))}
    msg.update({k: data.draw(_arr(n)) for k, n in STATE_SIZES.items()})
    assert encode_servo_state(msg, STATE_SIZES) == _rosbags_of(SERVO_STATE_TYPE, msg)


def test_a_servo_state_of_a_wrong_size_is_refused():
    import pytest

    from uvs_cli.logs.annotations_cdr import encode_servo_state
    from uvs_cli.logs.messages import STATE_SIZES

    msg = {"header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""}, "valid": True, "status": "ok",
           "q0": 1.0, "vanishing_points": np.zeros(0)}
    msg.update({k: np.zeros(n) for k, n in STATE_SIZES.items()})
    msg["alpha"] = np.zeros(3)
    with pytest.raises(ValueError, match="alpha: length 3, expected 4"):
        encode_servo_state(msg, STATE_SIZES)
