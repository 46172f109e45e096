"""uvs init's rig recognition measures each board's marker/square ratio from the images: against
boards drawn with a known ratio (cv2.aruco's own drawing, seen in perspective) and the shipped
rendered log."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from uvs_cli.vision.rig_guess import guess_rig
from uvs_testing import ROOT


def _board_views(ratio: float, squares=(7, 5), px: int = 48) -> list[np.ndarray]:
    """Five grey views of one ChArUco board (DICT_5X5_100, ids from 0), tilted by homographies."""
    dic = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_100)
    board = cv2.aruco.CharucoBoard(squares, 1.0, ratio, dic)
    w, h = squares[0] * px, squares[1] * px
    flat = board.generateImage((w + 2 * px, h + 2 * px), marginSize=px)
    out = []
    for k in range(5):
        a = 0.15 * (k - 2)
        src = np.float32([[0, 0], [w + 2 * px, 0], [w + 2 * px, h + 2 * px], [0, h + 2 * px]])
        dst = src * 0.8 + np.float32([[40 + 30 * a, 30], [40 - 30 * a, 30 + 40 * a],
                                      [40 - 20 * a, 30 - 40 * a], [40 + 20 * a, 30]])
        H = cv2.getPerspectiveTransform(src, dst)
        img = cv2.warpPerspective(flat, H, (640, 480), flags=cv2.INTER_AREA, borderValue=255)
        out.append(cv2.GaussianBlur(img, (3, 3), 0.7))
    return out


# the unrefined marker corners gave 0.485, 0.589, 0.687, 0.770 here; at 0.8 the marker's white
# margin is 4 px wide, and the chessboard's edges pull on the refinement
@pytest.mark.parametrize("ratio, tol", [(0.5, 0.006), (0.6, 0.006), (0.7, 0.006), (0.8, 0.012)])
def test_the_marker_ratio_is_measured_to_a_percent(ratio, tol):
    rig = guess_rig(_board_views(ratio))
    assert rig is not None and len(rig.boards) == 1
    assert rig.boards[0].squares == (7, 5)
    assert rig.boards[0].marker_ratio == pytest.approx(ratio, abs=tol)


def test_the_rendered_rig_s_ratio():
    """The shipped approach.mcap renders fixtures/targets/two_face_charuco.yaml: 0.022/0.030."""
    from uvs_cli.logs.reader import frame_of, open_log
    from uvs_cli.vision.detect import to_gray

    r = open_log(ROOT / "fixtures" / "logs" / "approach.mcap")
    topic = r.choose_topic(None)
    ims = [to_gray(frame_of(m, True, True).image) for m in r.iter_raw() if m.topic == topic]
    rig = guess_rig([ims[int(i)] for i in np.linspace(0, len(ims) - 1, 5)])
    assert [b.marker_ratio for b in rig.boards] == pytest.approx([0.022 / 0.030] * 2, abs=0.005)
