"""Do proposed dots all lie on one plane? The controller cannot use them if they do.

R̄ is reconstructed from vanishing points in at least three directions that are not on one
plane (SPEC §2), so a dots target whose dots all lie on one face (a single plate, the one face
of a cube the first frame shows) cannot be completed, whatever families the user writes in.
One image cannot tell; the motion over the log can: the points of one plane move by one
homography between any two images, while points off it move apart from it by their parallax.

``plane_check`` follows the dots (vision.dots.DotTracker, as a dots target is followed) through
frames spread over the log and fits one homography (the conditioned DLT) from the first frame's
dots to each later frame's. The dots look like one plane when every frame in which they moved
at least ``MIN_MOTION_PX`` keeps them within ``ONE_PLANE_RMS_PX`` RMS of their homography. One
plane's dots fit it to their centroids' noise: 0.02 px on rendered frames, 0.05 px on ViSP's
``cube/`` sequence (its front face). Two faces of a 12 cm box at 1 m, seen by a camera that moved
5 cm sideways, miss it by 0.19 px, and by 0.42 px after 10 cm (tests/vision/test_one_plane.py).
A camera that only turned, or moved little, also moves every point by one homography, so the
finding is a warning to check, never a refusal.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import yaml

from uvs_cli.files import write_text

from uvs_cli.geometry.homography import dlt
from uvs_cli.vision.dots import DotTracker
from uvs_cli.vision.features import homogeneous

__all__ = ["PlaneCheck", "plane_check", "from_frame", "note_one_plane", "ONE_PLANE_RMS_PX", "MIN_MOTION_PX"]

ONE_PLANE_RMS_PX = 0.15    # one homography fits one plane's dot centroids (0.02-0.05 px) within this
MIN_MOTION_PX = 10.0       # the dots' median image motion that makes a frame tell
MIN_DOTS = 6               # dots followed into a frame for its homography to have redundancy


@dataclass(frozen=True)
class PlaneCheck:
    frames: int         # frames in which enough dots were followed and had moved
    rms_px: float       # the largest RMS residual of one homography over those frames (nan: none)
    one_plane: bool     # every such frame fits one homography within ONE_PLANE_RMS_PX
    looked: int = 0     # later frames the dots were looked for in
    followed: int = 0   # ... of them, those where MIN_DOTS or more were followed

    @property
    def lost(self) -> bool:
        """The dots were followed into none of the later frames looked at."""
        return self.looked > 0 and self.followed == 0

    def words(self, n_dots: int) -> str:
        """The finding for the user: the dots look like one plane, or they could not be followed
        at all (then nothing could be told); "" otherwise."""
        if self.lost:
            return (f"the {n_dots} dots could not be followed into any of the {self.looked} later "
                    f"frames looked at, so whether they lie on one plane is not known; a replay "
                    f"follows them from frame to frame and refuses a frame where they are lost "
                    f"(they must stay in view, with small steps between frames)")
        if not self.one_plane:
            return ""
        return (f"over {self.frames} frames of the log the {n_dots} dots move by one homography "
                f"(within {self.rms_px:.2f} px RMS): they look like one plane (or the camera only "
                f"turned or moved little), and R̄ needs dots off it, on a second face")


def plane_check(grays: Sequence[np.ndarray], xy: np.ndarray, polarity: str) -> PlaneCheck:
    """Whether the dots at ``xy`` in ``grays[0]`` move as one plane through ``grays`` (module
    docstring)."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    if len(grays) < 2 or len(xy) < MIN_DOTS:
        return PlaneCheck(0, float("nan"), False)
    tracker = DotTracker(xy, polarity)
    first, _ = tracker.update(grays[0])
    worst, frames, followed = 0.0, 0, 0
    for gray in grays[1:]:
        cur, _ = tracker.update(gray)
        both = np.isfinite(first).all(axis=1) & np.isfinite(cur).all(axis=1)
        if both.sum() < MIN_DOTS:
            continue
        followed += 1
        a, b = first[both], cur[both]
        if float(np.median(np.linalg.norm(b - a, axis=1))) < MIN_MOTION_PX:
            continue
        H = dlt(homogeneous(a), homogeneous(b))
        p = homogeneous(a) @ H.T
        with np.errstate(divide="ignore", invalid="ignore"):
            rms = float(np.sqrt(np.mean(np.sum((p[:, :2] / p[:, 2:3] - b) ** 2, axis=1))))
        if not np.isfinite(rms):
            continue
        worst, frames = max(worst, rms), frames + 1
    looked = len(grays) - 1
    if not frames:
        return PlaneCheck(0, float("nan"), False, looked, followed)
    return PlaneCheck(frames, worst, worst < ONE_PLANE_RMS_PX, looked, followed)


def from_frame(frames: Sequence[tuple[int, np.ndarray]], index: int, gray: np.ndarray) -> list[np.ndarray]:
    """The images to follow a template of frame ``index`` (``gray``) through, of ``frames``
    ((index, grey) spread over the log): those after it in order, or, where fewer follow it
    than precede it (a template of the last frame), those before it backwards."""
    after = [g for k, g in frames if k > index]
    before = [g for k, g in reversed(frames) if k < index]
    return [gray] + (after if len(after) >= len(before) else before)


def note_one_plane(target: Path, grays: Sequence[np.ndarray]) -> tuple[str, bool]:
    """plane_check of the dots of the template ``target`` just written (from ``grays[0]``, with
    the template's polarity): its words ("" when there is nothing to say) and whether the dots
    look like one plane. The words are also put at the top of the template, above its first
    key, for the user who edits it."""
    text = Path(target).read_text()
    doc = yaml.safe_load(text) or {}
    xy = np.array([p for p in (doc.get("points") or {}).values()], float).reshape(-1, 2)
    check = plane_check(grays, xy, str(doc.get("polarity", "dark")))
    words = check.words(len(xy))
    if words:
        head, sep, rest = text.partition("\nkind:")
        write_text(target, f"{head}\n# Note: {words}.{sep}{rest}")
    return words, check.one_plane
