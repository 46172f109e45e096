#!/usr/bin/env python3
"""The script a user would write without uvs: the paper's controller, the paper's way, with OpenCV.

    python bench/anchor_script.py LOG.mcap CONFIG.yaml [--topic /camera/image_raw]

One process, no checks, nothing written: ChArUco detection of every board in every frame; a line
fit per family and each family's vanishing point by SVD; R̄ by the DLT of (16); the quaternion
(21)–(23) and ω_c (30); G by cv2.findHomography, α, e (26)–(27), v_c (40) and the φ̂ update (41).
It uses only mcap, rosbags' CDR decoder, numpy, OpenCV and yaml (no uvs_cli import), so its time
is what the same math costs a user who writes it by hand. bench/bench_replay.py times it as a
whole process against `uvs replay`. Prints the frame count, the frames it could measure and the
mean command, so that a run that measures nothing is seen.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np
import yaml
from mcap.reader import make_reader
from rosbags.typesys import Stores, get_typestore


def boards(target: dict) -> list[tuple[dict, cv2.aruco.CharucoDetector]]:
    """One ChArUco detector per board of the target file (SPEC §4)."""
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, target["dictionary"]))
    out = []
    for b in target["boards"]:
        sx, sy = b["squares"]
        n = (sx * sy) // 2
        ids = np.arange(b["first_marker_id"], b["first_marker_id"] + n, dtype=np.int32)
        board = cv2.aruco.CharucoBoard((sx, sy), b["square_length"], b["marker_length"], d, ids)
        out.append((b, cv2.aruco.CharucoDetector(board)))
    return out


def detect(gray: np.ndarray, dets: list) -> dict[str, dict[int, np.ndarray]]:
    """{board name: {corner id: pixel}} of every board found."""
    found = {}
    for b, det in dets:
        corners, ids, _, _ = det.detectBoard(gray)
        if ids is not None and len(ids) >= 4:
            found[b["name"]] = dict(zip(ids.ravel().tolist(), corners.reshape(-1, 2)))
    return found


def vanishing_point(corners: dict[int, np.ndarray], sx: int, axis: str) -> np.ndarray | None:
    """The least-squares common point of a family's lines (each through ≥ 2 corners), oriented."""
    groups: dict[int, list[tuple[int, np.ndarray]]] = {}
    for k, p in corners.items():
        r, c = divmod(k, sx - 1)
        key, pos = (r, c) if axis == "rows" else (c, r)
        groups.setdefault(key, []).append((pos, p))
    lines, dirs = [], []
    for pts in groups.values():
        if len(pts) < 2:
            continue
        pts.sort(key=lambda t: t[0])
        P = np.array([[*p, 1.0] for _, p in pts])
        lines.append(np.linalg.svd(P)[2][-1])
        dirs.append(pts[-1][1] - pts[0][1])
    if len(lines) < 2:
        return None
    vp = np.linalg.svd(np.array(lines))[2][-1]
    p0 = np.array([*corners[min(corners)], 1.0])[:2]
    if np.dot(vp[:2] - vp[2] * p0, np.mean(dirs, axis=0)) < 0:
        vp = -vp
    return vp / np.linalg.norm(vp)


def rbar_dlt(vp_des: np.ndarray, vp_cur: np.ndarray) -> np.ndarray:
    """R̄ with vp_cur ~ R̄ vp_des (11)–(16): homogeneous DLT, normalised by R̄33, det 1."""
    rows = []
    for x, y in zip(vp_des, vp_cur):
        rows.append(np.concatenate([np.zeros(3), -y[2] * x, y[1] * x]))
        rows.append(np.concatenate([y[2] * x, np.zeros(3), -y[0] * x]))
    R = np.linalg.svd(np.array(rows))[2][-1].reshape(3, 3)
    R /= R[2, 2]
    return R / np.cbrt(np.linalg.det(R))


def quaternion(R: np.ndarray) -> tuple[float, np.ndarray]:
    """q̄0, q̄_v of (21)–(22), the sign of ū by SPEC §2."""
    tr = float(np.clip(np.trace(R), -1.0, 3.0))
    u = np.linalg.svd(R - np.eye(3))[2][-1]
    x = np.eye(3)[int(np.argmin(np.abs(u)))]
    if np.linalg.det(np.column_stack([u, x, (R - np.linalg.inv(R)) @ x])) > 0:
        u = -u
    return 0.5 * np.sqrt(1.0 + tr), 0.5 * u * np.sqrt(3.0 - tr)


