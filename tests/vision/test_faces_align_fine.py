"""The refinement of a face against its template (vision.faces_align.align) on a texture of
sharp, fine cells (a 24 x 24 black-and-white checker, like printed tags): started a few tenths
of a pixel off, it must land on the true corners. Gauss–Newton at the finest level alone
wandered off from 0.3 px (NCC 0, pixels away); coarse to fine converges (from 0.4 px it
does not always: its basin is that of the level above, about half a pixel here)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from uvs_cli.sim.render_box import Box, FaceTexture, face_corners_px, face_to_image, render_box, turn_poses
from uvs_cli.vision.faces import NCC_MIN
from uvs_cli.vision.faces_align import align, make_template

A = np.array([[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]])
SIZE = (640, 480)
BOX = Box(textures=tuple((f, FaceTexture(24, 20, 230)) for f in ("top", "front", "right", "back", "left", "bottom")))


@pytest.fixture(scope="module")
def views():
    poses = turn_poses(12, 20.0, 32.0, box=BOX)
    R0, t0 = poses[0]
    g0 = render_box(BOX, A, R0, t0, SIZE)
    t = make_template(g0, face_to_image(BOX, "front", A, R0, t0), face_corners_px(BOX, "front", A, R0, t0))
    out = []
    for k in (6, 11):
        R, tc = poses[k]
        g = render_box(BOX, A, R, tc, SIZE, noise_sigma=1.0, rng=np.random.default_rng(k))
        out.append((g, face_to_image(BOX, "front", A, R, tc), face_corners_px(BOX, "front", A, R, tc)))
    return t, out


@pytest.mark.parametrize("offset_px", [0.2, 0.3])
def test_a_fine_binary_texture_is_aligned_from_a_start_tenths_of_a_pixel_off(views, offset_px):
    t, frames = views
    rng = np.random.default_rng(1)
    for g, H, c in frames:
        W_true = H @ np.linalg.inv(t.H)
        for _ in range(5):
            start = c + rng.normal(size=(4, 2)) * offset_px
            P = cv2.getPerspectiveTransform(c.astype(np.float32), start.astype(np.float32))
            al = align(t, g, P @ W_true)
            got = cv2.perspectiveTransform(t.corners.reshape(-1, 1, 2), al.W).reshape(-1, 2)
            assert np.max(np.linalg.norm(got - c, axis=1)) < 0.5
            assert al.ncc >= NCC_MIN and al.inliers >= 0.9
