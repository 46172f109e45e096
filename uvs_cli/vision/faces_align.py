"""A face's template and its alignment to an image: inverse-compositional Gauss–Newton on a
subset of pixels (the refinement step of vision.faces).

The template is the face as seen in one frame (not rectified: no resampling blur), at three
pyramid levels. At each level only the pixels of strongest gradient are kept, spread over the
face by a grid (about ``SAMPLES`` of them), away from the face's border, where the background
shows through. The warp W maps template pixels to image pixels, a homography; the
inverse-compositional update (Baker & Matthews 2004) W <- W ∘ ΔW(Δp)⁻¹ has a Jacobian that
depends on the template alone, so each iteration only samples the image at the warped pixels
(a fraction of a millisecond for ``SAMPLES`` of them, where cv2.findTransformECC works over
every pixel of the face and of an image pyramid). ΔW is parameterised in the template's own
conditioned coordinates (centred, unit RMS radius), so the eight parameters are of like scale;
the convergence test is in pixels (no face corner moves more than ``STEP_TOL_PX``).

Gain and bias between template and image are fitted each iteration with the samples' weights
of the previous one (the image is normalised to the template), and the residuals are weighted
by Tukey's biweight, so a highlight or an occluding hand weighs nothing; the verdict (NCC) is
on the samples that match, with their fraction. The level used is the one whose pixels are
nearest in size to the image's at the face (the template is taken from one view; the face may
now be seen larger or smaller).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

SAMPLES = 700          # pixels kept per level (most gradient, spread over a grid)
GRID_CELLS = 12         # per side of the face's bounding box, for the spread
BORDER_FRACTION = 0.06  # of the face's size: pixels nearer its border than this are not used
MIN_SAMPLES = 60        # fewer usable pixels than this at a level: the level is not used
LEVELS = 3
STEP_TOL_PX = 5e-3      # converged when no face corner moves more than this (px)
MAX_ITERATIONS = 40
TUKEY_C = 4.685         # Tukey biweight threshold, in robust σ (from the median |residual|)


@dataclass(frozen=True)
class Level:
    """One pyramid level of a template: sample pixels (level coordinates), their values,
    steepest-descent rows and the coordinate conditioning N (x̃ = N x)."""

    scale: float            # level pixel = scale x template pixel (1, 2, 4)
    xy: np.ndarray          # (n,2) float64, level pixels
    values: np.ndarray      # (n,) float64
    sd: np.ndarray          # (n,8) ∂T(ΔW(x; p))/∂p at p = 0
    N: np.ndarray           # (3,3) conditioning of level coordinates
    corners: np.ndarray     # (4,2) the face corners, level pixels


@dataclass(frozen=True)
class Template:
    """A face seen in one frame: the image, H_t (metres -> that frame's pixels), its levels."""

    gray: np.ndarray
    H: np.ndarray
    corners: np.ndarray     # (4,2) template pixels
    levels: tuple[Level, ...]


def _conditioning(xy: np.ndarray) -> np.ndarray:
    c = xy.mean(axis=0)
    s = float(np.sqrt(np.mean(np.sum((xy - c) ** 2, axis=1)))) or 1.0
    return np.array([[1 / s, 0, -c[0] / s], [0, 1 / s, -c[1] / s], [0, 0, 1.0]])


def _face_mask(shape: tuple[int, int], corners: np.ndarray, inset: float) -> np.ndarray:
    """uint8 mask of the quadrilateral shrunk towards its centre by ``inset`` (a fraction)."""
    c = corners.mean(axis=0)
    q = c + (corners - c) * (1.0 - 2.0 * inset)
    mask = np.zeros(shape, np.uint8)
    cv2.fillConvexPoly(mask, np.round(q * 16).astype(np.int32), 255, lineType=cv2.LINE_8, shift=4)
    return mask


def face_mask(shape: tuple[int, int], corners: np.ndarray, inset: float = BORDER_FRACTION) -> np.ndarray:
    """Public: the face's inset mask (for feature detection inside a face)."""
    return _face_mask(shape, np.asarray(corners, float), inset)


def _level(img: np.ndarray, corners: np.ndarray, scale: float) -> Level | None:
    g = img.astype(np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3, scale=1 / 8)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3, scale=1 / 8)
    mask = _face_mask(img.shape, corners, BORDER_FRACTION) > 0
    # one pixel of margin for the Sobel stencil
    mask[:1], mask[-1:], mask[:, :1], mask[:, -1:] = False, False, False, False
    ys, xs = np.nonzero(mask)
    if len(xs) < MIN_SAMPLES:
        return None
    mag = (gx[ys, xs] ** 2 + gy[ys, xs] ** 2).astype(np.float64)
    # spread: the strongest pixels of each grid cell, each cell's quota alike
    x0, y0, x1, y1 = xs.min(), ys.min(), xs.max() + 1, ys.max() + 1
    cell = (np.minimum((xs - x0) * GRID_CELLS // max(1, x1 - x0), GRID_CELLS - 1) * GRID_CELLS
            + np.minimum((ys - y0) * GRID_CELLS // max(1, y1 - y0), GRID_CELLS - 1))
    quota = max(1, SAMPLES // (GRID_CELLS * GRID_CELLS))
    order = np.lexsort((-mag, cell))                 # by cell, strongest first (stable)
    rank = np.arange(len(order)) - np.searchsorted(cell[order], cell[order])
    keep = order[(rank < quota) & (mag[order] > 1e-6)]
    if len(keep) < MIN_SAMPLES:
        return None
    xy = np.column_stack([xs[keep], ys[keep]]).astype(np.float64)
    N = _conditioning(xy)
    u, v = (xy @ N[:2, :2].T + N[:2, 2]).T
    s = N[0, 0]
    # ∂x/∂p of x(p) = N⁻¹ (I + D(p)) N x at p = 0, D = [[p1 p2 p3] [p4 p5 p6] [p7 p8 0]]
    zero, one = np.zeros_like(u), np.ones_like(u)
    Jx = np.stack([u, v, one, zero, zero, zero, -u * u, -u * v], axis=1) / s
    Jy = np.stack([zero, zero, zero, u, v, one, -u * v, -v * v], axis=1) / s
    sd = gx[ys[keep], xs[keep]][:, None] * Jx + gy[ys[keep], xs[keep]][:, None] * Jy
    return Level(scale, xy, g[ys[keep], xs[keep]].astype(np.float64), sd.astype(np.float64), N,
                 corners.copy())


def make_template(gray: np.ndarray, H: np.ndarray, corners: np.ndarray) -> Template | None:
    """The template of a face seen in ``gray`` through H (metres -> pixels) with pixel corners
    ``corners``, cropped to the face (``Template.H`` and ``corners`` are in the crop's pixels);
    None when no level has enough textured pixels."""
    # the face's bounding box only (+ a margin for the gradient stencil): H and the corners
    # are moved into the crop's pixels
    c = np.asarray(corners, float)
    h, w = gray.shape
    x0, y0 = (max(0, int(np.floor(v)) - 2) for v in c.min(axis=0))
    x1, y1 = min(w, int(np.ceil(c[:, 0].max())) + 3), min(h, int(np.ceil(c[:, 1].max())) + 3)
    if x1 - x0 < 8 or y1 - y0 < 8:
        return None
    gray = np.ascontiguousarray(gray[y0:y1, x0:x1])
    shift = np.array([[1.0, 0, -x0], [0, 1.0, -y0], [0, 0, 1.0]])
    H, c = shift @ np.asarray(H, float), c - [x0, y0]
    corners = c
    levels, img = [], gray
    for k in range(LEVELS):
        scale = float(2 ** k)
        lv = _level(img, c, scale)
        if lv is not None:
            levels.append(lv)
        if min(img.shape) < 32:
            break
        img = cv2.pyrDown(img)
        c = c / 2.0                     # pyrDown keeps the even pixels: level pixel i = 2i below
    if not levels:
        return None
    return Template(gray, np.asarray(H, float), np.asarray(corners, float), tuple(levels))


@dataclass(frozen=True)
class Alignment:
    W: np.ndarray           # (3,3) template pixels -> image pixels
    ncc: float              # normalised correlation of the matching samples at the solution
    rms: float              # RMS residual (grey levels, after gain and bias)
    inside: float           # fraction of the samples that fell inside the image
    iterations: int
    converged: bool
    level: int
    inliers: float = 0.0    # fraction of the inside samples that match (Tukey weight > 0)


def _pick_level(t: Template, W: np.ndarray) -> int:
    """The level whose pixel size is nearest the image's at the face: W's local scale at the
    face centre (image px per template px), times the level's scale, closest to one."""
    c = t.corners.mean(axis=0)
    q = W @ np.array([c[0], c[1], 1.0])
    J = (W[:2, :2] - np.outer(q[:2] / q[2], W[2, :2])) / q[2]
    m = np.sqrt(abs(np.linalg.det(J)))
    best = min(range(len(t.levels)), key=lambda k: abs(np.log(max(m * t.levels[k].scale, 1e-9))))
    return best


def _sample(img: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Bilinear samples of a float32 image at (n,2) pixels inside it, in float64 (numpy, not
    cv2.remap: remap rounds the coordinates to 1/32 pixel, and its SIMD paths differ)."""
    h, w = img.shape
    x = np.clip(xy[:, 0], 0, w - 1)
    y = np.clip(xy[:, 1], 0, h - 1)
    x0 = np.minimum(np.floor(x).astype(np.intp), w - 2)
    y0 = np.minimum(np.floor(y).astype(np.intp), h - 2)
    fx, fy = x - x0, y - y0
    flat = img.reshape(-1)
    i = y0 * w + x0
    a, b, c, d = flat[i], flat[i + 1], flat[i + w], flat[i + w + 1]
    return (a * (1 - fx) * (1 - fy) + b * fx * (1 - fy) + c * (1 - fx) * fy + d * fx * fy).astype(np.float64)


def align(t: Template, image: np.ndarray, W0: np.ndarray, level: int | None = None,
          max_iterations: int = MAX_ITERATIONS) -> Alignment:
    """Refine W0 (template pixels -> image pixels) by inverse-compositional Gauss–Newton on the
    template's samples, coarse to fine: first at the level above ``_pick_level``'s (when there
    is one), then at that level from the coarse solution; a given ``level`` is used alone.
    ``image``: grey uint8 or float32. The solution's NCC, residual and inside fraction let the
    caller judge it.

    Why coarse first: on a texture of sharp, fine detail (the black-and-white cells of printed
    tags) the samples of strongest gradient sit on edges a pixel wide, where the linearisation
    holds over a fraction of a pixel; started 0.3 px off, Gauss–Newton at the finest level
    wandered off (NCC 0.66, then 46 px away on the next frame) where the level above converged
    from the same start. The coarse level's blur widens that basin, and the fine level then
    only polishes; when it ends matching worse than where it started, its start is kept."""
    img = image.astype(np.float32) if image.dtype != np.float32 else image
    if level is not None:
        return _align_level(t, img, W0, level, max_iterations)
    k = _pick_level(t, W0)
    if k + 1 == len(t.levels):
        return _align_level(t, img, W0, k, max_iterations)
    coarse = _align_level(t, img, W0, k + 1, max_iterations)
    if not (coarse.inside >= 0.5 and coarse.ncc > 0.0):
        return _align_level(t, img, W0, k, max_iterations)
    fine = _align_level(t, img, coarse.W, k, max_iterations)
    # the fine level only polishes: where it ends matching worse than the coarse solution
    # does at the fine level, the coarse solution is kept (judged at the fine level)
    start = _align_level(t, img, coarse.W, k, 0)
    if fine.ncc >= start.ncc:
        return fine
    return Alignment(start.W, start.ncc, start.rms, start.inside, coarse.iterations, coarse.converged,
                     k, start.inliers)


def _warped(X: np.ndarray, W: np.ndarray, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The samples X (n,3, homogeneous level px) through W: their image pixels (n,2) and which
    of them fall in front of the camera and inside an image of ``shape`` (h, w)."""
    h, w = shape[:2]
    q = X @ W.T
    y = q[:, :2] / q[:, 2:3]
    return y, (q[:, 2] > 0) & (y[:, 0] >= 0) & (y[:, 1] >= 0) & (y[:, 0] <= w - 1) & (y[:, 1] <= h - 1)


def _align_level(t: Template, img: np.ndarray, W0: np.ndarray, k: int, max_iterations: int) -> Alignment:
    """align at level k alone (img float32)."""
    lv = t.levels[k]
    S = np.diag([lv.scale, lv.scale, 1.0])               # level px -> template px
    W = np.asarray(W0, float) @ S                        # level px -> image px
    Ninv = np.linalg.inv(lv.N)
    X = np.column_stack([lv.xy, np.ones(len(lv.xy))])
    Cn = np.column_stack([lv.corners, np.ones(4)])
    prior = np.ones(len(lv.xy))          # each sample's weight of the previous iteration
    converged, it = False, 0
    for it in range(1, max_iterations + 1):
        y, inside = _warped(X, W, img.shape)
        if inside.sum() < MIN_SAMPLES:
            break
        I = _sample(img, y[inside])
        T = lv.values[inside]
        e = _photometric_residual(I, T, prior[inside])
        if e is None:
            break
        wt = _tukey(e)
        prior[inside] = wt
        sd = lv.sd[inside]
        Hs = sd.T @ (sd * wt[:, None])
        try:
            dp = np.linalg.solve(Hs, sd.T @ (wt * e))
        except np.linalg.LinAlgError:
            break
        D = np.eye(3) + np.array([[dp[0], dp[1], dp[2]], [dp[3], dp[4], dp[5]], [dp[6], dp[7], 0.0]])
        W_new = W @ Ninv @ np.linalg.inv(D) @ lv.N
        c_old, c_new = Cn @ W.T, Cn @ W_new.T
        move = np.max(np.linalg.norm(c_new[:, :2] / c_new[:, 2:3] - c_old[:, :2] / c_old[:, 2:3], axis=1))
        W = W_new / np.linalg.norm(W_new)
        if move < STEP_TOL_PX:
            converged = True
            break
    y, inside = _warped(X, W, img.shape)
    ncc, rms = 0.0, float("inf")
    # the verdict on the samples that match (a covered part of the face is not held against
    # the rest), with the fraction of them
    if inside.sum() >= MIN_SAMPLES:
        I, T = _sample(img, y[inside]), lv.values[inside]
        e = _photometric_residual(I, T, prior[inside])
        keep = _tukey(e) > 0 if e is not None else np.zeros(len(I), bool)
        ncc, rms = _match(I[keep], T[keep]) if keep.sum() >= MIN_SAMPLES else (0.0, float("inf"))
        inliers = float(keep.mean())
    else:
        inliers = 0.0
    Wt = W @ np.linalg.inv(S)
    return Alignment(Wt / np.linalg.norm(Wt), ncc, rms, float(inside.mean()), it, converged, k, inliers)


def _photometric_residual(I: np.ndarray, T: np.ndarray, w: np.ndarray) -> np.ndarray | None:
    """I normalised to the template (I ≈ g T + b, g and b fitted with the samples' weights w of
    the previous iteration, so that a covered part does not bend them) minus T; None when the
    fit has no positive gain."""
    sw = float(w.sum())
    if not sw > 0:
        return None
    Tm, Im = float(w @ T) / sw, float(w @ I) / sw
    Tc, Ic = T - Tm, I - Im
    var_t = float(w @ (Tc * Tc))
    g = float(w @ (Tc * Ic)) / var_t if var_t > 0 else 0.0
    if not g > 1e-3:
        return None
    return Ic / g - Tc


def _tukey(e: np.ndarray) -> np.ndarray:
    """Tukey's biweight of residuals e, scale from their median absolute value: a sample
    beyond TUKEY_C robust σ (a covered part of the face, a highlight) weighs nothing."""
    sigma = 1.4826 * float(np.median(np.abs(e))) + 1e-6
    u = e / (TUKEY_C * sigma)
    return np.where(np.abs(u) < 1.0, (1.0 - u * u) ** 2, 0.0)


def _match(I: np.ndarray, T: np.ndarray) -> tuple[float, float]:
    """(NCC, RMS residual after gain and bias) of matching samples."""
    Ic, Tc = I - I.mean(), T - T.mean()
    st, si = float(np.sum(Tc ** 2)), float(np.sum(Ic ** 2))
    d = np.sqrt(st * si)
    ncc = float(np.sum(Ic * Tc) / d) if d > 0 else 0.0
    g = float(np.sum(Ic * Tc) / st) if st > 0 else 0.0
    rms = float(np.sqrt(np.mean((Ic / g - Tc) ** 2))) if g > 1e-3 else float("inf")
    return ncc, rms


def _level_residual(t: Template, img: np.ndarray, W: np.ndarray, k: int):
    """At level k and warp W (template px -> image px): the inside samples' residuals (after
    gain and bias), Tukey weights and steepest-descent rows; None with too few inside."""
    lv = t.levels[k]
    S = np.diag([lv.scale, lv.scale, 1.0])
    y, inside = _warped(np.column_stack([lv.xy, np.ones(len(lv.xy))]), np.asarray(W, float) @ S, img.shape)
    if inside.sum() < MIN_SAMPLES:
        return None
    I, T = _sample(img, y[inside]), lv.values[inside]
    e = _photometric_residual(I, T, np.ones(len(T)))
    if e is None:
        return None
    return e, _tukey(e), lv.sd[inside], I, T


def corner_information(t: Template, image: np.ndarray, W: np.ndarray) -> np.ndarray | None:
    """What the face's texture says about where its four corners are in the image, at the warp
    W (template px -> image px): the information matrix (inverse covariance, px⁻²) of the
    corners' pixels (x1, y1, …, x4, y4), from the Gauss–Newton matrix of the alignment at the
    level ``align`` uses (Tukey-weighted samples, the residuals' variance), carried from the
    warp's eight parameters to the corners. A direction the texture hardly pins (the far
    corners of a face seen obliquely, or whose relief shifts with the view) has little
    information. None where too few samples fall inside the image."""
    img = image.astype(np.float32) if image.dtype != np.float32 else image
    k = _pick_level(t, W)
    got = _level_residual(t, img, W, k)
    if got is None:
        return None
    e, wt, sd, _, _ = got
    dof = float(wt.sum()) - 8.0
    if not dof > 0:
        return None
    var = float(wt @ (e * e)) / dof
    if not var > 0:
        return None
    info_p = sd.T @ (sd * wt[:, None]) / var
    # the corners as functions of the template-side parameters p (x = N⁻¹ (I + D(p)) N x at
    # the template, W ∘ ΔW(p)⁻¹ at the image, as _align_level steps): their Jacobian at p = 0
    lv = t.levels[k]
    S = np.diag([lv.scale, lv.scale, 1.0])
    Cn = np.column_stack([lv.corners, np.ones(4)]) @ lv.N.T      # conditioned corners
    u, v = Cn[:, 0] / Cn[:, 2], Cn[:, 1] / Cn[:, 2]
    M = np.asarray(W, float) @ S @ np.linalg.inv(lv.N)            # conditioned -> image px
    J = np.zeros((8, 8))
    for i in range(4):
        # ΔW(p)⁻¹ ≈ I − D(p): the conditioned corner moves by −D(p) (u, v, 1)
        dX = -np.array([[u[i], v[i], 1, 0, 0, 0, 0, 0], [0, 0, 0, u[i], v[i], 1, 0, 0],
                        [0, 0, 0, 0, 0, 0, u[i], v[i]]])
        X = M @ np.array([u[i], v[i], 1.0])
        dpi = np.array([[1 / X[2], 0, -X[0] / X[2] ** 2], [0, 1 / X[2], -X[1] / X[2] ** 2]])
        J[2 * i:2 * i + 2] = dpi @ M @ dX
    try:
        Ji = np.linalg.inv(J)
    except np.linalg.LinAlgError:
        return None
    L = Ji.T @ info_p @ Ji
    return 0.5 * (L + L.T)


def match_at(t: Template, image: np.ndarray, W: np.ndarray) -> float:
    """The NCC of the template's matching samples at the warp W, at the level ``align``
    uses (0 when too few fall inside): how well the face's texture fits there, unrefined."""
    img = image.astype(np.float32) if image.dtype != np.float32 else image
    got = _level_residual(t, img, W, _pick_level(t, W))
    if got is None:
        return 0.0
    _, wt, _, I, T = got
    keep = wt > 0
    return _match(I[keep], T[keep])[0] if keep.sum() >= MIN_SAMPLES else 0.0
