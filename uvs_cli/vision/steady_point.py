"""Where the object looked at is, from a log's frames (``uvs init``): the part of the first frame
that stays nearest the image centre over the log.

A servo run keeps its camera on the object, so the object's image moves little against the image
centre while the background sweeps past. Corners of the first frame (Shi–Tomasi) are followed
frame to frame by pyramidal Lucas–Kanade, kept only while the forward-backward check holds
(``FB_MAX_PX``); each corner followed over ``MIN_FOLLOWED`` of the frames scores its mean
distance to the image centre. The steady point is the median first-frame position of the
``STEADY_FRACTION`` with the least scores. With too few corners followed, the image centre.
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
    for prev, nxt in zip(grays[:-1], grays[1:]):
        fwd, st, _ = cv2.calcOpticalFlowPyrLK(prev, nxt, cur.reshape(-1, 1, 2), None, **_LK)
        back, st2, _ = cv2.calcOpticalFlowPyrLK(nxt, prev, fwd, None, **_LK)
        fb = np.linalg.norm(back.reshape(-1, 2) - cur, axis=1)
        alive &= (st.ravel() == 1) & (st2.ravel() == 1) & (fb < FB_MAX_PX)
        cur = fwd.reshape(-1, 2)
        d = np.linalg.norm(cur - centre, axis=1)
        dist_sum[alive] += d[alive]
        seen[alive] += 1
    ok = seen >= MIN_FOLLOWED * len(grays)
    if np.count_nonzero(ok) < MIN_STEADY:
        return SteadyPoint(centre, f"{about} (too few corners followed through the log)")
    score = dist_sum[ok] / seen[ok]
    k = max(MIN_STEADY, int(round(STEADY_FRACTION * len(score))))
    best = np.argsort(score, kind="stable")[:k]
    xy = np.median(start[ok][best], axis=0).astype(np.float64)
    return SteadyPoint(xy, f"({xy[0]:.0f}, {xy[1]:.0f}) px in the first frame: there, the {k} of "
                           f"{int(np.count_nonzero(ok))} corners followed through {len(grays)} frames "
                           f"stay nearest {about} (mean {float(np.mean(score[best])):.0f} px "
                           "from it), so that is the object looked at, not the background")
