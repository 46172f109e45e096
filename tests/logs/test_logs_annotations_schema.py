"""/uvs/annotations embeds the current foxglove_msgs/ImageAnnotations (Foxglove schemas 2.1: a
root timestamp, and metadata key-value lists on the message and on each annotation) in the ROS
families, and the JSON family's schema has the same shape. The expected definitions are written
out here from Foxglove's published ones, not taken from the code; rosbags, mcap-ros2 and uvs's
own reader decode what is written."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.typesys import get_types_from_msg

from uvs_cli.logs.readback import read_derived
from uvs_cli.logs.writer import OutputWriter, make_annotations
from uvs_testing import ROOT, run_spec_check, uvs_cmd

# field names, in wire order, of the current foxglove_msgs definitions
CURRENT = {
    "foxglove_msgs/msg/ImageAnnotations": ["timestamp", "circles", "points", "texts", "metadata"],
    "foxglove_msgs/msg/CircleAnnotation": ["timestamp", "position", "diameter", "thickness", "fill_color",
                                           "outline_color", "metadata"],
    "foxglove_msgs/msg/PointsAnnotation": ["timestamp", "type", "points", "outline_color", "outline_colors",
                                           "fill_color", "thickness", "metadata"],
    "foxglove_msgs/msg/TextAnnotation": ["timestamp", "position", "text", "font_size", "text_color",
                                         "background_color", "metadata"],
    "foxglove_msgs/msg/KeyValuePair": ["key", "value"],
}


def _schema(out, topic="/uvs/annotations"):
    with open(out, "rb") as f:
        summary = make_reader(f).get_summary()
    ch = next(c for c in summary.channels.values() if c.topic == topic)
    return summary.schemas[ch.schema_id], ch


def _embedded_types(text: str, main: str) -> dict:
    chunks = text.split("=" * 80)
    types = dict(get_types_from_msg(chunks[0], main))
    for chunk in chunks[1:]:
        first, _, body = chunk.strip().partition("\n")
        name = first.replace("MSG:", "").strip()
        pkg, typ = name.split("/")[0], name.split("/")[-1]
        types.update(get_types_from_msg(body, f"{pkg}/msg/{typ}"))
    return types


@pytest.mark.parametrize("family, time_type", [("ros2", "builtin_interfaces/Time"), ("ros1", "time")])
def test_ros_families_embed_the_current_definition(tmp_path, family, time_type):
    out = tmp_path / "o.mcap"
    with OutputWriter(out, family) as w:
        w.write_annotations(5, 5, make_annotations(1_000_000_005, np.arange(8.0).reshape(4, 2)))
    schema, _ = _schema(out)
    assert schema.name.endswith("ImageAnnotations") and schema.encoding == f"{family}msg"
    types = _embedded_types(schema.data.decode(), "foxglove_msgs/msg/ImageAnnotations")
    for name, fields in CURRENT.items():
        assert [f for f, _ in types[name][1]] == fields, name
    root = dict(types["foxglove_msgs/msg/ImageAnnotations"][1])
    assert root["timestamp"][1] == "builtin_interfaces/msg/Time"  # rosbags' name of ROS 1 time too
    assert root["metadata"][1][0][1] == "foxglove_msgs/msg/KeyValuePair"
    assert schema.data.decode().splitlines()[0] == f"{time_type} timestamp"
    msg = read_derived(out)["/uvs/annotations"][0]
    assert msg["timestamp"] == {"sec": 1, "nanosec": 5}
    assert msg["circles"][2]["metadata"] == [{"key": "point", "value": "O3"}]


def test_json_schema_has_the_current_shape(tmp_path):
    out = tmp_path / "o.mcap"
    with OutputWriter(out, "json") as w:
        w.write_annotations(5, 5, make_annotations(7, np.zeros((4, 2))))
    schema, ch = _schema(out)
    assert (schema.name, schema.encoding, ch.message_encoding) == ("foxglove.ImageAnnotations", "jsonschema", "json")
    doc = json.loads(schema.data)
    props = doc["properties"]
    assert list(props) == ["timestamp", "circles", "points", "texts", "metadata"]
    assert set(props["timestamp"]["properties"]) == {"sec", "nsec"}
    kv = props["metadata"]["items"]
    assert kv["title"] == "foxglove.KeyValuePair" and kv["required"] == ["key", "value"]
    for key, title in (("circles", "CircleAnnotation"), ("points", "PointsAnnotation"), ("texts", "TextAnnotation")):
        item = props[key]["items"]
        assert item["title"] == f"foxglove.{title}" and list(item["properties"]) == CURRENT[f"foxglove_msgs/msg/{title}"]
    msg = read_derived(out)["/uvs/annotations"][0]
    _validate(msg, doc)  # the message follows its own schema: types and required fields


def _validate(value, schema) -> None:
    """The subset of JSON Schema the annotation schema uses: type, properties, required, items, const."""
    if "oneOf" in schema:
        assert value in [s["const"] for s in schema["oneOf"]]
        return
    kind = schema.get("type")
    if kind == "object":
        assert isinstance(value, dict)
        assert set(schema.get("required", [])) <= set(value), (schema.get("title"), sorted(value))
        for k, v in value.items():
            assert k in schema["properties"], k
            _validate(v, schema["properties"][k])
    elif kind == "array":
        assert isinstance(value, list)
        for v in value:
            _validate(v, schema["items"])
    elif kind == "integer":
        assert isinstance(value, int) and not isinstance(value, bool)
        assert schema.get("minimum", value) <= value <= schema.get("maximum", value)
    elif kind == "number":
        assert isinstance(value, (int, float)) and not isinstance(value, bool)
    elif kind == "string":
        assert isinstance(value, str)


@pytest.mark.parametrize("log", ["approach.mcap", "approach_foxglove.mcap"])
def test_replayed_annotations_carry_the_frame_stamp_and_status(tmp_path, log):
    from uvs_testing import short_log

    src = short_log(tmp_path, src=ROOT / "fixtures" / "logs" / log)  # its first frames are enough
    out = tmp_path / "out.mcap"
    r = subprocess.run(uvs_cmd() + ["replay", str(src), "-c", str(ROOT / "fixtures/configs/replay_approach.yaml"),
                                    "-o", str(out), "-j", "2"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    derived = read_derived(out)
    ann, states = derived["/uvs/annotations"], derived["/uvs/state"]
    sec_key = "nsec" if log == "approach_foxglove.mcap" else "nanosec"
    for a, s in zip(ann, states):
        assert a["timestamp"]["sec"] == s["header"]["stamp"]["sec"]
        assert a["timestamp"][sec_key] == s["header"]["stamp"]["nanosec"]
        assert {m["key"]: m["value"] for m in a["metadata"]}["status"] == s["status"]
    if log == "approach_foxglove.mcap":
        _validate(ann[0], json.loads(_schema(out)[0].data))
    check = run_spec_check(out, src)
    assert check.returncode == 0, check.stdout + check.stderr
