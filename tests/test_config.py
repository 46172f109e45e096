"""uvs_cli.config: SPEC §5 loading, and one-line `file: key: problem` errors for bad configs."""

from __future__ import annotations

import copy
import hashlib
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from uvs_cli.config import DEFAULT_GAMMAS, load_bounds_file, load_config, load_gain_inputs
from uvs_cli.control.gains import Bounds, preconditioned_bounds, preconditioner
from uvs_cli.errors import ConfigError, UvsError

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "fixtures"

SPEC_DOC = {
    "target": "targets/two_face_charuco.yaml",
    "topic": "/camera/image_raw",
    "desired": "last",
    "feature_index": 1,
    "bounds": {"a11": [600, 1000], "a22": [600, 1000], "a12_max": 10, "a13_max": 400, "a23_max": 300},
    "gains": {
        "rotation": {"k11": 1.0, "k22": 1.0, "k33": 1.0, "margin": 1.1},
        "translation": {"kv": [0.002, 0.002, 1.0]},
        "adaptation": {"gamma1": 1.0e-13, "gamma2": 1.0e-13, "gamma3": 1.0e-7},
    },
    "max_gap": 0.5,
    "estimator": "best",
    "simulation": {
        "camera": {"intrinsics": [[800, 4, 330], [0, 780, 235], [0, 0, 1]], "size": [640, 480], "noise": 1.0},
        "rig": {
            "A": {"center": [0.16, 0, 0], "x_axis": [0.707, 0.707, 0], "y_axis": [0.707, -0.707, 0]},
            "B": {"center": [0, 0, 0.16], "x_axis": [0, 0.707, 0.707], "y_axis": [0, 0.707, -0.707]},
        },
        "start": {"eye": [0.75, 0.18, 0.55], "look_at": [0.05, 0.03, 0.10]},
        "desired": {"eye": [0.62, 0.0, 0.62], "look_at": [0.08, 0.0, 0.08]},
        "rate": 30,
        "duration": 10,
    },
}


@pytest.fixture
def cfgdir(tmp_path: Path) -> Path:
    (tmp_path / "targets").mkdir()
    (tmp_path / "targets" / "two_face_charuco.yaml").write_text("dictionary: DICT_5X5_100\n")
    (tmp_path / "goal.png").write_bytes(b"\x89PNG\r\n\x1a\n")  # only its existence is checked here
    return tmp_path


def write(d: Path, doc: dict, name: str = "config.yaml") -> Path:
    p = d / name
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


def with_(path: str, value, doc: dict = SPEC_DOC) -> dict:
    """A copy of doc with the dotted key set (value ... deletes it)."""
    doc = copy.deepcopy(doc)
    *parents, last = path.split(".")
    node = doc
    for k in parents:
        node = node.setdefault(k, {})
    if value is ...:
        del node[last]
    else:
        node[last] = value
    return doc


def error_of(d: Path, doc: dict, **kw) -> str:
    p = write(d, doc)
    with pytest.raises(ConfigError) as info:
        load_config(p, **kw)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"{p}: ")
    return msg[len(f"{p}: "):]


