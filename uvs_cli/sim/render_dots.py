"""Rendered scenes with known answers for the dots and faces proposers (tests, docs' images).

``render_dot_grid``: a plate of discs (dark on light, or bright on dark) on a cluttered
background, drawn supersampled with sub-pixel centres (cv2.circle's ``shift``), area-averaged
down, blurred a little (the camera's optics) and noised (sim.render.finish_render); the true
centres are returned. Pixel centres follow OpenCV: pixel (i, j) covers [i - ½, i + ½].

``shaded_box``: the cube of sim.render_box with a smooth random texture on each face and each
face lit differently (a real object's faces seldom have one brightness), so its creases are
edges.
"""

from __future__ import annotations

import cv2
import numpy as np

from uvs_cli.sim.render import finish_render
from uvs_cli.sim.render_box import Box, NoiseTexture

SUPERSAMPLE = 8


def _sub(x: float, s: int) -> int:
    """A pixel coordinate as cv2's fixed-point (shift 4) supersampled coordinate."""
    return int(round((x * s + (s - 1) / 2) * 16))


def render_dot_grid(size: tuple[int, int] = (384, 288), rows: int = 3, cols: int = 4,
                    origin: tuple[float, float] = (150.3, 110.6), step: tuple[float, float] = (27.7, 26.9),
                    radius: float = 5.2, polarity: str = "bright", noise_sigma: float = 1.5,
                    blur_sigma: float = 0.7, seed: int = 0, clutter: bool = True,
                    stray_dots: list[tuple[float, float]] = (),
                    background_shift: tuple[float, float] = (0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """(grey image (h, w) uint8, true centres (rows*cols, 2) row by row). The plate (black under
    bright dots, white under dark ones) spans the grid with a margin of one step; ``clutter``
    adds rectangles of random grey levels around it; ``stray_dots``: more dots, of the plate's
    polarity, off the plate (on the background); ``background_shift``: px by which the clutter
    and the stray dots are moved (the background sweeping past as the camera turns)."""
    w, h = size
    s = SUPERSAMPLE
    rng = np.random.default_rng(seed)
    canvas = np.full((h * s, w * s), 128, np.uint8)
    if clutter:
        for _ in range(60):
            x0, y0 = rng.uniform(-w / 2, 1.5 * w) + background_shift[0], rng.uniform(-h / 2, 1.5 * h) + background_shift[1]
            x1, y1 = x0 + rng.uniform(20, 120), y0 + rng.uniform(20, 90)
            cv2.rectangle(canvas, (_sub(x0, s), _sub(y0, s)), (_sub(x1, s), _sub(y1, s)),
                          int(rng.integers(40, 220)), -1, cv2.LINE_AA, shift=4)
    ground, ink = (20, 235) if polarity == "bright" else (235, 20)
    ox, oy = origin
    sx, sy = step
    cv2.rectangle(canvas, (_sub(ox - sx, s), _sub(oy - sy, s)),
                  (_sub(ox + cols * sx, s), _sub(oy + rows * sy, s)), ground, -1, cv2.LINE_AA, shift=4)
    centres = np.array([[ox + c * sx, oy + r * sy] for r in range(rows) for c in range(cols)], float)
    strays = [(u + background_shift[0], v + background_shift[1]) for u, v in stray_dots]
    for u, v in list(centres) + strays:
        cv2.circle(canvas, (_sub(u, s), _sub(v, s)), int(round(radius * s * 16)), ink, -1, cv2.LINE_AA, shift=4)
    img = finish_render(canvas, s, 0.0, None, "render_dot_grid")
    if blur_sigma > 0:
        img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), blur_sigma)
        img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    if noise_sigma > 0:
        noisy = img.astype(np.float32) + rng.standard_normal(img.shape, dtype=np.float32) * np.float32(noise_sigma)
        img = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
    return img, centres


def shaded_box(seed: int = 0, side: float = 0.2) -> Box:
    """The cube with each visible face's texture in its own band of grey levels: the top lit,
    the front in half light, the right in shade."""
    bands = {"top": (150, 250), "front": (70, 170), "right": (10, 100)}
    textures = tuple((f, NoiseTexture(8, seed + 7 * k, *bands.get(f, (60, 200))))
                     for k, f in enumerate(("top", "front", "right", "back", "left", "bottom")))
    return Box(side=side, textures=textures)
