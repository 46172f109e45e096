"""foxglove.ImageAnnotations of one frame (SPEC §7 /uvs/annotations): the one builder of that
message, for the replay's channels and for whoever writes a log by hand (logs.writer).

Everything is drawn in pixel coordinates and stamped like the image, so Foxglove overlays it
there. Only plain arrays come in (no vision object), so this module sits with the writer.
"""

from __future__ import annotations

from typing import Any, Iterable, Sequence

import numpy as np

__all__ = ["clip_line", "image_annotations", "PointMark"]

GREEN = {"r": 0.1, "g": 0.9, "b": 0.2, "a": 1.0}
CYAN = {"r": 0.0, "g": 0.8, "b": 1.0, "a": 1.0}
ORANGE = {"r": 1.0, "g": 0.55, "b": 0.0, "a": 0.9}
RED = {"r": 1.0, "g": 0.15, "b": 0.15, "a": 1.0}
CLEAR = {"r": 0.0, "g": 0.0, "b": 0.0, "a": 0.0}
BLACK = {"r": 0.0, "g": 0.0, "b": 0.0, "a": 0.6}
WHITE = {"r": 1.0, "g": 1.0, "b": 1.0, "a": 0.8}
YELLOW = {"r": 1.0, "g": 0.9, "b": 0.0, "a": 0.9}
LINE_LOOP, LINE_LIST = 2, 4  # foxglove.PointsAnnotationType
# |e| below this is rounding (a frame at the goal, e = 0 up to the last bits of ln α): shown as 0,
# so that the text, printed to 3 digits, does not change with another CPU's last bit
E_ROUNDING = 1e-12

# (pixel or None, point name, state "tracked" / "redetected" / "lost", why) of a points target
PointMark = tuple[Any, str, str, str]


def clip_line(line: np.ndarray, width: int, height: int) -> list[tuple[float, float]] | None:
    """The segment of the homogeneous image line a·u + b·v + c = 0 inside [0,w]×[0,h], or None."""
    a, b, c = (float(x) for x in line)
    pts: list[tuple[float, float]] = []
    if abs(b) > 1e-12:
        for u in (0.0, float(width)):
            v = -(a * u + c) / b
            if 0.0 <= v <= height:
                pts.append((u, v))
    if abs(a) > 1e-12:
        for v in (0.0, float(height)):
            u = -(b * v + c) / a
            if 0.0 <= u <= width:
                pts.append((u, v))
    uniq: list[tuple[float, float]] = []
    for p in pts:
        if all(abs(p[0] - q[0]) + abs(p[1] - q[1]) > 1e-6 for q in uniq):
            uniq.append(p)
    return uniq[:2] if len(uniq) >= 2 else None


class _Draw:
    """Annotation records stamped ``ts``."""

    def __init__(self, stamp_ns: int) -> None:
        sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
        self.ts = {"sec": sec, "nsec": nsec}

    @staticmethod
    def pt(p: Any) -> dict:
        return {"x": float(p[0]), "y": float(p[1])}

    def circle(self, p: Any, color: dict, d: float, name: str | None = None) -> dict:
        c = {"timestamp": self.ts, "position": self.pt(p), "diameter": d, "thickness": 2.0,
             "fill_color": CLEAR, "outline_color": color, "metadata": []}
        if name:
            c["metadata"] = [{"key": "point", "value": name}]
        return c

    def poly(self, kind: int, points: Iterable[Any], color: dict, thickness: float) -> dict:
        return {"timestamp": self.ts, "type": kind, "points": [self.pt(p) for p in points],
                "outline_color": color, "outline_colors": [], "fill_color": CLEAR,
                "thickness": thickness, "metadata": []}

    def text(self, xy: tuple[float, float], text: str, size: float, color: dict,
             metadata: list[dict] | None = None) -> dict:
        return {"timestamp": self.ts, "position": {"x": xy[0], "y": xy[1]}, "text": text,
                "font_size": size, "text_color": color, "background_color": BLACK,
                "metadata": metadata or []}


