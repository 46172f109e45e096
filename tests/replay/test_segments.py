"""replay.segments: under the causal camera estimate the workers are handed the first segments
(and the log's first frame is tracked) before the desired image is detected and checked; with
any other calibration the workers measure where they track, so the desired corners come first.
The output is the same either way (the golden tests)."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("calibration, ahead", [("causal", True), ("per-frame", False), ("whole-log", False)])
def test_the_workers_track_before_the_desired_image_is_detected_under_the_causal_estimate(
        tmp_path, monkeypatch, calibration, ahead):
    import uvs_cli.replay.run as run_mod
    from uvs_cli.config import load_config
    from uvs_cli.replay.segments import SegmentSource

    order: list[str] = []
    find, start, frames = run_mod.find_desired, SegmentSource.start, SegmentSource.frames

    def found(*a, **k):
        order.append("desired detected")
        return find(*a, **k)

    def started(self):
        order.append("segments started")
        return start(self)

    def framed(self, step, des):
        order.append("frames")
        assert self.job.des is None if ahead else self.job.des is des
        return frames(self, step, des)

    monkeypatch.setattr(run_mod, "find_desired", found)
    monkeypatch.setattr(SegmentSource, "start", started)
    monkeypatch.setattr(SegmentSource, "frames", framed)
    cfg = load_config(ROOT / "fixtures/configs/replay_approach.yaml")
    s = run_mod.replay(run_mod.ReplayOptions(ROOT / "fixtures/logs/approach.mcap", cfg, out=tmp_path / "o.mcap",
                                             jobs=2, calibration=calibration))
    assert s.frames > 0
    want = ["segments started", "desired detected", "frames"] if ahead else ["desired detected", "frames"]
    assert order == want


def test_the_desired_corners_are_needed_where_the_workers_measure():
    from uvs_cli.replay.segments import SegmentSource

    with pytest.raises(ValueError, match="desired corners"):
        SegmentSource(None, "", None, None, None, None, "best", "auto", None, None, 1, None, None, {}, copy=print)


@pytest.mark.parametrize("log, extra", [("approach.bag", {}), ("approach_ros2", {}), ("approach.mcap", {"track": False}),
                                        ("approach.mcap", {"compression": "zstd"})])
def test_out_is_the_same_bytes_for_any_jobs_when_the_input_is_copied_message_by_message(tmp_path, log, extra):
    """A bag, --no-track, or a chunk compression of OUT's own: the input's messages are copied as
    they are read, and the reading runs ahead of the frames by as much as the pool's timing lets
    it. They are released in step with the frames (execution.HeldCopies), so what OUT holds
    between two frames, and its bytes, are the same for no pool, one worker and two, run after run."""
    from uvs_cli.config import load_config
    from uvs_cli.replay.run import ReplayOptions, replay

    cfg = load_config(ROOT / "fixtures/configs/replay_approach.yaml")
    outs = []
    for k, jobs in enumerate((0, 1, 2, 1)):
        out = tmp_path / f"o{k}.mcap"
        replay(ReplayOptions(ROOT / "fixtures/logs" / log, cfg, out=out, jobs=jobs, **extra))
        outs.append(out.read_bytes())
    assert all(o == outs[0] for o in outs[1:])
