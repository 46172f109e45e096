"""Why a frame's measurement is not ok, in words a user can act on: which point was lost and why,
which family had too few lines left, which board was not found. Used for the refused desired
image's message and for the ``message`` of /uvs/quality."""

from __future__ import annotations

from typing import Any

import numpy as np

from uvs_cli.status import PointState, Status
from uvs_cli.vision.measurement import VP_CONDITIONING_MIN, VisionResult

__all__ = ["explain", "point_states", "present"]


def _is_points(target: Any) -> bool:
    return bool(target.named_points)


def _lost(corners: Any) -> tuple[str, ...]:
    return tuple(getattr(corners, "lost", ()) or ())


def _names(target: Any, idx) -> str:
    return ", ".join(target.names[i] for i in idx)


def _point_label(target: Any, i: int) -> str:
    o = list(target.o_points)
    return f"{target.names[i]} (O_{o.index(i) + 1})" if i in o else target.names[i]


def _families_short(target: Any, corners: Any) -> list[tuple[int, list[int]]]:
    """(family index, its lost points) for every family left with fewer than two lines."""
    pos = present(corners)
    out = []
    for k, fam in enumerate(target.families):
        whole = [p for p in fam if p[0] in pos and p[1] in pos]
        if len(whole) < 2:
            gone = sorted({i for p in fam for i in p if i not in pos})
            out.append((k, gone))
    return out


def _lost_words(target: Any, corners: Any, idx) -> str:
    lost = _lost(corners)
    parts = []
    for i in idx:
        why = lost[i] if i < len(lost) and lost[i] else "not tracked"
        parts.append(f"{_point_label(target, i)}: {why}")
    return "; ".join(parts)


def _points_reason(target: Any, corners: Any, vr: VisionResult) -> str:
    n = target.n_points
    pos = present(corners)
    missing_o = [i for i in target.o_points if i not in pos]
    short = _families_short(target, corners)
    bits = []
    if missing_o:
        bits.append("lost " + _lost_words(target, corners, missing_o))
    for k, gone in short:
        a, b = target.families[k][0]
        what = f"family {k + 1} ({target.names[a]}-{target.names[b]}, …)"
        bits.append(f"{what} has fewer than two lines" + (f" (lost {_lost_words(target, corners, gone)})" if gone else ""))
    if vr.status == Status.DEGENERATE_VANISHING_POINTS and "vp_conditioning" in vr.quality:
        bits.append(f"vanishing-point conditioning {vr.quality['vp_conditioning']:.3g} < "
                    f"{VP_CONDITIONING_MIN:g} (three directions nearly coplanar)")
    if not bits and len(pos) < n:
        bits.append(f"{n - len(pos)} of {n} points not tracked")
    return "; ".join(bits)


def _charuco_reason(target: Any, corners: Any, vr: VisionResult) -> str:
    bits = []
    boards = getattr(corners, "boards", ()) or ()
    for i, spec in enumerate(target.boards):
        n = len(boards[i]) if i < len(boards) else 0
        if n < 4:
            bits.append(f"board {spec.name}: {n} corner(s) found, 4 needed")
    bi, ids = target.coplanar
    if bi < len(boards):
        mask, _ = boards[bi].lookup(np.array(ids))
        if not mask.all() and len(boards[bi]) < 8:
            gone = [f"O_{k + 1} (corner {ids[k]})" for k in range(4) if not mask[k]]
            bits.append(f"{', '.join(gone)} of board {target.boards[bi].name} not found")
    if vr.status == Status.DEGENERATE_VANISHING_POINTS and "vp_conditioning" in vr.quality:
        bits.append(f"vanishing-point conditioning {vr.quality['vp_conditioning']:.3g} < "
                    f"{VP_CONDITIONING_MIN:g} (three directions nearly coplanar)")
    return "; ".join(bits)


def explain(target: Any, corners: Any, vr: VisionResult | None, status: str = "") -> str:
    """The reason of a frame that is not ok, in words ("" when there is nothing to add)."""
    if vr is None:
        return ""
    if vr.reason:
        return vr.reason
    if vr.status == Status.BAD_DEPTH:
        return "a depth ratio α_i is not positive (the points are not in front of the camera)"
    if corners is None:
        return ""
    if _is_points(target):
        return _points_reason(target, corners, vr)
    return _charuco_reason(target, corners, vr)


def present(corners: Any) -> set[int]:
    """Indices of the points a points-target frame holds (tracked or found again)."""
    if corners is None or not getattr(corners, "boards", None):
        return set()
    return set(np.asarray(corners.boards[0].ids, int).tolist())


def point_states(target: Any, corners: Any, before: set[int] | None = None
                 ) -> list[tuple[str, str, str]]:
    """(name, state, why) of every point of a points target in this frame: state "tracked",
    "redetected" or "lost" (why: the tracker's reason). A tracker that records a per-point state
    exposes it as ``corners.state`` (one string per point) and that is used as it is; otherwise
    a point held now that was not held in the previous frame (``before``) was found again."""
    if not _is_points(target) or corners is None:
        return []
    lost = _lost(corners)
    states = getattr(corners, "state", None)
    now = present(corners)
    out = []
    for i in range(target.n_points):
        why = lost[i] if i < len(lost) else ""
        if states is not None and i < len(states) and states[i]:
            st = str(states[i])
        elif i not in now:
            st = PointState.LOST
        elif before is not None and i not in before:
            st = PointState.REDETECTED
        else:
            st = PointState.TRACKED
        out.append((target.names[i], st, (why or "not tracked") if st == PointState.LOST else ""))
    return out