def _corner_circles(d: _Draw, corners: Any) -> list[dict]:
    """Every corner vision used: white detected, yellow carried by the tracker (their pixels as
    plain floats: ~50 a frame, where reading two numpy scalars a corner cost more than the
    record)."""
    out: list[dict] = []
    for b in getattr(corners, "boards", None) or ():
        tracked = np.asarray(getattr(b, "tracked", np.zeros(len(b.ids), bool)), bool).tolist()
        xy = np.asarray(b.xy, float).reshape(-1, 2).tolist()
        out += [d.circle(p, YELLOW if tr else WHITE, 4.0) for p, tr in zip(xy, tracked)]
    return out


def _point_marks(d: _Draw, marks: Sequence[PointMark]) -> tuple[list[dict], list[dict]]:
    """Circles and labels of a points target's points (lost and redetected ones say so)."""
    circles: list[dict] = []
    texts: list[dict] = []
    for xy, name, state, why in marks:
        if xy is None:
            continue
        color = {"tracked": WHITE, "redetected": CYAN}.get(state, RED)
        circles.append(d.circle(xy, color, 7.0))
        label = name if state == "tracked" else f"{name} {state}" + (f" ({why})" if why else "")
        texts.append(d.text((float(xy[0]) + 5.0, float(xy[1]) - 5.0), label, 10.0, color,
                            [{"key": "point", "value": name}, {"key": "state", "value": state}]))
    return circles, texts


def image_annotations(stamp_ns: int, *, points: Any = None, points_des: Any = None,
                      lines: Sequence[Any] = (), size: tuple[int, int] | None = None,
                      status: str | None = None, e_norm: float | None = None, corners: Any = None,
                      point_marks: Sequence[PointMark] | None = None, outline: bool = True) -> dict:
    """foxglove.ImageAnnotations (json dict) of one frame: the corners vision used (``corners``,
    FrameCorners-like), O_1..O_4 (``points``, green), their desired positions (cyan) joined by
    the pixel error, the coplanar quadrilateral, the fitted family lines (orange; homogeneous,
    clipped to ``size`` = (w, h), skipped without it), the points of a points target, and, with
    ``status``, a status text and metadata. ``outline`` False leaves out the quadrilaterals and
    the error segments (the points alone are circled)."""
    d = _Draw(stamp_ns)
    circles = _corner_circles(d, corners)
    polys: list[dict] = []
    if points_des is not None:
        des = np.asarray(points_des)
        circles += [d.circle(p, CYAN, 10.0, f"O{i + 1} desired") for i, p in enumerate(des)]
        if outline:
            polys.append(d.poly(LINE_LOOP, list(des), CYAN, 1.0))
    if points is not None:
        cur = np.asarray(points).reshape(-1, 2)
        circles += [d.circle(p, GREEN, 12.0, f"O{i + 1}") for i, p in enumerate(cur)]
        if outline:
            polys.append(d.poly(LINE_LOOP, list(cur), GREEN, 2.0))
        if outline and points_des is not None:
            seg = [q for pair in zip(cur, np.asarray(points_des)) for q in pair]
            polys.append(d.poly(LINE_LIST, seg, RED, 1.5))
    if size is not None:
        segs: list[tuple[float, float]] = []
        for line in lines or []:
            s = clip_line(np.asarray(line, float), *size)
            if s:
                segs += s
        if segs:
            polys.append(d.poly(LINE_LIST, segs, ORANGE, 1.0))
    marks_c, marks_t = _point_marks(d, point_marks or ())
    circles += marks_c
    texts: list[dict] = []
    meta: list[dict] = []
    if status is not None:
        if e_norm is not None and abs(e_norm) < E_ROUNDING:
            e_norm = 0.0
        text = status if e_norm is None else f"{status}  |e| = {e_norm:.3g}"
        texts.append(d.text((8.0, 20.0), text, 16.0, GREEN if status in ("ok", "gap") else RED))
        meta.append({"key": "status", "value": status})
        if e_norm is not None:
            meta.append({"key": "e_norm", "value": f"{e_norm:.6g}"})
    # foxglove.ImageAnnotations of Foxglove schemas 2.1: root timestamp and metadata
    return {"timestamp": d.ts, "circles": circles, "points": polys, "texts": texts + marks_t,
            "metadata": meta}
