"""`uvs rig print`: the boards at true scale. Checked by reading the PNG back with OpenCV's own
ChArUco detector (every chessboard corner found, squares of the target's size at the stored
resolution) and the PDF's page sizes in points."""

from __future__ import annotations

import re
import struct
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from uvs_cli.vision.target import load_target

ROOT = Path(__file__).resolve().parents[2]
RIG = ROOT / "fixtures" / "targets" / "two_face_charuco.yaml"


def _uvs(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "uvs_cli", *args], capture_output=True, text=True,
                          timeout=120, cwd=cwd)


def _png_dpi(path: Path) -> float:
    data = path.read_bytes()
    i = data.index(b"pHYs")
    ppm_x, ppm_y, unit = struct.unpack(">IIB", data[i + 4: i + 13])
    assert unit == 1 and ppm_x == ppm_y
    return ppm_x * 0.0254


def test_png_boards_are_detected_at_true_scale(tmp_path):
    r = _uvs("rig", "print", str(RIG), "-o", "rig.png", "--dpi", "200", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "square side 30.0 mm" in r.stdout and "marker side 22.0 mm" in r.stdout
    target = load_target(RIG)
    for i, spec in enumerate(target.boards):
        png = tmp_path / f"rig-{spec.name}.png"
        dpi = _png_dpi(png)
        assert dpi == pytest.approx(200, abs=0.01)
        gray = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
        cc, ci, _, _ = cv2.aruco.CharucoDetector(target.cv_board(i)).detectBoard(gray)
        assert ci is not None and len(ci) == spec.n_corners
        xy = cc.reshape(-1, 2)[np.argsort(ci.ravel())]
        nx = spec.squares[0] - 1
        step_px = np.median(np.linalg.norm(xy[1:nx] - xy[: nx - 1], axis=1))
        assert step_px / dpi * 25.4 == pytest.approx(spec.square_length * 1000, abs=0.15)


def test_pdf_pages_are_the_boards_in_millimetres(tmp_path):
    pytest.importorskip("matplotlib")
    r = _uvs("rig", "print", str(RIG), "-o", "rig.pdf", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    boxes = re.findall(rb"/MediaBox \[ ?0 0 ([\d.]+) ([\d.]+) ?\]", (tmp_path / "rig.pdf").read_bytes())
    assert len(boxes) == 2
    for w, h in boxes:
        w_mm, h_mm = float(w) / 72 * 25.4, float(h) / 72 * 25.4
        assert w_mm == pytest.approx(180 + 2 * 10, abs=0.5)      # board + 10 mm margins
        assert w_mm <= 210 and h_mm <= 297                         # fits A4


def test_points_targets_and_other_suffixes_are_refused(tmp_path):
    r = _uvs("rig", "print", str(ROOT / "fixtures" / "targets" / "box_points.yaml"), "-o", "x.png", cwd=tmp_path)
    assert r.returncode == 2 and "no boards" in r.stderr
    r = _uvs("rig", "print", str(RIG), "-o", "x.svg", cwd=tmp_path)
    assert r.returncode == 2 and ".pdf or .png" in r.stderr


def test_json_names_the_files_and_sizes(tmp_path):
    import json

    r = _uvs("rig", "print", str(RIG), "-o", "rig.png", "--dpi", "100", "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert [d["board"] for d in data] == ["A", "B"] and all((tmp_path / d["path"]).is_file() for d in data)
    assert data[0]["page_mm"][0] == pytest.approx(200, abs=0.5)
