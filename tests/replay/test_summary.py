"""The replay summary says one thing, in words a user can follow: convergence, the desired
frame's number, the share of valid frames, the frames with no rotation command; and a long run
without a terminal shows that it progresses."""

from __future__ import annotations

import io
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from uvs_cli.commands.replay import progress_lines
from uvs_cli.replay.step import FrameResult
from uvs_cli.replay.summary import Trace, percent, summarize

CFG = SimpleNamespace(convergence=SimpleNamespace(e=0.05, qv=0.01))
Z3 = np.zeros(3)


def _frame(k: int, valid: bool, e: float = 0.0, qv: float = 0.0, trivial: bool = False,
           status: str | None = None) -> FrameResult:
    """Frame k at 10 Hz with |e| = e and q̄_v = (qv, 0, 0)."""
    return FrameResult(
        stamp_ns=k * 100_000_000, frame_id="", valid=valid, status=status or ("ok" if valid else "no_target"),
        reason="" if valid else "no marker", v_c=Z3, omega_c=Z3, rbar=np.eye(3), alpha=np.ones(4),
        e=np.array([e, 0.0, 0.0]), q0=1.0, qv=np.array([qv, 0.0, 0.0]), points=np.zeros((4, 2)),
        phi1=np.zeros(15), phi2=np.zeros(13), phi3=np.zeros(5), vanishing_points=np.zeros(6),
        quality={}, corners=None, trivial=trivial)


def _summary(frames: list[FrameResult], min_valid: float = 0.5):
    tr = Trace()
    for f in frames:
        tr.add(f)
    return summarize(Path("out.mcap"), tr, CFG, 1.0, [], min_valid)


def test_too_few_valid_frames_is_not_converged_and_has_no_convergence_time():
    """16 valid frames of 3600, converged from 2.3 s on among themselves: the run is not
    converged, so it gives no time to convergence either, and a note says why."""
    frames = [_frame(k, False) for k in range(3600)]
    for i, k in enumerate(range(10, 26)):
        frames[k] = _frame(k, True, e=0.5 if i < 13 else 0.01, qv=0.005)
    s = _summary(frames)
    assert not s.min_valid_ok
    assert s.converged is False and s.time_to_convergence is None
    assert any("too few frames were valid to call the run converged" in n for n in s.notes), s.notes
    assert any("from 2.3 s" in n for n in s.notes), s.notes


def test_a_converged_run_has_both():
    s = _summary([_frame(k, True, e=0.5 if k < 5 else 0.01, qv=0.005) for k in range(20)])
    assert s.converged and s.time_to_convergence == 0.5


def test_the_desired_frame_has_one_number():
    frames = [_frame(k, True, e=0.2, qv=0.05) for k in range(100)]
    frames[79] = _frame(79, True, trivial=True)
    s = _summary(frames)
    assert s.desired_frame == 79
    [w] = [w for w in s.warnings if "desired image" in w]
    assert "frame 79 " in w and "counted from 0" in w and "frame 80" not in w


def test_a_small_share_of_valid_frames_is_not_printed_as_zero():
    frames = [_frame(k, k < 16) for k in range(3600)]
    s = _summary(frames)
    assert "only 16 of 3600 frames (0.44 %) were valid" in s.verdict, s.verdict
    assert "(0 %)" not in s.verdict
    assert percent(0.0) == "0.0 %" and percent(0.4999) == "49.9 %" and percent(1.0) == "100.0 %"


def test_frames_whose_rotation_is_below_the_noise_level_are_counted_and_said():
    """q̄_v = 0 exactly on a valid frame (tr R̄ clamped at 3): no rotation command there. The
    desired image itself (trivially zero) and invalid frames are not counted."""
    frames = [_frame(k, True, e=0.2, qv=0.05 if k < 30 else 0.0) for k in range(50)]
    frames[40] = _frame(40, False)
    frames[45] = _frame(45, True, trivial=True)
    s = _summary(frames)
    assert s.rotation_below_noise == 18
    assert s.valid == 49  # the desired image is valid, but not among the frames counted
    assert any("18 of the 48 valid frames other than the desired image had a rotation below the "
               "noise level" in n and "no rotation command" in n for n in s.notes), s.notes
    assert _summary([_frame(k, True, e=0.2, qv=0.05) for k in range(5)]).notes == []
    # without the desired image among the frames, there is nothing to leave out
    plain = _summary([_frame(k, True, e=0.2, qv=0.05 if k < 30 else 0.0) for k in range(50)])
    assert any("20 of 50 valid frames had a rotation below the noise level" in n
               for n in plain.notes), plain.notes
    # and that the level is the estimator's own (a coarser one, such as paper, leaves more)
    assert any("the level is that of each frame's own estimate" in n for n in plain.notes), plain.notes


def test_without_a_terminal_a_long_run_prints_a_line_now_and_then():
    now = [0.0]
    out = io.StringIO()
    on_progress = progress_lines(out, every_s=10.0, clock=lambda: now[0])
    for done in range(1, 3601):
        now[0] = done * 0.01  # 100 frames a second: 36 s
        on_progress(done, 3600)
    lines = out.getvalue().splitlines()
    assert lines == ["uvs: replay: 1000 of 3600 frames (28 %), 10 s",
                     "uvs: replay: 2000 of 3600 frames (56 %), 20 s",
                     "uvs: replay: 3000 of 3600 frames (83 %), 30 s"]
    short = io.StringIO()
    quick = progress_lines(short, every_s=10.0, clock=lambda: 1.0)
    quick(5, None)
    assert short.getvalue() == ""


def test_a_status_gives_the_reason_most_of_its_frames_gave():
    """bad_fit on 4 frames: the first says one thing, the other three another (with numbers
    that differ frame to frame): the summary's reason is the common one, as its first frame put it;
    a tie keeps the one seen first."""
    from dataclasses import replace
    words = ["face left does not move rigidly: up to 5.9 px",
             "face right: lost (oblique); face left: up to 6.5 px",
             "face right: lost (oblique); face left: up to 17.9 px",
             "face right: lost (oblique); face left: up to 12 px"]
    frames = [replace(_frame(k, False, status="bad_fit"), reason=w) for k, w in enumerate(words)]
    frames += [replace(_frame(9, False, status="no_target"), reason="face top: lost (appearance)"),
               replace(_frame(10, False, status="no_target"), reason="face left: lost (oblique)")]
    s = _summary(frames + [_frame(k, True) for k in range(20, 40)])
    assert s.reasons["bad_fit"] == words[1]
    assert s.reasons["no_target"] == "face top: lost (appearance)"


def test_a_camera_estimate_that_fits_no_camera_is_named_with_its_misfit():
    """Frames left to the estimator because Â's views fit one camera and rig only to 1.58 px:
    the summary says so, with the RMS; frames whose Â is merely not determined yet are not
    counted."""
    from dataclasses import replace

    misfit = dict(camera_used=0.0, camera_undetermined=1.0, camera_rms_px=1.58)
    early = dict(camera_used=0.0, camera_undetermined=1.0, camera_rms_px=0.02)
    def seen(q):
        return SimpleNamespace(quality=q)
    frames = [replace(_frame(k, True), vision=seen(early if k < 3 else misfit)) for k in range(10)]
    s = _summary(frames)
    said = [w for w in s.warnings if "fit one camera" in w]
    assert len(said) == 1 and said[0].startswith("7 frames (from 0.3 s to 0.9 s)") and "1.58 px RMS" in said[0], \
        s.warnings
    s = _summary([replace(f, vision=seen(early)) for f in frames])
    assert not any("fit one camera" in w for w in s.warnings), s.warnings
