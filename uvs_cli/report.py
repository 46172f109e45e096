"""`uvs report OUT.mcap -o REPORT.png`: one figure of the servo traces against time (SPEC §6).

Panels, top to bottom: translation error e (26)–(27) with ‖e‖; ‖q̄_v‖ (22); ω_c (30); v_c (40);
depth ratios α_i; adaptive estimate norms ‖φ̂_i‖ (41); measurement quality from /uvs/quality
(each validity rule's value over its threshold, so 1 is the line a frame may not cross, and
each frame's level OK / WARN / ERROR). Frames without a valid measurement are
shaded in every panel and their traces are gaps, so a person sees at a glance whether and when the
run converged and where the vision failed. matplotlib is the optional `[plot]` extra.
"""

from __future__ import annotations

import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from uvs_cli.errors import UvsError
from uvs_cli.files import save_figure
from uvs_cli.logs.readback import read_derived
from uvs_cli.replay.quality import DESIRED_IMAGE_NOTE


@dataclass
class Traces:
    t: np.ndarray          # (n,) seconds since the first frame
    valid: np.ndarray      # (n,) bool
    status: list[str]
    e: np.ndarray          # (n,3)
    qv: np.ndarray         # (n,3)
    alpha: np.ndarray      # (n,4)
    phi_norms: np.ndarray  # (n,3) ‖φ̂1‖, ‖φ̂2‖, ‖φ̂3‖
    v: np.ndarray          # (n,3) v_c
    w: np.ndarray          # (n,3) ω_c
    level: np.ndarray | None = None        # (n,) /uvs/quality level (None: no such channel)
    quality: dict | None = None            # key -> (n,) float, NaN where a frame lacks it
    trivial: np.ndarray | None = None      # (n,) bool: the frame is the desired image itself


def _field(msg: Any, dotted: str, default: Any = None) -> Any:
    """msg['a']['b'] or msg.a.b — decoded messages may be dicts or rosbags dataclasses."""
    cur = msg
    for part in dotted.split("."):
        if isinstance(cur, dict):
            if part not in cur:
                return default
            cur = cur[part]
        elif hasattr(cur, part):
            cur = getattr(cur, part)
        else:
            return default
    return cur


def stamp_seconds(msg: Any) -> float:
    """Header stamp in seconds; ROS 1 stamps decode as (sec, nsec), ROS 2 / json as (sec, nanosec)."""
    sec = _field(msg, "header.stamp.sec", 0)
    nsec = _field(msg, "header.stamp.nanosec", None)
    if nsec is None:
        nsec = _field(msg, "header.stamp.nsec", 0)
    return float(sec) + 1e-9 * float(nsec)


def _vec(msg: Any, name: str, n: int) -> np.ndarray:
    v = np.asarray(_field(msg, name, np.zeros(n)), dtype=float).reshape(-1)
    return v if v.size == n else np.full(n, np.nan)


def _twist(msg: Any, part: str) -> np.ndarray:
    return np.array([float(_field(msg, f"twist.{part}.{a}", np.nan)) for a in "xyz"])


def load_traces(out_mcap: Path) -> Traces:
    """The /uvs/state and /uvs/cmd traces of a replay output, one row per frame."""
    derived = read_derived(Path(out_mcap))
    states = derived.get("/uvs/state") or []
    cmds = derived.get("/uvs/cmd") or []
    if not states:
        raise UvsError(f"{out_mcap}: no /uvs/state messages (not a uvs replay output?)")
    t = np.array([stamp_seconds(s) for s in states])
    valid = np.array([bool(_field(s, "valid", False)) for s in states])
    phis = [np.array([np.linalg.norm(_vec(s, f"phi{i}", n)) for i, n in ((1, 15), (2, 13), (3, 5))])
            for s in states]
    n = len(states)
    v = np.array([_twist(c, "linear") for c in cmds[:n]]) if cmds else np.full((n, 3), np.nan)
    w = np.array([_twist(c, "angular") for c in cmds[:n]]) if cmds else np.full((n, 3), np.nan)
    if len(v) < n:  # a short /uvs/cmd would be a broken output; plot what there is
        pad = np.full((n - len(v), 3), np.nan)
        v, w = np.vstack([v, pad]), np.vstack([w, pad])
    qmsgs = derived.get("/uvs/quality") or []
    level, quality = _quality(qmsgs, n)
    trivial = (np.array([str(_field(m, "message", "")).endswith(DESIRED_IMAGE_NOTE) for m in qmsgs])
               if len(qmsgs) == n else None)
    return Traces(
        t=t - t[0], valid=valid, status=[str(_field(s, "status", "")) for s in states],
        e=np.array([_vec(s, "e", 3) for s in states]), qv=np.array([_vec(s, "qv", 3) for s in states]),
        alpha=np.array([_vec(s, "alpha", 4) for s in states]), phi_norms=np.array(phis), v=v, w=w,
        level=level, quality=quality, trivial=trivial)