def damping(cfg: dict) -> np.ndarray:
    """k1, k2, k3 of (30), the damping gains at `margin` × their lower bounds of (31)."""
    b, g = cfg["bounds"], cfg["gains"]["rotation"]
    m = g.get("margin", 1.1)
    a11, a22 = b["a11"][0], b["a22"][0]
    k1 = g["k11"] + 2
    k21 = m * 0.25 * k1**2 * b["a12_max"] ** 2 / (a11 * a22)
    k2 = k21 + g["k22"] + 1
    k31 = m * 0.25 * k1**2 / a11 * (b["a12_max"] * b["a23_max"] / a22 + b["a13_max"]) ** 2
    k32 = m * 0.25 * k2**2 * b["a23_max"] ** 2 / a22
    return np.array([k1, k2, k31 + k32 + g["k33"]])


def images(log: Path, topic: str):
    """(stamp s, grey image) of every image message on the topic."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    with open(log, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=[topic]):
            schema = "sensor_msgs/msg/CompressedImage" if "compressed" in channel.topic else "sensor_msgs/msg/Image"
            msg = store.deserialize_cdr(message.data, schema)
            t = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
            if schema.endswith("CompressedImage"):
                yield t, cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_GRAYSCALE)
            else:
                img = np.asarray(msg.data).reshape(msg.height, msg.width, -1)
                yield t, cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.shape[2] == 3 else img[:, :, 0]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", type=Path)
    ap.add_argument("config", type=Path)
    ap.add_argument("--topic", default="/camera/image_raw")
    a = ap.parse_args()
    cfg = yaml.safe_load(a.config.read_text())
    target = yaml.safe_load((a.config.parent / cfg["target"]).read_text())
    dets = boards(target)
    sx = {b["name"]: b["squares"][0] for b in target["boards"]}
    fams = [(f["board"], f["axis"]) for f in target["vanishing_families"]]
    cop = target["coplanar_points"]
    k = damping(cfg)
    kv = np.array(cfg["gains"]["translation"]["kv"], float)
    ad = cfg["gains"]["adaptation"]
    gam = [ad["gamma1"], ad["gamma2"], ad["gamma3"]]
    phi = [np.zeros(15), np.zeros(13), np.zeros(5)]
    frames = list(images(a.log, a.topic))
    des = detect(frames[-1 if cfg.get("desired", "last") == "last" else 0][1], dets)
    vp_des = np.array([vanishing_point(des[b], sx[b], ax) for b, ax in fams])
    ids = cop["corner_ids"]
    p_des = np.array([des[cop["board"]][i] for i in ids])
    n_ok, cmd_sum, t_prev = 0, np.zeros(6), None
    for t, gray in frames:
        cur = detect(gray, dets)
        try:
            vp = np.array([vanishing_point(cur[b], sx[b], ax) for b, ax in fams])
            common = sorted(set(des[cop["board"]]) & set(cur[cop["board"]]))
            G, _ = cv2.findHomography(np.array([des[cop["board"]][i] for i in common]),
                                      np.array([cur[cop["board"]][i] for i in common]))
            p = np.array([cur[cop["board"]][i] for i in ids])
        except (KeyError, TypeError, ValueError, cv2.error):
            t_prev = t
            continue
        R = rbar_dlt(vp_des, vp)
        q0, qv = quaternion(R)
        w = -k * qv
        lam = np.median(np.linalg.eigvals(np.linalg.inv(R) @ G).real)
        alpha = lam / (np.c_[p_des, np.ones(4)] @ G[2])
        (u, v), al = p[0], alpha[0]
        e = np.array([u - p_des[0, 0], v - p_des[0, 1], -np.log(al)])
        y3 = np.array([u * w[1], v * w[0], v * w[1], w[0], w[1]])
        vc3 = (kv[2] * e[2] + y3 @ phi[2]) / al
        y2 = np.array([u * v * w[1], u * w[1], u * w[2], v * v * w[0], v * v * w[1], al * v * vc3,
                       v * w[0], v * w[1], v * w[2], al * vc3, w[0], w[1], w[2]])
        vc2 = (kv[1] * e[1] + y2 @ phi[1]) / al
        y1 = np.array([u * u * w[1], u * v * w[0], u * v * w[1], al * u * vc3, u * w[0], u * w[1],
                       u * w[2], v * w[0], v * w[1], v * w[2], al * vc2, al * vc3, w[0], w[1], w[2]])
        vc1 = (kv[0] * e[0] + y1 @ phi[0]) / al
        dt = 0.0 if t_prev is None else t - t_prev
        for i, y in enumerate((y1, y2, y3)):
            phi[i] = phi[i] + gam[i] * y * e[i] * dt
        t_prev = t
        n_ok += 1
        cmd_sum += np.r_[vc1, vc2, vc3, w]
    print(f"{len(frames)} frames, {n_ok} measured, mean command {np.round(cmd_sum / max(n_ok, 1), 6)}")
    return 0 if n_ok else 1


if __name__ == "__main__":
    sys.exit(main())
