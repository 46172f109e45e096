"""The typed records of a configuration (SPEC §5) and its defaults: what ``load_config`` returns."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from uvs_cli.control.gains import Bounds, GainCondition, RotationGains, preconditioner
from uvs_cli.errors import ConfigError
from uvs_cli.status import Calibration, DesiredKind, Estimator

if TYPE_CHECKING:  # imported lazily at run time: calibrate-bounds must not need them
    from uvs_cli.control.controller import ControllerConfig
    from uvs_cli.vision.target import Target

# Defaults are the SPEC §5 example values.
DEFAULT_ROTATION = {"k11": 1.0, "k22": 1.0, "k33": 1.0, "margin": 1.1}
DEFAULT_KV = (0.002, 0.002, 1.0)
DEFAULT_GAMMAS = (1.0e-13, 1.0e-13, 1.0e-7)
PHI_SIZES = (15, 13, 5)  # n_1, n_2, n_3 of the SPEC §3 regressor table
# ‖e‖ ≤ 1 (about one pixel, e mixes pixels and -ln α) and ‖q̄_v‖ = sin(θ/2) ≤ 0.005 (≈ 0.57°).
DEFAULT_CONVERGENCE = {"e": 1.0, "qv": 0.005}
DEFAULT_MAX_TRACK_FRAMES = 10
DEFAULT_MAX_GAP = 0.5
DEFAULT_ESTIMATOR = Estimator.BEST
# where the camera matrix Â used to measure R̄ comes from (replay.calibration)
DEFAULT_CALIBRATION = Calibration.CAUSAL.value

TOP_LEVEL_KEYS = (
    "target", "topic", "desired", "feature_index", "bounds", "gains", "max_gap", "estimator",
    "preconditioning", "convergence", "max_track_frames", "simulation", "calibration",
)  # fmt: skip


@dataclass(frozen=True)
class DesiredSpec:
    """Where the desired image comes from (SPEC §5 ``desired``).

    kind: ``first`` | ``last`` | ``time`` (``seconds`` after the log start) | ``image`` (``path``,
    resolved relative to the config file) | ``topic`` (the first image on ``topic`` of the log,
    e.g. ``/sim/desired_image`` written by ``uvs simulate``).
    """

    kind: DesiredKind
    seconds: float | None = None
    path: Path | None = None
    topic: str | None = None


@dataclass(frozen=True)
class RotationSpec:
    """``gains.rotation`` as written: ``margin`` xor explicit ``k21, k31, k32``."""

    k11: float
    k22: float
    k33: float
    margin: float | None = None
    k21: float | None = None
    k31: float | None = None
    k32: float | None = None

    @property
    def explicit(self) -> bool:
        return self.margin is None


@dataclass(frozen=True)
class Preconditioning:
    """SPEC §3 image preconditioning ``T = [[s,0,-s cx],[0,s,-s cy],[0,0,1]]``."""

    scale: float
    cx: float
    cy: float

    def matrix(self) -> np.ndarray:
        return preconditioner(self.scale, self.cx, self.cy)


@dataclass(frozen=True, eq=False)  # holds arrays: == would be ambiguous
class Gains:
    """All controller gains, resolved: rotation (30) satisfying (31) unless allowed otherwise."""

    rotation: RotationGains
    kv: np.ndarray  # (3,) of (40)
    gamma: tuple[np.ndarray, np.ndarray, np.ndarray]  # diagonals of Γ1 (15,), Γ2 (13,), Γ3 (5,)
    margin: float | None  # None when k21, k31, k32 were given explicitly
    conditions: tuple[GainCondition, ...]  # (31) evaluated with the bounds actually used
    bounds_used: Bounds  # those of A, or of T·A with preconditioning

    @property
    def safe(self) -> bool:
        return all(c.ok for c in self.conditions)


@dataclass(frozen=True)
class Convergence:
    """Thresholds for the time to convergence: ‖e‖ ≤ e and ‖q̄_v‖ ≤ qv (and staying there)."""

    e: float = DEFAULT_CONVERGENCE["e"]
    qv: float = DEFAULT_CONVERGENCE["qv"]


@dataclass(frozen=True, eq=False)  # holds arrays: == would be ambiguous
class SimCamera:
    intrinsics: np.ndarray  # (3,3) true A, upper triangular, a11, a22 > 0
    size: tuple[int, int]  # (width, height)
    noise: float  # std of additive image noise, grey levels


@dataclass(frozen=True, eq=False)  # holds arrays: == would be ambiguous
class RigPlacement:
    """A board in the world (z up), SPEC §5. Axes are orthonormalised (x kept, y made ⟂ x)."""

    center: np.ndarray  # (3,)
    x_axis: np.ndarray  # (3,) unit
    y_axis: np.ndarray  # (3,) unit, ⟂ x_axis


@dataclass(frozen=True, eq=False)  # holds arrays: == would be ambiguous
class CameraPoseSpec:
    """A camera by ``eye`` and ``look_at`` (SPEC §5: z toward look_at, x = unit(z × up), up = +z).

    ``roll`` (degrees about the optical axis) is a simulator extension for start poses whose
    rotation is mostly about z.
    """

    eye: np.ndarray  # (3,)
    look_at: np.ndarray  # (3,)
    roll: float = 0.0


@dataclass(frozen=True)
class SimFaults:
    """Faults the simulator injects (times in s from the first frame); see sim.simulator.Faults."""

    gaps: tuple[tuple[float, float], ...] = ()  # [t0, t1): no frames, camera holds still
    blur: tuple[tuple[float, float, float], ...] = ()  # [t0, t1, sigma px)
    corrupt: tuple[float, ...] = ()  # frames nearest these times get undecodable bytes


@dataclass(frozen=True, eq=False)  # holds arrays: == would be ambiguous
class SimulationConfig:
    camera: SimCamera
    rig: dict[str, RigPlacement]
    start: CameraPoseSpec
    desired: CameraPoseSpec
    rate: float  # Hz
    duration: float  # s
    seed: int | None = None
    faults: SimFaults = field(default_factory=SimFaults)
    image_format: str = "png"  # of compressed images: png (lossless) or jpeg


@dataclass(frozen=True, eq=False)  # holds arrays: == would be ambiguous
class Config:
    """A validated SPEC §5 configuration. Paths are absolute, resolved against the config file."""

    path: Path
    sha256: str  # of the file bytes
    target: Path
    bounds: Bounds
    gains: Gains
    topic: str | None = None
    desired: DesiredSpec = field(default_factory=lambda: DesiredSpec(DesiredKind.LAST))
    feature_index: int = 1  # 1-based, O_1..O_4
    max_gap: float = DEFAULT_MAX_GAP
    estimator: str = DEFAULT_ESTIMATOR
    calibration: str = DEFAULT_CALIBRATION
    preconditioning: Preconditioning | None = None
    convergence: Convergence = field(default_factory=Convergence)
    max_track_frames: int = DEFAULT_MAX_TRACK_FRAMES
    simulation: SimulationConfig | None = None
    allow_unsafe_gains: bool = False

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def T(self) -> np.ndarray | None:
        """The preconditioning matrix T of SPEC §3, or None when off."""
        return None if self.preconditioning is None else self.preconditioning.matrix()

    def controller_config(self) -> "ControllerConfig":
        from uvs_cli.control.controller import ControllerConfig

        return ControllerConfig(
            gains=self.gains.rotation,
            kv=self.gains.kv.copy(),
            gamma=tuple(g.copy() for g in self.gains.gamma),
            feature_index=self.feature_index,
            max_gap=self.max_gap,
            T=self.T,
        )

    def load_target(self) -> "Target":
        """The target file (vision.target.load_target); with a simulation, every board placed."""
        from uvs_cli.vision.target import load_target

        target = load_target(self.target)
        if self.simulation is not None:
            names = [b.name for b in target.boards]
            missing = [n for n in names if n not in self.simulation.rig]
            extra = [n for n in self.simulation.rig if n not in names]
            if missing:
                raise ConfigError(
                    f"{self.path}: simulation.rig: no placement for board(s) {', '.join(missing)} "
                    f"of {self.target.name}"
                )
            if extra:
                raise ConfigError(
                    f"{self.path}: simulation.rig: board(s) {', '.join(extra)} not in "
                    f"{self.target.name} (boards: {', '.join(names)})"
                )
        return target

    def require_simulation(self) -> SimulationConfig:
        if self.simulation is None:
            raise ConfigError(f"{self.path}: simulation: missing (uvs simulate needs it)")
        return self.simulation


@dataclass(frozen=True)
class GainInputs:
    """What ``uvs calibrate-bounds`` reads of a config: only ``bounds`` and ``gains``."""

    path: Path
    bounds: Bounds
    rotation: RotationSpec | None  # None when the file has no gains.rotation
    preconditioning: Preconditioning | None