def _quality(msgs: list, n: int) -> tuple[np.ndarray | None, dict | None]:
    """Levels and numeric values of /uvs/quality, one row per frame (None without the channel)."""
    if len(msgs) != n or n == 0:
        return None, None
    level = np.array([int.from_bytes(lv, "little") if isinstance(lv, (bytes, bytearray)) else int(lv)
                      for lv in (_field(m, "level", 0) for m in msgs)])
    cols: dict[str, np.ndarray] = {}
    for k, m in enumerate(msgs):
        for kv in _field(m, "values", []) or []:
            key, val = str(_field(kv, "key", "")), _field(kv, "value", "")
            try:
                x = float(val)
            except (TypeError, ValueError):
                continue
            cols.setdefault(key, np.full(n, np.nan))[k] = x
    return level, cols


def _ratio(q: dict, num: str, den: str) -> np.ndarray | None:
    if num not in q or den not in q:
        return None
    with np.errstate(divide="ignore", invalid="ignore"):
        return q[num] / q[den]


def quality_panel(ax: Any, tr: Traces) -> None:
    """Each validity rule's value over its threshold (≤ 1 passes), log scale, and the frames'
    level as a strip of dots above (green OK, orange WARN, red ERROR)."""
    if tr.quality is None or tr.level is None:
        ax.text(0.5, 0.5, "no /uvs/quality channel in this output", ha="center", va="center",
                transform=ax.transAxes)
        ax.set_title("measurement quality")
        return
    from uvs_cli.geometry.validity import SIGMA_MAX_PX
    from uvs_cli.vision.faces_kind import RIGID_MAX_PX
    from uvs_cli.vision.measurement import VP_CONDITIONING_MIN
    q = tr.quality
    series = [("line residual / bound", _ratio(q, "line_residual_px", "line_residual_bound_px")),
              ("eigen defect / tolerance", _ratio(q, "eigen_defect", "eigen_tolerance")),
              (f"corner noise / {SIGMA_MAX_PX:g} px", q["corner_sigma_px"] / SIGMA_MAX_PX
               if "corner_sigma_px" in q else None),
              (f"{VP_CONDITIONING_MIN:g} / vp conditioning", VP_CONDITIONING_MIN / q["vp_conditioning"]
               if "vp_conditioning" in q else None),
              # faces targets: how far a face's corners are from where R̄'s rigid motion puts them
              (f"faces' rigidity / {RIGID_MAX_PX:g} px", q["rigid_transfer_px"] / RIGID_MAX_PX
               if "rigid_transfer_px" in q else None)]
    for label, y in series:
        if y is not None and np.isfinite(y).any():
            ax.semilogy(tr.t, np.where(y > 0, y, np.nan), lw=1, marker=".", ms=2, label=label)
    ax.axhline(1.0, color="red", lw=0.8, ls="--")
    colors = np.array(["tab:green", "tab:orange", "tab:red"])
    top = 3.0 * max(ax.get_ylim()[1] if ax.lines else 1.0, 1.0)
    ax.scatter(tr.t, np.full(tr.t.size, top), c=colors[np.clip(tr.level, 0, 2)], s=8, marker="s")
    ax.set_yscale("log")
    ax.set_ylim(top=2.0 * top)
    ax.set_ylabel("value / threshold")
    ax.legend(loc="lower left", fontsize=8, ncol=2)
    counts = [int(np.sum(tr.level == k)) for k in range(3)]
    ax.set_title(f"measurement quality (/uvs/quality): {counts[0]} OK, {counts[1]} WARN, "
                 f"{counts[2]} ERROR; above 1 (dashed) a frame is refused")


def invalid_spans(t: np.ndarray, valid: np.ndarray) -> list[tuple[float, float]]:
    """Time intervals covered by runs of invalid frames; a frame covers [t_k, t_{k+1})."""
    if t.size == 0:
        return []
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    t_next = np.append(t[1:], t[-1] + dt)
    spans: list[tuple[float, float]] = []
    for k in np.flatnonzero(~valid):
        if spans and abs(spans[-1][1] - t[k]) < 1e-12:
            spans[-1] = (spans[-1][0], float(t_next[k]))
        else:
            spans.append((float(t[k]), float(t_next[k])))
    return spans


def missing_spans(t: np.ndarray, factor: float = 3.0) -> list[tuple[float, float]]:
    """Intervals between consecutive frames longer than ``factor`` × the median frame period:
    stretches of the log with no image at all (the controller skips its update after them)."""
    if t.size < 3:
        return []
    dt = np.diff(t)
    med = float(np.median(dt))
    return [(float(t[k]), float(t[k + 1])) for k in np.flatnonzero(dt > factor * med)] if med > 0 else []


def final_figures(tr: Traces) -> str:
    """The final ‖e‖, ‖q̄_v‖ by the replay summary's rule (replay.summary.summarize): the last
    valid frame other than the desired image itself, whose error is zero by construction."""
    trivial = tr.trivial if tr.trivial is not None else np.zeros(tr.t.size, bool)
    last = np.flatnonzero(tr.valid & ~trivial)
    if not last.size:
        return "no valid frame" + (" other than the desired image" if trivial.any() else "")
    k = last[-1]
    qv = float(np.linalg.norm(tr.qv[k]))
    final = (f"final ‖e‖ = {np.linalg.norm(tr.e[k]):.3g}, "
             f"‖q̄_v‖ = {qv:.3g}" + (" (below R̄'s noise level, not at the goal)" if qv == 0.0 else ""))
    if trivial.any():
        final += f" (the desired image, frame {int(np.flatnonzero(trivial)[0])}, left out)"
    return final