def test_spec_example_loads(cfgdir):
    p = write(cfgdir, SPEC_DOC)
    c = load_config(p)
    assert c.target == (cfgdir / "targets" / "two_face_charuco.yaml").resolve()
    assert c.topic == "/camera/image_raw" and c.desired.kind == "last"
    assert c.bounds == Bounds(a11=(600.0, 1000.0), a22=(600.0, 1000.0), a12_max=10.0, a13_max=400.0, a23_max=300.0)
    assert c.sha256 == hashlib.sha256(p.read_bytes()).hexdigest()
    assert c.feature_index == 1 and c.max_gap == 0.5 and c.estimator == "best"
    np.testing.assert_array_equal(c.gains.kv, [0.002, 0.002, 1.0])
    assert [g.shape for g in c.gains.gamma] == [(15,), (13,), (5,)]
    assert np.all(c.gains.gamma[0] == 1e-13) and np.all(c.gains.gamma[2] == 1e-7)
    # margin gains: each damping gain is 1.1 × its (31) lower bound, so all hold
    assert c.gains.margin == 1.1 and c.gains.safe
    for cond in c.gains.conditions:
        assert math.isclose(cond.value, 1.1 * cond.lower_bound, rel_tol=1e-12)
    sim = c.simulation
    assert sim is not None and sim.rate == 30 and sim.duration == 10 and sim.camera.size == (640, 480)
    np.testing.assert_array_equal(sim.camera.intrinsics, SPEC_DOC["simulation"]["camera"]["intrinsics"])
    for pl in sim.rig.values():  # rounded 0.707 axes become an exact orthonormal pair
        assert abs(np.linalg.norm(pl.x_axis) - 1) < 1e-12 and abs(pl.x_axis @ pl.y_axis) < 1e-12
    assert c.convergence.e > 0 and c.convergence.qv > 0 and c.max_track_frames == 10


def test_minimal_config_has_spec_defaults(cfgdir):
    c = load_config(write(cfgdir, {"target": SPEC_DOC["target"], "bounds": SPEC_DOC["bounds"]}))
    assert c.topic is None and c.desired.kind == "last" and c.simulation is None
    assert c.gains.margin == 1.1 and c.gains.rotation.k11 == 1.0
    assert tuple(float(g[0]) for g in c.gains.gamma) == DEFAULT_GAMMAS
    assert c.preconditioning is None and c.T is None


def test_target_and_desired_image_resolve_against_the_config_file(cfgdir, monkeypatch):
    sub = cfgdir / "configs"
    sub.mkdir()
    doc = with_("target", "../targets/two_face_charuco.yaml", with_("desired", "../goal.png"))
    monkeypatch.chdir("/")
    c = load_config(write(sub, doc))
    assert c.target == (cfgdir / "targets" / "two_face_charuco.yaml").resolve()
    assert c.desired.kind == "image" and c.desired.path == (cfgdir / "goal.png").resolve()


@pytest.mark.parametrize(
    "value, kind, attr, want",
    [
        ("first", "first", None, None),
        (2.5, "time", "seconds", 2.5),
        ("3", "time", "seconds", 3.0),
        ("/sim/desired_image", "topic", "topic", "/sim/desired_image"),
        ({"topic": "/cam/goal"}, "topic", "topic", "/cam/goal"),
        ({"time": 1}, "time", "seconds", 1.0),
    ],
)
def test_desired_forms(cfgdir, value, kind, attr, want):
    c = load_config(write(cfgdir, with_("desired", value)))
    assert c.desired.kind == kind
    if attr:
        assert getattr(c.desired, attr) == want


def test_explicit_gains_violating_31_are_refused_unless_allowed(cfgdir):
    doc = with_("gains.rotation", {"k11": 1.0, "k22": 1.0, "k33": 1.0, "k21": 0.0005, "k31": 700.0, "k32": 10.0})
    msg = error_of(cfgdir, doc)
    assert msg.startswith("gains.rotation.k21: 0.0005 violates (31): needs > 0.000625")
    assert "(and k32)" in msg and "--allow-unsafe-gains" in msg
    c = load_config(write(cfgdir, doc), allow_unsafe_gains=True)
    assert not c.gains.safe and [x.name for x in c.gains.conditions if not x.ok] == ["k21", "k32"]
    assert c.gains.rotation.k21 == 0.0005 and c.allow_unsafe_gains


def test_explicit_gains_satisfying_31_load(cfgdir):
    doc = with_("gains.rotation", {"k11": 1.0, "k22": 1.0, "k33": 1.0, "k21": 0.001, "k31": 700.0, "k32": 200.0})
    c = load_config(write(cfgdir, doc))
    assert c.gains.safe and c.gains.margin is None and c.gains.rotation.k2 == 0.001 + 1.0 + 1.0


