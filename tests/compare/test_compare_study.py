"""`uvs compare` end to end on a tiny study: reproducible CSV (also across --jobs), outputs, bad input."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from uvs_cli.compare.command import compare_command
from uvs_cli.compare.study import CSV_COLUMNS, load_study
from uvs_cli.errors import ConfigError, UvsError

TINY = Path(__file__).resolve().parents[2] / "fixtures" / "compare" / "tiny.yaml"


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    a, b = tmp_path_factory.mktemp("a"), tmp_path_factory.mktemp("b")
    assert compare_command(TINY, a, jobs=1) == 0
    assert compare_command(TINY, b, jobs=2) == 0
    return a, b


@pytest.mark.slow  # two whole studies (two_runs); CI runs it
def test_same_config_and_seeds_give_the_same_csv(two_runs):
    a, b = two_runs
    text = (a / "runs.csv").read_bytes()
    assert text == (b / "runs.csv").read_bytes()
    assert (a / "summary.md").read_bytes() == (b / "summary.md").read_bytes()


@pytest.mark.slow  # two whole studies (two_runs); CI runs it
def test_csv_has_one_row_per_run_with_the_issue_columns(two_runs):
    a, _ = two_runs
    study = load_study(TINY)
    rows = list(csv.DictReader(open(a / "runs.csv")))
    n = len(study.controllers) * len(study.calibration_errors) * len(study.starts) * len(study.seeds)
    assert len(rows) == n
    assert tuple(rows[0]) == CSV_COLUMNS
    assert {r["controller"] for r in rows} == {c.name for c in study.controllers}
    assert {r["converged"] for r in rows} <= {"yes", "no"} and {r["left_image"] for r in rows} <= {"yes", "no"}
    for r in rows:
        assert float(r["final_rot_deg"]) >= 0 and float(r["final_trans_mm"]) >= 0 and float(r["max_excursion_px"]) >= 0
    # the seed changes the noise: two seeds of one case are not the same run
    uvs = [r for r in rows if r["controller"] == "uvs" and r["calibration"] == "exact"]
    assert uvs[0]["final_trans_mm"] != uvs[1]["final_trans_mm"]


@pytest.mark.slow  # two whole studies (two_runs); CI runs it
def test_plots_are_png_files(two_runs):
    a, _ = two_runs
    for name in ("final_error.png", "trajectories.png"):
        data = (a / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def _write(tmp_path: Path, old: str, new: str) -> Path:
    text = TINY.read_text()
    assert old in text
    p = tmp_path / "bad.yaml"
    p.write_text(text.replace(old, new))
    return p


@pytest.mark.parametrize(
    "old,new,message",
    [
        ("type: pbvs", "type: pbvz", "bad.yaml: controllers[1].type: must be one of"),
        ("focal: 0.20", "focal: -0.2", "bad.yaml: calibration_errors[1].focal: must be >= 0"),
        ("board: A, corner_ids", "board: C, corner_ids", "bad.yaml: rig.coplanar_points.board: no board named 'C'"),
        ("{eye: [0.72, 0.15, 0.56]", "{eye: [0.1, 0.15, 0.06]", "bad.yaml: starts[0]: some rig corners are behind"),
        ("features: exact", "features: photos", "bad.yaml: features: must be exact or rendered"),
        ("seeds: 2", "seeds: -1", "bad.yaml: seeds: must be a count"),
        ("lambda_v: 1.0, lambda_w: 1.0}\n  - {name: 2.5d", "lamda_v: 1.0, lambda_w: 1.0}\n  - {name: 2.5d",
         "bad.yaml: controllers[1].lamda_v: unknown key for a pbvs controller"),
        ("interaction: mean", "interaction: guess", "bad.yaml: controllers[3].interaction: must be desired"),
        ("trajectory_case: {calibration: 1", "trajectory_case: {calibration: 7", "bad.yaml: trajectory_case:"),
        # the paper controller's bounds and gains are checked as a config's, (31) included
        ("a11: [600, 1000], a22", "a11: [0, 1000], a22", "bad.yaml: controllers[0].bounds.a11: lower bound must be > 0"),
        ("a12_max: 10,", "a12_max: -10,", "bad.yaml: controllers[0].bounds.a12_max: bound must be >= 0"),
        ("margin: 1.1}", "margin: 0.5}", "bad.yaml: controllers[0].gains.rotation.margin: must be > 1"),
        ("kv: [0.002, 0.002, 1.0]", "kv: [0.002, 1.0]", "bad.yaml: controllers[0].gains.translation.kv: must be a list"),
        ("margin: 1.1}", "margin: 1.1, k21: 0.0}", "bad.yaml: controllers[0].gains.rotation"),
        ("phi0: estimate", "phi0: estimate\n    max_gap: -1", "bad.yaml: controllers[0].max_gap: must be > 0"),
        ("seeds: 2", "seeds: 2\nconvergance: {rotation_deg: 2}", "bad.yaml: convergance: unknown key"),
    ],
)
def test_bad_study_config_is_one_line_naming_file_and_key(tmp_path, old, new, message):
    p = _write(tmp_path, old, new)
    before = p.read_bytes()
    with pytest.raises(ConfigError) as exc:
        compare_command(p, tmp_path / "out", jobs=1)
    # the study named as given (its whole path here), as every other command names its files
    assert str(exc.value).startswith(f"{p.parent}/{message}") and "\n" not in str(exc.value)
    assert p.read_bytes() == before


def test_missing_study_file_is_a_uvs_error(tmp_path):
    with pytest.raises(UvsError, match="cannot read"):
        load_study(tmp_path / "nope.yaml")


def test_committed_study_is_what_the_code_produces():
    # docs/study/runs.csv must not go stale: re-run one case per controller and compare its row.
    # (Tolerance, not equality: the lower layers may move the last digits of a 10 s closed loop.)
    root = Path(__file__).resolve().parents[2]
    study = load_study(root / "fixtures" / "compare" / "study.yaml")
    rows = list(csv.DictReader(open(root / "docs" / "study" / "runs.csv")))
    assert len(rows) == len(study.controllers) * len(study.calibration_errors) * len(study.starts) * len(study.seeds)
    from uvs_cli.compare.study import cases, run_case

    ki, si, seed = study.trajectory_case
    for case in cases(study):
        if (case.calibration, case.start, case.seed) != (ki, si, seed):
            continue
        got, want = run_case(study, case).row, rows[case.index]
        assert want["controller"] == got["controller"] and int(want["seed"]) == seed
        assert want["converged"] == got["converged"] and want["left_image"] == got["left_image"]
        for key in ("final_rot_deg", "final_trans_mm", "max_excursion_px"):
            assert float(want[key]) == pytest.approx(got[key], rel=0.02, abs=1e-3), (got["controller"], key)


def test_rendered_features_need_a_target_matching_the_rig(tmp_path):
    p = _write(tmp_path, "features: exact", "features: rendered")
    with pytest.raises(ConfigError, match="bad.yaml: target: features: rendered needs a target file"):
        load_study(p)
    target = TINY.parents[1] / "targets" / "two_face_charuco.yaml"
    p.write_text(p.read_text().replace("features: rendered", f"features: rendered\ntarget: {target}")
                 .replace("square_length: 0.030, center: [0.16", "square_length: 0.031, center: [0.16"))
    with pytest.raises(ConfigError, match="bad.yaml: rig.boards: board 'A' does not match the target file"):
        load_study(p)
