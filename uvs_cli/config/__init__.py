"""The run configuration of SPEC §5: one YAML file, loaded and validated into a typed ``Config``
(``records``): its values read by ``fields``, its sections by ``sections`` and ``simulation``.

Every problem is a ``ConfigError`` whose one-line message names the file, the dotted key and the
problem, e.g. ``config.yaml: bounds.a11: lower bound must be > 0``. Unknown keys are errors too
(they are almost always typos that would otherwise silently fall back to a default).

The rotation gains follow SPEC §3: either ``margin`` (the damping gains kω21, kω31, kω32 are
``margin ×`` their lower bounds of (31)) or explicit ``k21, k31, k32``, which are checked against
(31) and refused on a violation unless ``allow_unsafe_gains``. With ``preconditioning`` the bounds
used in (31) are those of T·A (SPEC §3), and kv, Γ act on the preconditioned pixels.

The gain formulas live in ``control.gains``; this module only feeds them validated numbers.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import yaml

from uvs_cli.config.fields import Ctx, integer, mapping, positive, require, string, type_name
from uvs_cli.config.records import (DEFAULT_CALIBRATION, DEFAULT_CONVERGENCE, DEFAULT_ESTIMATOR,
                                    DEFAULT_GAMMAS, DEFAULT_KV, DEFAULT_MAX_GAP, DEFAULT_MAX_TRACK_FRAMES,
                                    DEFAULT_ROTATION, PHI_SIZES, TOP_LEVEL_KEYS, CameraPoseSpec, Config,
                                    Convergence, DesiredSpec, GainInputs, Gains, Preconditioning, RigPlacement,
                                    RotationSpec, SimCamera, SimFaults, SimulationConfig)
from uvs_cli.config.sections import (controller_gains, preconditioned, read_bounds, read_calibration,
                                     read_convergence, read_desired, read_gains, read_preconditioning,
                                     read_rotation_spec, resolve_path, resolve_rotation_gains)
from uvs_cli.config.simulation import read_simulation
from uvs_cli.control.gains import Bounds
from uvs_cli.status import CALIBRATION_MODES

__all__ = [
    "Config",
    "Convergence",
    "DesiredSpec",
    "Gains",
    "Preconditioning",
    "RotationSpec",
    "SimulationConfig",
    "SimCamera",
    "RigPlacement",
    "CameraPoseSpec",
    "SimFaults",
    "load_config",
    "load_bounds_file",
    "controller_gains",
    "load_gain_inputs",
    "GainInputs",
    "resolve_rotation_gains",
    "effective_bounds",
    "DEFAULT_KV",
    "DEFAULT_GAMMAS",
    "PHI_SIZES",
    "DEFAULT_ROTATION",
    "DEFAULT_CONVERGENCE",
    "DEFAULT_MAX_GAP",
    "DEFAULT_MAX_TRACK_FRAMES",
    "DEFAULT_ESTIMATOR",
    "DEFAULT_CALIBRATION",
    "CALIBRATION_MODES",
    "Bounds",
]


# a log given where the config goes (-c LOG): said so, not as bad YAML (the readers are not
# imported here: calibrate-bounds reads configs without them)
_LOG_MAGIC = ((b"\x89MCAP", "an MCAP log"), (b"#ROSBAG", "a ROS 1 bag"), (b"SQLite format 3\x00", "a ROS 2 bag's database"))


def _read(path: Path | str) -> tuple[Ctx, bytes, dict[str, Any]]:
    path = Path(path)
    ctx = Ctx(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ctx.err("", "no such file") from None
    except IsADirectoryError:
        raise ctx.err("", "is a directory, not a YAML file") from None
    except OSError as exc:
        raise ctx.err("", f"cannot read: {exc.strerror or exc}") from None
    for magic, what in _LOG_MAGIC:
        if data.startswith(magic):
            raise ctx.err("", f"is {what}, not a config YAML (uvs replay LOG -c CONFIG)")
    try:
        doc = yaml.safe_load(data)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        raise ctx.err("", f"invalid YAML: {where}{exc.problem}") from None
    except yaml.YAMLError as exc:
        raise ctx.err("", f"invalid YAML: {str(exc).splitlines()[0]}") from None
    if doc is None:
        doc = {}
    if not isinstance(doc, dict):
        raise ctx.err("", f"must hold a YAML mapping, got {type_name(doc)}")
    return ctx, data, doc


def load_config(path: Path | str, *, allow_unsafe_gains: bool = False) -> Config:
    """Load and validate a SPEC §5 configuration (raises ConfigError with file: key: problem)."""
    ctx, data, doc = _read(path)
    mapping(ctx, "", doc, TOP_LEVEL_KEYS)

    target = resolve_path(ctx, string(ctx, "target", require(ctx, "", doc, "target")))
    if target.is_dir():
        raise ctx.err("target", f"is a folder, not a target file: {target}")
    if not target.is_file():
        raise ctx.err("target", f"no such file: {target}")
    topic = doc.get("topic")
    if topic is not None:
        topic = string(ctx, "topic", topic)
    feature_index = integer(ctx, "feature_index", doc.get("feature_index", 1))
    if not 1 <= feature_index <= 4:
        raise ctx.err("feature_index", f"must be 1, 2, 3 or 4 (O_1..O_4), got {feature_index}")
    bounds = read_bounds(ctx, require(ctx, "", doc, "bounds"))
    pre = read_preconditioning(ctx, doc.get("preconditioning"))
    max_track_frames = integer(ctx, "max_track_frames", doc.get("max_track_frames", DEFAULT_MAX_TRACK_FRAMES))
    if max_track_frames < 0:
        raise ctx.err("max_track_frames", f"must be >= 0, got {max_track_frames}")
    return Config(
        path=ctx.path.resolve(),
        sha256=hashlib.sha256(data).hexdigest(),
        target=target,
        bounds=bounds,
        gains=read_gains(ctx, doc.get("gains"), bounds, pre, allow_unsafe_gains),
        topic=topic,
        desired=read_desired(ctx, doc.get("desired")),
        feature_index=feature_index,
        max_gap=positive(ctx, "max_gap", doc.get("max_gap", DEFAULT_MAX_GAP)),
        estimator=string(ctx, "estimator", doc.get("estimator", DEFAULT_ESTIMATOR)),
        calibration=read_calibration(ctx, doc.get("calibration", DEFAULT_CALIBRATION)),
        preconditioning=pre,
        convergence=read_convergence(ctx, doc.get("convergence")),
        max_track_frames=max_track_frames,
        simulation=read_simulation(ctx, doc.get("simulation")),
        allow_unsafe_gains=allow_unsafe_gains,
    )


def load_bounds_file(path: Path | str) -> Bounds:
    """The ``bounds:`` mapping of a BOUNDS.yaml, which holds nothing else. A config given in its
    place is refused, naming -c: its preconditioning and gains change the gains (31) needs, and
    read as a bounds file they would be left out (gains for the bounds of A, not of T·A)."""
    ctx, _, doc = _read(path)
    config_keys = [str(k) for k in doc if k != "bounds" and k in TOP_LEVEL_KEYS]
    if config_keys:
        raise ctx.err("", f"holds {', '.join(config_keys)}: a config, not a bounds file: give it as "
                          f"-c {path} (its preconditioning and gains count in (31))")
    mapping(ctx, "", doc, ("bounds",))
    return read_bounds(ctx, require(ctx, "", doc, "bounds"))


def load_gain_inputs(path: Path | str) -> GainInputs:
    """Only ``bounds``, ``gains.rotation`` (and ``preconditioning``, which changes the bounds
    used in (31)) of a config, for ``uvs calibrate-bounds -c/--check``."""
    ctx, _, doc = _read(path)
    mapping(ctx, "", doc, TOP_LEVEL_KEYS)
    bounds = read_bounds(ctx, require(ctx, "", doc, "bounds"))
    pre = read_preconditioning(ctx, doc.get("preconditioning"))
    gains = doc.get("gains")
    rotation = None
    if gains is not None:
        if not isinstance(gains, dict):
            raise ctx.err("gains", f"must be a mapping, got {type_name(gains)}")
        if gains.get("rotation") is not None:
            rotation = read_rotation_spec(ctx, gains["rotation"])
    # every gain checked as uvs replay checks it (an unknown key, a negative kv or Γ): a --check
    # that passes a config the replay refuses would let a CI job go green on it; (31) itself is
    # the caller's to check and say
    read_gains(ctx, gains, bounds, pre, True)
    return GainInputs(ctx.path, bounds, rotation, pre)


def effective_bounds(inputs: GainInputs) -> Bounds:
    """The bounds (31) must use for ``inputs``: those of T·A when preconditioning is on."""
    return preconditioned(inputs.bounds, inputs.preconditioning)
