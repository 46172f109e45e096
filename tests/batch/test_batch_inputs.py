"""Which logs a batch replays and the OUT name of each: paths, globs, list files, replay's name
rule, names made unique; and the usage errors found before any work."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest

from uvs_cli.batch.command import eta_s, golden_files
from uvs_cli.batch.inputs import expand_logs, out_stem
from uvs_cli.batch.task import valid_fraction
from uvs_cli.errors import UvsError


def _touch(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"x")
    return path


def _bag(path: Path) -> Path:
    path.mkdir(parents=True)
    (path / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    return path


def test_replays_name_rule_stem_dot_uvs_mcap(tmp_path):
    a = _touch(tmp_path / "a.mcap")
    b = _touch(tmp_path / "run.1.bag")
    bag = _bag(tmp_path / "ros2_run")
    logs, notes = expand_logs([str(a), str(b), str(bag)])
    assert [x.name for x in logs] == ["a.uvs.mcap", "run.1.uvs.mcap", "ros2_run.uvs.mcap"]
    assert [x.source for x in logs] == [str(a.resolve()), str(b.resolve()), str(bag.resolve())]
    assert notes == []


def test_a_shared_stem_gets_the_whole_file_name_then_a_number_and_says_so(tmp_path):
    paths = [_touch(tmp_path / "x" / "approach.mcap"), _touch(tmp_path / "approach.bag"),
             _touch(tmp_path / "y" / "approach.mcap"), _touch(tmp_path / "z" / "approach.mcap")]
    logs, notes = expand_logs([str(p) for p in paths])
    names = [x.name for x in logs]
    assert names == ["approach.uvs.mcap", "approach.bag.uvs.mcap", "approach.mcap.uvs.mcap",
                     "approach-2.uvs.mcap"]
    assert len(set(names)) == len(names)
    assert len(notes) == 3 and all("approach.uvs.mcap is another log's" in n for n in notes)
    assert any(str(paths[1]) in n and "approach.bag.uvs.mcap" in n for n in notes)
    # the names do not depend on the order the logs are given in (golden files are found by them)
    for order in ([3, 2, 1, 0], [1, 0, 3, 2], [2, 0, 1, 3]):
        again, _ = expand_logs([str(paths[i]) for i in order])
        assert {x.source: x.name for x in again} == {x.source: x.name for x in logs}


def test_globs_are_sorted_skip_uvs_outputs_and_a_log_named_twice_runs_once(tmp_path):
    for n in ("b.mcap", "a.mcap", "a.uvs.mcap"):
        _touch(tmp_path / n)
    logs, notes = expand_logs([str(tmp_path / "*.mcap"), str(tmp_path / "a.mcap")])
    assert [x.name for x in logs] == ["a.uvs.mcap", "b.uvs.mcap"]
    assert any("left out 1 uvs output" in n for n in notes)
    assert any("named more than once" in n for n in notes)


def test_recursive_glob(tmp_path):
    _touch(tmp_path / "d1" / "d2" / "deep.mcap")
    logs, _ = expand_logs([str(tmp_path / "**" / "*.mcap")])
    assert [x.name for x in logs] == ["deep.uvs.mcap"]


@pytest.mark.parametrize("form", ["@", ""])
def test_list_files_with_comments_blank_lines_and_globs(tmp_path, monkeypatch, form):
    monkeypatch.chdir(tmp_path)
    _touch(tmp_path / "logs" / "one.mcap")
    _touch(tmp_path / "logs" / "two.mcap")
    _bag(tmp_path / "logs" / "three")
    lst = tmp_path / "corpus.txt"
    lst.write_text("# the corpus\nlogs/one.mcap\n\n  logs/three  \n'logs/t*.mcap'\n".replace("'", ""))
    logs, _ = expand_logs([form + str(lst)])
    assert [x.name for x in logs] == ["one.uvs.mcap", "three.uvs.mcap", "two.uvs.mcap"]


@pytest.mark.parametrize("args, message", [
    ([], "no LOG given"),
    (["{tmp}/missing.mcap"], "missing.mcap: no such file or directory"),
    (["{tmp}/*.nothing"], "no log matches"),
    (["{tmp}/plain_dir"], "a folder but not a ROS 2 bag"),
    (["@{tmp}/empty.txt"], "the list of logs is empty"),
    (["@{tmp}/nolist.txt"], "cannot read the list of logs"),
    (["@{tmp}/typo.txt"], r"typo.txt: line 3: run9.mcap: no such file or directory"),
])
def test_usage_errors_name_the_argument(tmp_path, args, message):
    (tmp_path / "plain_dir").mkdir()
    (tmp_path / "empty.txt").write_text("# nothing\n\n")
    (tmp_path / "typo.txt").write_text(f"# two logs\n{_touch(tmp_path / 'run1.mcap')}\nrun9.mcap\n")
    with pytest.raises(UvsError, match=message.replace("*", r"\*")):
        expand_logs([a.format(tmp=tmp_path) for a in args])


def test_a_list_may_not_name_a_list(tmp_path):
    (tmp_path / "inner.txt").write_text("x.mcap\n")
    (tmp_path / "outer.txt").write_text(f"{tmp_path / 'inner.txt'}\n")
    with pytest.raises(UvsError, match="may not name another list"):
        expand_logs([f"@{tmp_path / 'outer.txt'}"])


def test_url_stems():
    assert out_stem("s3://bucket/corpus/run7.mcap") == "run7"
    assert out_stem("gs://bucket/corpus/bagdir/") == "bagdir"


def test_golden_file_by_out_name_then_golden_suffix(tmp_path):
    assert [p.name for p in golden_files(tmp_path, "approach.uvs.mcap")] == [
        "approach.uvs.mcap", "approach.golden.mcap"]


def test_eta_is_the_mean_pace_times_what_is_left():
    assert eta_s(0, 10, 5.0) is None
    assert eta_s(2, 10, 6.0) == pytest.approx(24.0)
    assert eta_s(10, 10, 6.0) == 0.0


def test_valid_fraction_of_a_summary():
    assert valid_fraction(SimpleNamespace(valid=3, frames=4)) == 0.75
    assert valid_fraction(SimpleNamespace(valid=0, frames=0)) == 0.0
    assert valid_fraction(SimpleNamespace(valid=3, frames=4, valid_fraction=0.5)) == 0.5