def _masked(x: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Invalid frames carry zeros, not measurements: plot them as gaps, not as a dive to zero."""
    y = np.array(x, dtype=float, copy=True)
    y[~valid] = np.nan
    return y


def make_report(out_mcap: Path, png: Path) -> None:
    """Write one PNG with the traces of ``out_mcap`` against time (see module docstring)."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as ex:
        raise UvsError(f"{png}: uvs report needs matplotlib: pip install 'uvs-cli[plot]', "
                       f"or pip install '.[plot]' in a clone of the repository ({ex})") from None
    tr = load_traces(out_mcap)
    t, ok = tr.t, tr.valid
    e = _masked(tr.e, ok)
    e_norm = np.linalg.norm(e, axis=1)
    qv_norm = np.linalg.norm(_masked(tr.qv, ok), axis=1)

    fig, axes = plt.subplots(7, 1, figsize=(11, 17.5), sharex=True, constrained_layout=True)
    ax = axes[0]
    for j, lab in enumerate(("e1 = u−u* [px]", "e2 = v−v* [px]")):
        ax.plot(t, e[:, j], label=lab, lw=1)
    ax.plot(t, e_norm, "k", label="‖e‖", lw=1.6)
    ax.set_ylabel("e [px]")
    ax3 = ax.twinx()
    ax3.plot(t, e[:, 2], "C3--", label="e3 = −ln α", lw=1.2)
    ax3.set_ylabel("e3")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax3.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="upper right", fontsize=8, ncol=4)
    ax.set_title("translation error e (26)–(27)")

    ax = axes[1]
    ax.plot(t, qv_norm, "k", lw=1.4)
    # log above 1e-4 to show the convergence rate, linear below so an exact 0 is drawn too
    ax.set_yscale("symlog", linthresh=1e-4)
    ax.set_ylim(bottom=0.0)
    ax.set_ylabel("‖q̄_v‖")
    ax.set_title("rotation error ‖q̄_v‖ (22)")

    for ax, x, name, unit in ((axes[2], tr.w, "ω_c", "rad/s"), (axes[3], tr.v, "v_c", "m/s")):
        for j in range(3):
            ax.plot(t, _masked(x[:, j], ok), lw=1, label=f"{name}{j + 1}")
        ax.set_ylabel(f"{name} [{unit}]")
        ax.legend(loc="upper right", fontsize=8, ncol=3)
    axes[2].set_title("angular velocity command ω_c (30)")
    axes[3].set_title("linear velocity command v_c (40)")

    ax = axes[4]
    for j in range(4):
        ax.plot(t, _masked(tr.alpha[:, j], ok), lw=1, label=f"α{j + 1}")
    ax.axhline(1.0, color="grey", lw=0.6, ls=":")
    ax.set_ylabel("α_i = z*/z_i")
    ax.legend(loc="upper right", fontsize=8, ncol=4)
    ax.set_title("depth ratios α_i")

    ax = axes[5]
    for j in range(3):  # φ̂(0) = 0 is off a log axis; the three norms differ by decades
        ax.semilogy(t, np.where(tr.phi_norms[:, j] > 0, tr.phi_norms[:, j], np.nan), lw=1.2,
                    label=f"‖φ̂{j + 1}‖")
    ax.set_ylabel("‖φ̂_i‖")
    ax.legend(loc="upper left", fontsize=8, ncol=3)
    ax.set_title("adaptive estimates ‖φ̂_i‖ (41)")
    quality_panel(axes[6], tr)
    axes[6].set_xlabel("time since first frame [s]")

    spans = invalid_spans(t, ok)
    holes = missing_spans(t)
    for ax in axes:
        ax.grid(True, lw=0.3, alpha=0.6)
        for a, b in spans:
            ax.axvspan(a, b, color="red", alpha=0.15, lw=0)
        for a, b in holes:
            ax.axvspan(a, b, color="grey", alpha=0.2, lw=0, hatch="//")
    n_bad = int((~ok).sum())
    final = final_figures(tr)
    causes = sorted({s for s, v in zip(tr.status, ok) if not v})
    hole_s = sum(b - a for a, b in holes)
    title = (f"{Path(out_mcap).name}: {len(t)} frames, {n_bad} invalid (red"
             f"{': ' + ', '.join(causes) if causes else ''})"
             f"{f', {hole_s:.2g} s without frames (grey)' if holes else ''}; {final}")
    # wrapped to the figure's width (about 130 characters at this size), never cut at its edges
    fig.suptitle("\n".join(textwrap.wrap(title, 120)), fontsize=11)
    save_figure(fig, png, 90)