def test_shipped_fixture_configs():
    b = load_bounds_file(FIXTURES / "bounds" / "bounds.yaml")
    assert b == Bounds((600.0, 1000.0), (600.0, 1000.0), 10.0, 400.0, 300.0)
    if not (FIXTURES / "targets" / "two_face_charuco.yaml").is_file():
        pytest.skip("the target fixture is not there yet")
    with pytest.raises(ConfigError, match=r"unsafe_gains\.yaml: gains\.rotation\.k21: .*violates \(31\)"):
        load_config(FIXTURES / "configs" / "unsafe_gains.yaml")
    for name in ("safe", "approach", "replay_approach"):
        c = load_config(FIXTURES / "configs" / f"{name}.yaml")
        assert c.gains.safe and c.bounds == b
    sim = load_config(FIXTURES / "configs" / "approach.yaml").require_simulation()
    assert (sim.rate, sim.duration, sim.camera.size) == (10.0, 10.0, (640, 480))
    assert load_config(FIXTURES / "configs" / "replay_approach.yaml").desired.topic == "/sim/desired_image"


def test_preconditioning_uses_bounds_of_TA_in_31(cfgdir):
    doc = with_("preconditioning", {"scale": 0.00125, "cx": 320, "cy": 240})
    c = load_config(write(cfgdir, doc))
    T = preconditioner(0.00125, 320, 240)
    np.testing.assert_array_equal(c.T, T)
    used = preconditioned_bounds(c.bounds, T)
    assert c.gains.bounds_used == used and c.gains.bounds_used != c.bounds
    # damping gains are margin × the lower bounds of (31) for the bounds of T·A
    k1 = 3.0
    k21 = 1.1 * 0.25 * k1**2 * used.a12_max**2 / (used.a11[0] * used.a22[0])
    assert math.isclose(c.gains.rotation.k21, k21, rel_tol=1e-12)
    assert load_gain_inputs(write(cfgdir, doc)).preconditioning.scale == 0.00125


def test_gain_inputs_read_only_bounds_and_gains(cfgdir):
    doc = with_("target", ...)  # no target: calibrate-bounds does not need one
    doc = with_("simulation", "not even a mapping", doc)
    gi = load_gain_inputs(write(cfgdir, doc))
    assert gi.bounds.a13_max == 400.0 and gi.rotation.margin == 1.1


def test_controller_config(cfgdir):
    pytest.importorskip("uvs_cli.control.controller")
    doc = with_("feature_index", 3, with_("gains.adaptation.gamma2", [float(i) for i in range(13)]))
    c = load_config(write(cfgdir, doc))
    cc = c.controller_config()
    assert cc.gains == c.gains.rotation and cc.feature_index == 3 and cc.max_gap == 0.5 and cc.T is None
    np.testing.assert_array_equal(cc.gamma[1], np.arange(13.0))
    np.testing.assert_array_equal(cc.kv, [0.002, 0.002, 1.0])


def test_numbers_pyyaml_reads_as_strings_are_accepted(cfgdir):
    p = cfgdir / "config.yaml"
    p.write_text(
        "target: targets/two_face_charuco.yaml\n"
        "bounds: {a11: [6e2, 1e3], a22: [600, 1000], a12_max: 10, a13_max: 400, a23_max: 300}\n"
        "gains: {adaptation: {gamma1: 1e-13}}\n"
    )
    c = load_config(p)
    assert c.bounds.a11 == (600.0, 1000.0) and c.gains.gamma[0][0] == 1e-13


