"""Where the object looked at is, from a log's frames (``uvs init``): the part of the first frame
that stays nearest the image centre over the log.

A servo run keeps its camera on the object, so the object's image moves little against the image
centre while the background sweeps past. Corners of the first frame (Shi–Tomasi) are followed
frame to frame by pyramidal Lucas–Kanade, kept only while the forward-backward check holds
(``FB_MAX_PX``); each corner followed over ``MIN_FOLLOWED`` of the frames scores its mean
distance to the image centre. The steady point is the median first-frame position of the
``STEADY_FRACTION`` with the least scores. With too few corners followed, the image centre.

A camera that stood still (most followed corners moved less than ``STILL_PX`` over the log: an
object moved in front of a fixed camera, as in ViSP's mire-2) leaves the background nearest the
centre: then the object is what moved, and only the corners that moved more than ``MOVED_PX``
are scored.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

MAX_CORNERS = 300
FB_MAX_PX = 1.0
MIN_FOLLOWED = 0.5
STEADY_FRACTION = 0.1
MIN_STEADY = 5
STILL_PX = 2.0         # a corner that never moved further from its start: the background ...
STILL_SHARE = 0.5      # ... of a still camera, when this share of the followed corners are so
MOVED_PX = 10.0        # corners that moved further: the object moved before a still camera
_LK = dict(winSize=(21, 21), maxLevel=3,
           criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))


@dataclass(frozen=True)
class SteadyPoint:
    xy: np.ndarray          # (2,) px in the first frame
    why: str


def steady_point(grays: list[np.ndarray], mask: np.ndarray | None = None) -> SteadyPoint:
    """The steady point of consecutive frames ``grays`` (corners only where ``mask`` is set)."""
    h, w = grays[0].shape[:2]
    centre = np.array([(w - 1) / 2, (h - 1) / 2])
    about = "the image centre"
    if mask is not None:    # the user's box (--roi): the object is looked for around its centre
        ys, xs = np.nonzero(mask)
        centre = np.array([(xs.min() + xs.max()) / 2, (ys.min() + ys.max()) / 2])
        about = "the centre of the box given"
    p0 = cv2.goodFeaturesToTrack(grays[0], MAX_CORNERS, 0.01, 7, mask=mask)
    if len(grays) < 2 or p0 is None or len(p0) < MIN_STEADY:
        return SteadyPoint(centre, f"{about} (too few frames or corners to follow)")
    start = p0.reshape(-1, 2).astype(np.float32)
    cur, alive = start.copy(), np.ones(len(start), bool)
    dist_sum = np.linalg.norm(start - centre, axis=1)
    seen = np.ones(len(start))
    far = np.zeros(len(start))          # each corner's largest distance from where it started
    for prev, nxt in zip(grays[:-1], grays[1:]):
        fwd, st, _ = cv2.calcOpticalFlowPyrLK(prev, nxt, cur.reshape(-1, 1, 2), None, **_LK)
        back, st2, _ = cv2.calcOpticalFlowPyrLK(nxt, prev, fwd, None, **_LK)
        fb = np.linalg.norm(back.reshape(-1, 2) - cur, axis=1)
        alive &= (st.ravel() == 1) & (st2.ravel() == 1) & (fb < FB_MAX_PX)
        cur = fwd.reshape(-1, 2)
        d = np.linalg.norm(cur - centre, axis=1)
        dist_sum[alive] += d[alive]
        seen[alive] += 1
        far[alive] = np.maximum(far[alive], np.linalg.norm(cur - start, axis=1)[alive])
    ok = seen >= MIN_FOLLOWED * len(grays)
    if np.count_nonzero(ok) < MIN_STEADY:
        return SteadyPoint(centre, f"{about} (too few corners followed through the log)")
    still = ok & (far < STILL_PX)
    moved = ok & (far > MOVED_PX)
    # before a still camera the object is what moved: those corners are scored, not every one
    still_camera = (np.count_nonzero(still) >= STILL_SHARE * np.count_nonzero(ok)
                    and np.count_nonzero(moved) >= MIN_STEADY)
    pool = moved if still_camera else ok
    score = dist_sum / seen
    k = max(MIN_STEADY, int(round(STEADY_FRACTION * np.count_nonzero(pool))))
    best = np.flatnonzero(pool)[np.argsort(score[pool], kind="stable")[:k]]
    xy = np.median(start[best], axis=0).astype(np.float64)
    at = f"({xy[0]:.0f}, {xy[1]:.0f}) px in the first frame: "
    if still_camera:
        return SteadyPoint(xy, at + f"the camera stood still ({int(np.count_nonzero(still))} of the "
                                    f"corners followed through {len(grays)} frames moved less than "
                                    f"{STILL_PX:g} px), so the object is what moved: there, the "
                                    f"{len(best)} of {int(np.count_nonzero(moved))} corners that moved "
                                    f"more than {MOVED_PX:g} px nearest {about}")
    return SteadyPoint(xy, at + f"there, the {len(best)} of {int(np.count_nonzero(ok))} corners followed "
                                f"through {len(grays)} frames stay nearest {about} (mean "
                                f"{float(np.mean(score[best])):.0f} px from it), so that is the object "
                                "looked at, not the background")
