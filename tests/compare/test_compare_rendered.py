"""The baselines on the simulator's rendered images (render_rig + detect_corners) with the true A."""

from __future__ import annotations

from pathlib import Path

import pytest

from uvs_cli.compare.study import Case, load_study, run_case

FIXTURE = Path(__file__).resolve().parents[2] / "fixtures" / "compare" / "rendered.yaml"


@pytest.mark.slow
@pytest.mark.parametrize("name", ["pbvs", "2.5d", "ibvs"])
def test_baseline_converges_with_true_A_on_rendered_images(name):
    study = load_study(FIXTURE)
    assert study.features == "rendered"
    ci = [c.name for c in study.controllers].index(name)
    row = run_case(study, Case(0, ci, 0, 0, 0)).row
    assert row["initial_rot_deg"] > 20 and row["initial_trans_mm"] > 200
    assert row["final_rot_deg"] < 0.1, row
    assert row["final_trans_mm"] < 2.0, row
    assert row["invalid_frames"] == 0