BAD = [
    # (dotted key, value (... = delete), expected "key: problem" prefix)
    ("bounds.a11", [0, 1000], "bounds.a11: lower bound must be > 0"),
    ("bounds.a11", [-600, 1000], "bounds.a11: lower bound must be > 0"),
    ("bounds.a22", [1000, 600], "bounds.a22: lower bound must be < upper bound"),
    ("bounds.a22", [600, 600], "bounds.a22: lower bound must be < upper bound"),
    ("bounds.a22", 600, "bounds.a22: must be [min, max]"),
    ("bounds.a12_max", -1, "bounds.a12_max: bound must be >= 0"),
    ("bounds.a23_max", "big", "bounds.a23_max: must be a number"),
    ("bounds.a13_max", True, "bounds.a13_max: must be a number"),
    ("bounds.a13_max", ..., "bounds.a13_max: missing"),
    ("bounds", ..., "bounds: missing"),
    ("bounds", [1, 2], "bounds: must be a mapping"),
    ("target", ..., "target: missing"),
    ("target", "nowhere.yaml", "target: no such file"),
    ("target", 3, "target: must be a non-empty string"),
    ("tpoic", "/cam", "unknown key tpoic (did you mean topic? allowed: target, "),
    ("feature_index", 0, "feature_index: must be 1, 2, 3 or 4"),
    ("feature_index", 5, "feature_index: must be 1, 2, 3 or 4"),
    ("feature_index", "one", "feature_index: must be an integer"),
    ("desired", "middle", "desired: must be first, last"),
    ("desired", -1.0, "desired: must be >= 0"),
    ("desired", "missing.png", "desired: no such image file"),
    ("desired", {"time": 1, "topic": "/x"}, "desired: a mapping must hold exactly one"),
    ("max_gap", 0, "max_gap: must be > 0"),
    ("max_track_frames", -1, "max_track_frames: must be >= 0"),
    ("estimator", "", "estimator: must be a non-empty string"),
    ("gains.rotation.k11", -1, "gains.rotation.k11: must be > 0"),
    ("gains.rotation.margin", 1.0, "gains.rotation.margin: must be > 1"),
    ("gains.rotation.kw21", 1.0, "gains.rotation: unknown key kw21"),
    ("gains.rotation.k1l", 1.0, "gains.rotation: unknown key k1l (did you mean k11? "),   # l for 1
    ("target", ".", "target: is a folder, not a target file"),
    ("gains.rotation.k21", 1.0, "gains.rotation.margin: give either margin or explicit"),
    ("gains.rotation.k1", 3.0, "gains.rotation.k1: k1, k2, k3 are derived"),
    ("gains.translation.kv", [1, 2], "gains.translation.kv: must be a list of 3 numbers"),
    ("gains.translation.kv", [1, 0, 2], "gains.translation.kv[1]: must be > 0"),
    ("gains.adaptation.gamma1", [1.0] * 14, "gains.adaptation.gamma1: must be a scalar or a list of 15"),
    ("gains.adaptation.gamma3", -1e-7, "gains.adaptation.gamma3: must be >= 0"),
    ("gains.adaptation.gamma2", [0.0] * 12 + ["x"], "gains.adaptation.gamma2[12]: must be a number"),
    ("gains.adaptation.gamma4", 1.0, "gains.adaptation: unknown key gamma4"),
    ("gains.kv", 1.0, "gains: unknown key kv"),
    ("convergence.e", 0, "convergence.e: must be > 0"),
    ("preconditioning", {"scale": 0.001, "cx": 320}, "preconditioning.cy: missing"),
    ("preconditioning", {"scale": -1, "cx": 320, "cy": 240}, "preconditioning.scale: must be > 0"),
    ("preconditioning", "auto", "preconditioning: must be a mapping"),
    ("simulation.camera.intrinsics", [[800, 0, 320], [1, 780, 240], [0, 0, 1]],
     "simulation.camera.intrinsics: must be upper triangular"),
    ("simulation.camera.intrinsics", [[-800, 0, 320], [0, 780, 240], [0, 0, 1]],
     "simulation.camera.intrinsics: a11 and a22 must be > 0"),
    ("simulation.camera.intrinsics", [[800, 0], [0, 780], [0, 0]], "simulation.camera.intrinsics[0]: must be a list of 3"),
    ("simulation.camera.size", [640], "simulation.camera.size: must be [width, height]"),
    ("simulation.camera.size", [640, 0], "simulation.camera.size: must be positive"),
    ("simulation.camera.noise", -1, "simulation.camera.noise: must be >= 0"),
    ("simulation.rig.A.x_axis", [1, 1, 0], "simulation.rig.A.x_axis: must be a unit vector"),
    ("simulation.rig.B.y_axis", [0, 0.707, 0.707], "simulation.rig.B.y_axis: must be orthogonal to x_axis"),
    ("simulation.rig.B.centre", [0, 0, 0], "simulation.rig.B: unknown key centre"),
    ("simulation.start.look_at", [0.75, 0.18, 0.55], "simulation.start.look_at: must differ from eye"),
    ("simulation.desired.look_at", [0.62, 0.0, 0.1], "simulation.desired: view direction is vertical"),
    ("simulation.rate", 0, "simulation.rate: must be > 0"),
    ("simulation.duration", -10, "simulation.duration: must be > 0"),
    ("simulation.duration", ..., "simulation.duration: missing"),
    ("simulation.seed", -3, "simulation.seed: must be >= 0"),
    ("simulation.start.roll", "a lot", "simulation.start.roll: must be a number"),
    ("simulation.faults.gaps", [[2.0, 1.0]], "simulation.faults.gaps[0]: needs 0 <= t0 < t1"),
    ("simulation.faults.blur", [[1.0, 2.0]], "simulation.faults.blur[0]: must be a list of 3 numbers"),
    ("simulation.faults.blur", [[1.0, 2.0, 0.0]], "simulation.faults.blur[0]: sigma must be > 0"),
    ("simulation.faults.corrupt", [-1], "simulation.faults.corrupt[0]: must be >= 0"),
    ("simulation.faults.drop", [], "simulation.faults: unknown key drop"),
    ("simulation.image_format", "gif", "simulation.image_format: must be png or jpeg"),
]


