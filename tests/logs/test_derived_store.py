"""OUT's derived channels are written from their own small type store (logs.derived_store),
not the stock ROS store: its definitions must be the stock ones field for field, and the schema
texts and message bytes in OUT the same either way, in every family."""

from __future__ import annotations

import subprocess
import sys

import pytest

from uvs_cli.logs import derived_store, schemas
from uvs_cli.logs.messages import SERVO_STATE_TYPE
from uvs_cli.logs.writer import FOXGLOVE_ANNOTATIONS_TYPE, QUALITY_TYPE

WRITTEN = ["geometry_msgs/msg/TwistStamped", QUALITY_TYPE, SERVO_STATE_TYPE, FOXGLOVE_ANNOTATIONS_TYPE]


@pytest.mark.parametrize("family", ["ros2", "ros1", "json"])
def test_the_derived_store_is_the_stock_store_for_what_it_has(family):
    own, stock = derived_store.derived_typestore(family), schemas.typestore(family)
    for name, defs in own.fielddefs.items():
        assert stock.fielddefs[name] == defs, name
    for name in WRITTEN:
        assert derived_store.knows(family, name)
        if family != "json":
            v = 1 if family == "ros1" else 2
            assert own.generate_msgdef(name, ros_version=v) == stock.generate_msgdef(name, ros_version=v)


@pytest.mark.parametrize("family", ["ros2", "ros1", "json"])
def test_derived_messages_are_the_same_bytes_either_way(family, tmp_path):
    from uvs_cli.logs.writer import OutputWriter

    msg = {"header": {"stamp": {"sec": 3, "nanosec": 4}, "frame_id": "cam"},
           "twist": {"linear": {"x": 1.0, "y": 2.0, "z": 3.0}, "angular": {"x": 0.1, "y": 0.2, "z": 0.3}}}
    status = {"level": 0, "name": "uvs", "message": "ok", "hardware_id": "",
              "values": [{"key": "a", "value": "1"}]}
    with OutputWriter(tmp_path / "o.mcap", family) as w:
        for name, m in (("geometry_msgs/msg/TwistStamped", msg), (QUALITY_TYPE, status)):
            got = w.encode(name, m)
            stock = schemas.typestore(family)
            obj = schemas.to_msg(stock, name, m)
            if family == "ros2":
                want = bytes(stock.serialize_cdr(obj, name))
            elif family == "ros1":
                want = bytes(stock.serialize_ros1(obj, name))
            else:
                import json
                want = json.dumps(schemas.to_plain(obj, b64=True), separators=(",", ":")).encode()
            assert got == want, name


def test_writing_out_builds_no_stock_store():
    """A replay's writer needs no stock store (~0.2 s of a core): it is not even imported."""
    code = """
import sys, tempfile
from pathlib import Path
from uvs_cli.logs.writer import OutputWriter
with tempfile.TemporaryDirectory() as d:
    with OutputWriter(Path(d) / "o.mcap", "ros2") as w:
        w.write_cmd(1, 1, "cam", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        w.write_quality(1, {"level": 0, "name": "uvs", "message": "ok", "hardware_id": "", "values": []})
print("rosbags.typesys.stores.ros2_humble" in sys.modules)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"
