#!/usr/bin/env python3
"""The least a process can do before its first frame: the floor for `uvs replay`'s first frame.

    python bench/first_frame_floor.py LOG.mcap CONFIG.yaml T0

Python starts, imports what reading and detecting need (numpy, OpenCV, mcap, rosbags' CDR
decoder, yaml), reads the config and target, decodes the desired image (the log's last
frame) and the first frame, and detects the ChArUco boards in both: no checks, no
measurement, no output. It prints the seconds from T0 (the wall clock just before the
process was started, given by the caller) to each step, as JSON. bench/bench_first_frame.py
runs it beside `uvs replay`. Any replay's first frame needs at least these steps.
"""

from __future__ import annotations

import sys
import time

T0 = float(sys.argv[3])

import json  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import yaml  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

marks = {"imports": time.time() - T0}
cfg_path = Path(sys.argv[2])
cfg = yaml.safe_load(cfg_path.read_text())
target = yaml.safe_load((cfg_path.parent / cfg["target"]).read_text())
d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, target["dictionary"]))
dets = []
for b in target["boards"]:
    sx, sy = b["squares"]
    ids = np.arange(b["first_marker_id"], b["first_marker_id"] + sx * sy // 2, dtype=np.int32)
    dets.append(cv2.aruco.CharucoDetector(cv2.aruco.CharucoBoard((sx, sy), b["square_length"],
                                                                 b["marker_length"], d, ids)))
store = get_typestore(Stores.ROS2_HUMBLE)


def decode(schema, message) -> np.ndarray:
    m = store.deserialize_cdr(message.data, schema.name)
    if hasattr(m, "format"):
        return cv2.imdecode(np.frombuffer(m.data, np.uint8), cv2.IMREAD_GRAYSCALE)
    return cv2.cvtColor(np.asarray(m.data, np.uint8).reshape(m.height, m.width, 3), cv2.COLOR_RGB2GRAY)


with open(sys.argv[1], "rb") as f:
    schema, _, msg = next(make_reader(f).iter_messages(reverse=True))
    desired = decode(schema, msg)
    for det in dets:
        det.detectBoard(desired)
    marks["desired detected"] = time.time() - T0
    f.seek(0)
    schema, _, msg = next(make_reader(f).iter_messages())
    first = decode(schema, msg)
    n = sum(len(c) for c, *_ in (det.detectBoard(first) for det in dets) if c is not None)
    marks["first frame detected"] = time.time() - T0
marks["corners"] = n
print(json.dumps(marks))