@pytest.mark.parametrize("key, value, want", BAD, ids=[f"{k}={v!r}"[:60] for k, v, _ in BAD])
def test_bad_config_one_line_naming_file_and_key(cfgdir, key, value, want):
    if key == "tpoic":
        doc = copy.deepcopy(SPEC_DOC)
        doc["tpoic"] = value
    elif key == "gains.rotation.k21":
        doc = with_("gains.rotation.k31", 1.0, with_("gains.rotation.k32", 1.0, with_(key, value)))
    elif key == "gains.rotation.k1":
        doc = with_(key, value)
    else:
        doc = with_(key, value)
    msg = error_of(cfgdir, doc)
    assert msg.startswith(want), msg


def test_unknown_top_level_keys_are_all_named(cfgdir):
    doc = copy.deepcopy(SPEC_DOC)
    doc["bound"] = {}
    doc["gain"] = {}
    msg = error_of(cfgdir, doc)
    assert msg.startswith("unknown keys bound, gain (did you mean bounds? allowed: ")


def test_inconsistent_derived_gain_is_refused(cfgdir):
    rot = {"k11": 1.0, "k22": 1.0, "k33": 1.0, "k21": 0.001, "k31": 700.0, "k32": 200.0, "k1": 3.0, "k2": 2.5}
    msg = error_of(cfgdir, with_("gains.rotation", rot))
    assert msg.startswith("gains.rotation.k2: is 2.5 but (30) gives 2.001")


