"""`uvs report` on a real replay output: the faults golden file (a bad_image frame at 6.0 s and no
frames from 4.0 to 4.8 s)."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from uvs_cli.errors import UvsError
from uvs_cli.report import invalid_spans, load_traces, make_report, missing_spans

ROOT = Path(__file__).resolve().parents[1]
FAULTS = ROOT / "fixtures" / "golden" / "faults.golden.mcap"


def test_report_png_is_written(tmp_path):
    png = tmp_path / "sub" / "report.png"
    make_report(FAULTS, png)
    img = cv2.imread(str(png))
    assert img is not None and img.shape[:2] == (1575, 990)  # one 11×17.5 in figure at 90 dpi
    assert img.std() > 10  # not a blank canvas


def test_traces_mark_the_bad_frame_and_the_hole():
    tr = load_traces(FAULTS)
    assert len(tr.t) == 93 and tr.t[0] == 0.0
    bad = np.flatnonzero(~tr.valid)
    assert [tr.status[k] for k in bad] == ["bad_image"]
    (a, b), = invalid_spans(tr.t, tr.valid)
    assert a == tr.t[bad[0]] and b == tr.t[bad[0] + 1]
    (h0, h1), = missing_spans(tr.t)
    assert h0 == pytest.approx(3.9, abs=0.05) and h1 == pytest.approx(4.8, abs=0.05)
    # the controller's φ̂ never moves on the invalid frame
    assert np.array_equal(tr.phi_norms[bad[0]], tr.phi_norms[bad[0] - 1])


def test_invalid_spans_merge_consecutive_frames():
    t = np.array([0.0, 0.1, 0.2, 0.3, 0.4, 0.5])
    valid = np.array([1, 0, 0, 1, 1, 0], bool)
    assert invalid_spans(t, valid) == [(0.1, 0.3), (0.5, pytest.approx(0.6))]


def test_without_matplotlib_the_error_names_the_plot_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # what `import` sees when it is absent
    with pytest.raises(UvsError) as ex:
        make_report(FAULTS, tmp_path / "r.png")
    # the installed package's extra, and what works from a clone of the repository
    assert "pip install 'uvs-cli[plot]'" in str(ex.value)
    assert "pip install '.[plot]' in a clone" in str(ex.value)
    assert not (tmp_path / "r.png").exists()


@pytest.fixture(scope="module")
def desired_last(tmp_path_factory):
    """The faults log replayed with `desired: last`: its last frame is the desired image itself."""
    import yaml

    from uvs_cli.config import load_config
    from uvs_cli.replay.run import ReplayOptions, replay

    d = tmp_path_factory.mktemp("desired_last")
    raw = yaml.safe_load((ROOT / "fixtures" / "configs" / "faults.yaml").read_text())
    raw["target"] = str((ROOT / "fixtures" / "configs" / raw["target"]).resolve())
    raw["desired"] = "last"
    (d / "c.yaml").write_text(yaml.safe_dump(raw))
    s = replay(ReplayOptions(log=ROOT / "fixtures" / "logs" / "faults.mcap",
                             config=load_config(d / "c.yaml"), out=d / "out.mcap", jobs=1))
    return s, d


def test_report_title_gives_the_summary_final_figures(desired_last, monkeypatch):
    """With the desired image among the frames, the title's final ‖e‖, ‖q̄_v‖ are the summary's
    (the last valid frame other than the desired image, e = 0 there by construction), and the
    title says that frame is left out."""
    import uvs_cli.report as report

    s, d = desired_last
    tr = load_traces(s.out)
    assert s.desired_frame == len(tr.t) - 1 and s.final_e_norm > 1e-6
    assert tr.trivial is not None and np.flatnonzero(tr.trivial).tolist() == [s.desired_frame]
    titles = []
    monkeypatch.setattr(report, "save_figure",
                        lambda fig, png, dpi: titles.append(fig._suptitle.get_text()))
    make_report(s.out, d / "r.png")
    [title] = [" ".join(t.split()) for t in titles]      # wrapped to the figure's width
    assert f"final ‖e‖ = {s.final_e_norm:.3g}, ‖q̄_v‖ = {s.final_qv_norm:.3g}" in title, title
    assert f"the desired image, frame {s.desired_frame}, left out" in title, title
    # an output whose desired image is not one of its frames has nothing to leave out
    plain = load_traces(FAULTS)
    assert plain.trivial is not None and not plain.trivial.any()
    k = np.flatnonzero(plain.valid)[-1]
    assert report.final_figures(plain).startswith(f"final ‖e‖ = {np.linalg.norm(plain.e[k]):.3g}, "
                                                  f"‖q̄_v‖ = {np.linalg.norm(plain.qv[k]):.3g}")
    # a final ‖q̄_v‖ of exactly 0 is a rotation below R̄'s noise level, and the title says so
    import dataclasses

    still = dataclasses.replace(plain, qv=np.zeros_like(plain.qv))
    assert report.final_figures(still).endswith("‖q̄_v‖ = 0 (below R̄'s noise level, not at the goal)")
    assert "noise" not in report.final_figures(plain) or np.linalg.norm(plain.qv[k]) == 0.0


def test_a_log_that_is_not_an_output_is_bad_input(tmp_path):
    with pytest.raises(UvsError, match="/uvs/state"):
        make_report(ROOT / "fixtures" / "logs" / "approach.mcap", tmp_path / "r.png")


# a fresh replay of the faults log and two reports: CI's slow set (the report itself: test_report_png_is_written)
@pytest.mark.slow
def test_quality_panel_reads_levels_and_thresholds(tmp_path):
    """A fresh replay of the faults log: /uvs/quality levels (the bad image is ERROR, the frame
    after the hole WARN) and each rule's value against its threshold, as the panel plots them."""
    from uvs_cli.config import load_config
    from uvs_cli.replay.run import ReplayOptions, replay

    cfg = load_config(ROOT / "fixtures" / "configs" / "faults.yaml")
    s = replay(ReplayOptions(log=ROOT / "fixtures" / "logs" / "faults.mcap", config=cfg,
                             out=tmp_path / "f.mcap", jobs=1))
    tr = load_traces(s.out)
    assert tr.level is not None and len(tr.level) == len(tr.t)
    bad = [k for k, st in enumerate(tr.status) if st == "bad_image"]
    assert bad and all(tr.level[k] == 2 for k in bad)
    assert [st for st, lv in zip(tr.status, tr.level) if lv == 1] == ["gap"]
    ok = tr.valid
    r = tr.quality["line_residual_px"][ok] / tr.quality["line_residual_bound_px"][ok]
    assert np.all(r < 1.0) and np.all(tr.quality["eigen_defect"][ok] < tr.quality["eigen_tolerance"][ok])
    make_report(s.out, tmp_path / "r.png")
    assert (tmp_path / "r.png").stat().st_size > 10_000
    # an output written before /uvs/quality existed still gets its report
    from uvs_cli.sim.logtools import rewrite_mcap

    old = tmp_path / "old.mcap"
    rewrite_mcap(s.out, old, drop=lambda topic: topic == "/uvs/quality")
    assert load_traces(old).level is None
    make_report(old, tmp_path / "old.png")
    assert (tmp_path / "old.png").stat().st_size > 10_000


def test_quality_panel_plots_the_faces_rigidity_against_its_limit():
    """A faces target's frames refused as bad_fit for a face that does not move rigidly: the
    panel plots rigid_transfer_px over its 5 px limit, so the refusal is seen above the line."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from uvs_cli.report import Traces, quality_panel
    n = 6
    rigid = np.array([0.4, 0.6, 12.0, 17.9, 0.5, np.nan])
    z3 = np.zeros((n, 3))
    tr = Traces(t=np.arange(n) / 30.0, valid=rigid < 5.0, status=["ok"] * n, e=z3, qv=z3,
                alpha=np.ones((n, 4)), phi_norms=z3, v=z3, w=z3, level=np.zeros(n, int),
                quality={"rigid_transfer_px": rigid})
    fig, ax = plt.subplots()
    quality_panel(ax, tr)
    line = next(ln for ln in ax.lines if ln.get_label() == "faces' rigidity / 5 px")
    assert np.allclose(line.get_ydata()[:5], rigid[:5] / 5.0)
    plt.close(fig)
