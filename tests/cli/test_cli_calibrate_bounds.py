"""`uvs calibrate-bounds` against the gain conditions (31), recomputed here from the paper.

The expected gains are written out from (30)–(31) and SPEC §3's order of computation
(k1 from kω11; kω21; k2; kω31 and kω32), independently of uvs_cli.control.gains.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from uvs_cli.cli import app
from uvs_cli.config import load_config

ROOT = Path(__file__).resolve().parents[2]
FIXTURES = ROOT / "fixtures"
BOUNDS_YAML = FIXTURES / "bounds" / "bounds.yaml"
SAFE = FIXTURES / "configs" / "safe.yaml"
UNSAFE = FIXTURES / "configs" / "unsafe_gains.yaml"

runner = CliRunner()


def paper_gains(b: dict, k11: float, k22: float, k33: float, margin: float) -> dict[str, float]:
    """(31) × margin, in the order of SPEC §3."""
    a11_min, a22_min = b["a11"][0], b["a22"][0]
    a12, a13, a23 = b["a12_max"], b["a13_max"], b["a23_max"]
    k1 = k11 + 2
    k21 = margin * k1**2 * a12**2 / (4 * a11_min * a22_min)
    k2 = k21 + k22 + 1
    k31 = margin * k1**2 / (4 * a11_min) * (a12 * a23 / a22_min + a13) ** 2
    k32 = margin * k2**2 * a23**2 / (4 * a22_min)
    k3 = k31 + k32 + k33
    return dict(k11=k11, k22=k22, k33=k33, k21=k21, k31=k31, k32=k32, k1=k1, k2=k2, k3=k3)


def write_bounds(path: Path, bounds: dict) -> Path:
    path.write_text(yaml.safe_dump({"bounds": bounds}))
    return path


def assert_close(got: dict, want: dict) -> None:
    assert set(got) == set(want)
    for k in want:
        assert math.isclose(got[k], want[k], rel_tol=1e-12, abs_tol=0.0), (k, got[k], want[k])


SPEC_BOUNDS = {"a11": [600, 1000], "a22": [600, 1000], "a12_max": 10, "a13_max": 400, "a23_max": 300}


@pytest.mark.parametrize(
    "bounds, k, margin",
    [
        (SPEC_BOUNDS, (1.0, 1.0, 1.0), 1.1),
        (SPEC_BOUNDS, (2.5, 0.3, 7.0), 1.5),
        ({"a11": [350.5, 420], "a22": [300, 900.25], "a12_max": 55.5, "a13_max": 12, "a23_max": 610},
         (0.1, 4.0, 0.2), 3.0),
        ({"a11": [1.2, 1.6], "a22": [1.1, 1.5], "a12_max": 0.02, "a13_max": 0.5, "a23_max": 0.4},
         (10.0, 10.0, 10.0), 1.0001),
    ],
)
def test_written_gains_are_31_times_margin(tmp_path, bounds, k, margin):
    src = write_bounds(tmp_path / "b.yaml", bounds)
    out = tmp_path / "gains.yaml"
    args = ["calibrate-bounds", str(src), "--k11", repr(k[0]), "--k22", repr(k[1]),
            "--k33", repr(k[2]), "--margin", repr(margin), "-o", str(out)]  # fmt: skip
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    doc = yaml.safe_load(out.read_text())
    assert list(doc) == ["gains"] and list(doc["gains"]) == ["rotation"]
    assert_close(doc["gains"]["rotation"], paper_gains(bounds, *k, margin))
    # the report shows each inequality with its numbers
    for name in ("k21", "k31", "k32"):
        assert name in r.stdout
    assert "a12_max" in r.stdout and "yes" in r.stdout


def test_defaults_and_fixture_bounds(tmp_path):
    out = tmp_path / "g.yaml"
    r = runner.invoke(app, ["calibrate-bounds", str(BOUNDS_YAML), "-o", str(out)])
    assert r.exit_code == 0, r.output
    got = yaml.safe_load(out.read_text())["gains"]["rotation"]
    assert_close(got, paper_gains(SPEC_BOUNDS, 1.0, 1.0, 1.0, 1.1))
    # numbers of the SPEC example, by hand: kω21 > 9·100/(4·600·600) = 0.000625
    assert math.isclose(got["k21"], 1.1 * 0.000625, rel_tol=1e-12)
    assert "k21: 0.0006875\n" in out.read_text()      # as one writes it, not 0.0006875000000000001
    assert "0.000625" in r.stdout and "615.09375" in r.stdout


def test_from_config_uses_its_k_and_margin(tmp_path):
    target = tmp_path / "t.yaml"
    target.write_text("dictionary: DICT_5X5_100\n")
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump({
        "target": "t.yaml", "bounds": SPEC_BOUNDS,
        "gains": {"rotation": {"k11": 3.0, "k22": 2.0, "k33": 0.5, "margin": 2.0}},
        "simulation": "calibrate-bounds reads only bounds and gains",  # invalid, never read
    }))  # fmt: skip
    out = tmp_path / "g.yaml"
    r = runner.invoke(app, ["calibrate-bounds", "-c", str(cfg), "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert_close(yaml.safe_load(out.read_text())["gains"]["rotation"], paper_gains(SPEC_BOUNDS, 3.0, 2.0, 0.5, 2.0))
    # options override the config's values
    r = runner.invoke(app, ["calibrate-bounds", "-c", str(cfg), "--margin", "1.25", "--k22", "9", "-o", str(out),
                            "--force"])
    assert r.exit_code == 0, r.output
    assert_close(yaml.safe_load(out.read_text())["gains"]["rotation"], paper_gains(SPEC_BOUNDS, 3.0, 9.0, 0.5, 1.25))


def test_gains_yaml_merges_into_a_config_that_loads(tmp_path):
    out = tmp_path / "g.yaml"
    assert runner.invoke(app, ["calibrate-bounds", str(BOUNDS_YAML), "--margin", "1.2", "-o", str(out)]).exit_code == 0
    doc = yaml.safe_load(SAFE.read_text())
    doc["gains"]["rotation"] = yaml.safe_load(out.read_text())["gains"]["rotation"]
    (tmp_path / "target.yaml").write_text("dictionary: DICT_5X5_100\n")  # only its path is checked
    doc["target"] = "target.yaml"
    merged = tmp_path / "merged.yaml"
    merged.write_text(yaml.safe_dump(doc))
    cfg = load_config(merged)
    want = paper_gains(SPEC_BOUNDS, 1.0, 1.0, 1.0, 1.2)
    g = cfg.gains.rotation
    assert cfg.gains.margin is None and cfg.gains.safe
    assert_close({k: getattr(g, k) for k in want}, want)
    assert runner.invoke(app, ["calibrate-bounds", "--check", str(merged)]).exit_code == 0


def test_check_safe_config_exits_0():
    r = runner.invoke(app, ["calibrate-bounds", "--check", str(SAFE)])
    assert r.exit_code == 0, r.output
    assert "NO" not in r.stdout and "satisfy (31)" in r.stdout


def test_check_unsafe_config_exits_1_naming_the_violations():
    r = runner.invoke(app, ["calibrate-bounds", "--check", str(UNSAFE)])
    assert r.exit_code == 1, r.output
    fail = [line for line in r.stdout.splitlines() if line.startswith("FAIL")]
    assert len(fail) == 1
    assert "gains.rotation.k21" in fail[0] and "gains.rotation.k32" in fail[0]
    assert "gains.rotation.k31" not in fail[0]  # 700 > 615.09 holds
    # the unsafe file's numbers, by hand: k2 = 0.0005 + 1 + 1, kω32 > k2²·300²/(4·600)
    assert f"{(2.0005**2 * 300**2 / 2400):.6g}" in fail[0]


def test_check_against_other_bounds(tmp_path):
    # the safe config's margin gains are computed for the bounds given, so they hold for them too
    loose = write_bounds(tmp_path / "loose.yaml", {**SPEC_BOUNDS, "a23_max": 900})
    assert runner.invoke(app, ["calibrate-bounds", str(loose), "--check", str(SAFE)]).exit_code == 0
    # explicit gains that hold for tight bounds fail for looser ones
    tight = write_bounds(tmp_path / "tight.yaml", {**SPEC_BOUNDS, "a12_max": 1, "a23_max": 10})
    r = runner.invoke(app, ["calibrate-bounds", str(tight), "--check", str(UNSAFE)])
    assert r.exit_code == 0
    # the verdict names the bounds it holds for, and says the config's own (what uvs replay
    # checks) are violated: a CI step must not read this ok as "replay takes this config"
    assert f"satisfy (31) for the bounds of {tight}" in " ".join(r.stdout.split()), r.stdout
    assert r.stderr.startswith(f"uvs: warning: {UNSAFE}: its gains violate (31) for its own bounds (k21 = "), r.stderr
    assert "uvs replay checks: it refuses this config" in r.stderr
    assert runner.invoke(app, ["calibrate-bounds", str(loose), "--check", str(UNSAFE)]).exit_code == 1


def test_a_config_given_as_the_bounds_file_is_refused_naming_c(tmp_path):
    """`uvs calibrate-bounds CONFIG` (-c forgotten): read as a bounds file, a preconditioned
    config's gains would be computed for the bounds of A, not of T·A (180 times too large
    here), and pass --check; it is refused, naming -c. A bounds file holds `bounds` alone."""
    pre = FIXTURES / "configs" / "approach_preconditioned.yaml"
    r = runner.invoke(app, ["calibrate-bounds", str(pre)])
    assert r.exit_code == 2 and r.stdout == "", r.stdout
    assert ": holds target, " in r.stderr and "a config, not a bounds file: give it as -c " in r.stderr, r.stderr
    assert r.stderr.count(pre.name) == 2 and r.stderr.count("\n") == 1, r.stderr
    assert runner.invoke(app, ["calibrate-bounds", "-c", str(pre)]).exit_code == 0
    odd = tmp_path / "odd.yaml"
    odd.write_text("bounds: {a11: [600, 1000], a22: [600, 1000], a12_max: 1, a13_max: 400, a23_max: 30}\nbogus: 1\n")
    r = runner.invoke(app, ["calibrate-bounds", str(odd)])
    assert r.exit_code == 2 and "unknown key bogus" in r.stderr, r.stderr


@pytest.mark.parametrize("gains, key, problem", [
    ({"translation": {"kv": [-1, 0.1, 0.1]}}, "gains.translation.kv", "must be > 0"),
    ({"adaptation": {"gamma1": -5}}, "gains.adaptation", ""),
    ({"bogus": 3}, "gains", "unknown key bogus"),
])
def test_check_refuses_a_config_replay_refuses(tmp_path, gains, key, problem):
    """--check reads a config's gains as uvs replay does: a gain it would refuse (negative,
    an unknown key) is exit 2 naming it, not "ok" for the rotation gains alone."""
    doc = yaml.safe_load(SAFE.read_text())
    doc["target"] = str((SAFE.parent / doc["target"]).resolve())
    doc.setdefault("gains", {}).update(gains)
    cfg = tmp_path / "bad_gains.yaml"
    cfg.write_text(yaml.safe_dump(doc))
    r = runner.invoke(app, ["calibrate-bounds", "--check", str(cfg)])
    assert r.exit_code == 2 and f"bad_gains.yaml: {key}" in r.stderr and problem in r.stderr, r.stderr


@pytest.mark.parametrize(
    "bounds, key, problem",
    [
        ({**SPEC_BOUNDS, "a11": [1000, 600]}, "bounds.a11", "lower bound must be < upper bound"),
        ({**SPEC_BOUNDS, "a22": [700, 700]}, "bounds.a22", "lower bound must be < upper bound"),
        ({**SPEC_BOUNDS, "a11": [-5, 600]}, "bounds.a11", "lower bound must be > 0"),
        ({**SPEC_BOUNDS, "a13_max": -1}, "bounds.a13_max", "must be >= 0"),
        ({**SPEC_BOUNDS, "a23_max": "lots"}, "bounds.a23_max", "must be a number"),
        ({k: v for k, v in SPEC_BOUNDS.items() if k != "a12_max"}, "bounds.a12_max", "missing"),
        ({**SPEC_BOUNDS, "a14_max": 3}, "bounds", "unknown key a14_max"),
    ],
)
def test_bad_bounds_exit_2_one_line(tmp_path, bounds, key, problem):
    src = write_bounds(tmp_path / "bad.yaml", bounds)
    r = runner.invoke(app, ["calibrate-bounds", str(src)])
    assert r.exit_code == 2, r.output
    assert r.stdout == ""
    lines = r.stderr.splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith(f"uvs: {src}: {key}: ") and problem in lines[0]
    assert "Traceback" not in r.output


@pytest.mark.parametrize(
    "args, needle",
    [
        (["calibrate-bounds", "missing.yaml"], "missing.yaml: no such file"),
        (["calibrate-bounds"], "exactly one of"),
        (["calibrate-bounds", str(BOUNDS_YAML), "-c", str(SAFE)], "exactly one of"),
        (["calibrate-bounds", str(BOUNDS_YAML), "--margin", "1"], "--margin: must be > 1"),
        (["calibrate-bounds", str(BOUNDS_YAML), "--k11", "-1"], "--k11: must be > 0"),
        (["calibrate-bounds", "--check", "nope.yaml"], "nope.yaml: no such file"),
        (["calibrate-bounds", "--check", str(SAFE), "--margin", "2"], "--check takes its gains"),
        (["calibrate-bounds", str(BOUNDS_YAML), "-o", str(BOUNDS_YAML)], "would overwrite the input"),
    ],
)
def test_bad_usage_exit_2_one_line(args, needle):
    before = BOUNDS_YAML.read_bytes()
    r = runner.invoke(app, args)
    assert r.exit_code == 2, r.output
    assert r.stderr.count("\n") == 1 and needle in r.stderr, r.stderr
    assert BOUNDS_YAML.read_bytes() == before


def test_bad_yaml_names_the_line(tmp_path):
    src = tmp_path / "broken.yaml"
    src.write_text("bounds: {a11: [600, 1000]\n  a22: oops: [\n")
    r = runner.invoke(app, ["calibrate-bounds", str(src)])
    assert r.exit_code == 2
    assert r.stderr.startswith(f"uvs: {src}: invalid YAML: line ") and r.stderr.count("\n") == 1


@pytest.mark.parametrize("change, needle", [
    ({"a12_max": 0}, "bounds.a12_max: 0 makes the (31) lower bound of k21 0, and (31) needs k21 > 0 strictly"),
    ({"a23_max": 0}, "bounds.a23_max: 0 makes the (31) lower bound of k32 0"),
    ({"a11": [1e-300, 1000], "a22": [1e-300, 1000]}, "lower bound of k21 overflows: bounds this far from a camera's"),
    ({"a12_max": 1e200}, "lower bound of k21 overflows"),
])
def test_bounds_that_leave_31_no_gain_name_the_bound_and_print_no_table(tmp_path, change, needle):
    """A zero bound makes a (31) lower bound 0 (which (31) does not take), bounds far from
    pixels make one overflow (or underflow to a division by zero): one line naming the bound
    or saying why, exit 2, and nothing on stdout (no table of gains that are not given)."""
    path = write_bounds(tmp_path / "b.yaml", {**SPEC_BOUNDS, **change})
    r = runner.invoke(app, ["calibrate-bounds", str(path)])
    assert r.exit_code == 2 and r.stdout == "" and r.stderr.count("\n") == 1, (r.stdout, r.stderr)
    assert needle in r.stderr, r.stderr


def test_numbers_that_differ_are_printed_apart(tmp_path):
    """A margin just above 1 is printed as given, not as 1; a gain that misses its (31) bound by
    a hair reads as smaller than it, not as equal to it."""
    from uvs_cli.errors import apart

    r = runner.invoke(app, ["calibrate-bounds", str(BOUNDS_YAML), "--margin", "1.0000000001"])
    assert r.exit_code == 0 and "margin 1.0000000001" in r.stdout, r.stdout
    assert apart(615.0937, 615.09375) == ("615.0937", "615.0938")          # 6 digits would read 615.094 twice
    assert apart(2.0, 3.0) == ("2", "3") and apart(1.5, 1.5) == ("1.5", "1.5")
    # a margin a hair above 1: the written damping gains keep every digit that keeps them above
    # their (31) bounds, which --check then confirms
    out = tmp_path / "g.yaml"
    r = runner.invoke(app, ["calibrate-bounds", str(BOUNDS_YAML), "--margin", "1.0000000000000002", "-o", str(out)])
    assert r.exit_code == 0, r.output
    rot = yaml.safe_load(out.read_text())["gains"]["rotation"]
    lb = paper_gains(SPEC_BOUNDS, 1.0, 1.0, 1.0, 1.0)
    assert rot["k21"] > lb["k21"] and rot["k31"] > lb["k31"] and rot["k32"] > lb["k32"], (rot, lb)


def test_c_on_a_config_with_explicit_gains_says_it_computes_new_ones():
    """-c CONFIG where CONFIG gives explicit k21, k31, k32: the gains printed are new ones from
    the margin, and a note says so and names --check, which checks the config's own."""
    r = runner.invoke(app, ["calibrate-bounds", "-c", str(UNSAFE)])
    assert r.exit_code == 0
    assert r.stderr.startswith("uvs: note: ") and "gives explicit k21, k31, k32" in r.stderr and \
        "--check" in r.stderr, r.stderr
    assert runner.invoke(app, ["calibrate-bounds", "-c", str(SAFE)]).stderr == ""