def test_a_one_digit_typo_of_a_gain_left_out_is_guessed(cfgdir):
    """k2 for k22 reads as the derived gain k2 (a real key, refused without k21, k31, k32): when
    k22 itself is missing, the message guesses the typo; with k22 there, it does not."""
    rot = {"k11": 1.0, "k2": 1.0, "k33": 1.0, "margin": 1.1}
    msg = error_of(cfgdir, with_("gains.rotation", rot))
    assert msg.startswith("gains.rotation.k2: k1, k2, k3 are derived") and msg.endswith("(did you mean k22?)"), msg
    msg = error_of(cfgdir, with_("gains.rotation", dict(rot, k22=1.0)))
    assert "did you mean" not in msg, msg


def test_margin_with_zero_bound_is_refused(cfgdir):
    # a12_max: 0 makes the lower bound of k21 zero and margin × 0 = 0 is not > 0
    msg = error_of(cfgdir, with_("bounds.a12_max", 0))
    assert msg.startswith("gains.rotation.margin: margin × the (31) lower bound of k21 is 0")


@pytest.mark.parametrize(
    "text, want",
    [
        (None, "no such file"),
        ("bounds: [1, 2\n", "invalid YAML: line "),
        ("- a\n- b\n", "must hold a YAML mapping, got list"),
        ("", "target: missing"),
    ],
)
def test_unreadable_files(tmp_path, text, want):
    p = tmp_path / "config.yaml"
    if text is not None:
        p.write_text(text)
    with pytest.raises(UvsError) as info:
        load_config(p)
    assert str(info.value).startswith(f"{p}: {want}") and "\n" not in str(info.value)


@pytest.mark.parametrize("log, what", [("logs/approach.mcap", "an MCAP log"), ("logs/approach.bag", "a ROS 1 bag"),
                                       ("logs/approach_ros2/approach_ros2.db3", "a ROS 2 bag's database")])
def test_a_log_given_as_the_config_is_said_to_be_one(log, what):
    """`-c LOG` by mistake: the line says it is a log, not that the YAML has a bad character."""
    path = FIXTURES / log
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(info.value) == f"{path}: is {what}, not a config YAML (uvs replay LOG -c CONFIG)"


def test_directory_is_not_a_config(tmp_path):
    with pytest.raises(ConfigError, match="is a directory"):
        load_config(tmp_path)


def test_load_target_is_lazy_and_checks_the_rig(cfgdir):
    target = FIXTURES / "targets" / "two_face_charuco.yaml"
    pytest.importorskip("uvs_cli.vision.target")
    if not target.is_file():
        pytest.skip("the target fixture is not there yet")
    doc = with_("target", str(target))
    c = load_config(write(cfgdir, doc))
    assert [b.name for b in c.load_target().boards] == ["A", "B"]
    doc = with_("simulation.rig.C", {"center": [0, 0, 0], "x_axis": [1, 0, 0], "y_axis": [0, 1, 0]}, doc)
    with pytest.raises(ConfigError, match=r"simulation\.rig: board\(s\) C not in"):
        load_config(write(cfgdir, doc)).load_target()
    # a broken target file is not read at load time, only by load_target()
    bad = cfgdir / "targets" / "two_face_charuco.yaml"
    c = load_config(write(cfgdir, SPEC_DOC))
    bad.write_text("boards: 3\n")
    with pytest.raises(UvsError):
        c.load_target()


def test_simulator_extensions(cfgdir):
    doc = with_("simulation.faults", {"gaps": [[2, 2.6]], "blur": [[4, 5, 2.5]], "corrupt": [7]})
    doc = with_("simulation.image_format", "jpeg", with_("simulation.start.roll", 40, doc))
    sim = load_config(write(cfgdir, doc)).require_simulation()
    assert sim.faults.gaps == ((2.0, 2.6),) and sim.faults.blur == ((4.0, 5.0, 2.5),)
    assert sim.faults.corrupt == (7.0,) and sim.image_format == "jpeg" and sim.start.roll == 40.0
    plain = load_config(write(cfgdir, SPEC_DOC)).require_simulation()
    assert plain.faults.gaps == () and plain.image_format == "png" and plain.desired.roll == 0.0
