"""The controller's step for one frame: corners → R̄, α, points → commands (30), (40), update (41).

:class:`ServoStep` is the whole sequential part of `uvs replay`: the corner tracking that needs
the previous frame, the causal R̄ filter, and the controller, whose φ̂ integrates (41) over
time. It holds that state, so a script or a robot's own loop calls ``step.frame(image,
stamp_ns)`` once per image and sends ``result.v_c``, ``result.omega_c``. The replay drives the
very same object with frames its workers have decoded, detected or tracked, and measured
(:meth:`ServoStep.step` on a :class:`FrameInput`): a loop over a log's images gives the
replay's commands, frame by frame (SPEC §8).

Imports vision and control only: no log, writer, pool or summary.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from uvs_cli.control.controller import ControlOutput, Controller, Measurement
from uvs_cli.errors import UvsError, opencv_reason
from uvs_cli.status import Status
from uvs_cli.replay.calibration import StepCamera
from uvs_cli.replay.quality import gap_words, quality_status
from uvs_cli.replay.tracking import SegmentFrontend, image_key, other_size, same_value, starts_segment
from uvs_cli.vision.detect import NO_MARKER_AT_ALL, NOT_FULLY_VISIBLE, explain_missing_target, to_gray
from uvs_cli.vision.estimators import KNOWN_CAMERA, measure
from uvs_cli.vision.rbar_filter import filter_for
from uvs_cli.vision.explain import point_states, present
from uvs_cli.vision.target_kind import kind_of

__all__ = ["ServoStep", "FrameInput", "FrameResult", "Goal", "desired_problem", "estimator_label"]


@dataclass(frozen=True)
class FrameInput:
    """One frame as the step gets it. Three kinds, told apart by what is set:

    - ``gray`` set: the pixels and the corners detected in them (``corners``); the step carries
      corners from the previous frame into them (vision.track). ``vision`` may hold measure()
      of exactly the detected corners, reused when tracking leaves them as they were.
    - ``gray`` None, ``corners`` set: corners tracked and verified already (a segment of
      replay.tracking); ``vision`` is their measure(), or None to have the step measure them;
      with ``camera_version`` > 0 it is their measure_with_camera with that version of Â
      instead, used when the frame is measured with that very Â. ``view``, ``homs``: their
      camera_view and board homographies, when computed already.
    - neither: the image could not be used; ``status`` says why ("bad_image", ...) and
      ``reason`` in words.
    """
    stamp_ns: int                       # header stamp (log time where there is no header)
    frame_id: str = ""
    log_time_ns: int = 0
    status: Status = Status.OK
    reason: str = ""
    size: tuple[int, int] | None = None  # (width, height) of the image, when decoded
    gray: np.ndarray | None = None
    corners: Any = None                  # vision FrameCorners
    vision: Any = None                   # vision VisionResult of exactly ``corners``
    camera_version: int = 0              # the Â version ``vision`` was measured with (0: the estimator)
    view: Any = None                     # camera_view of ``corners`` (vision.camera), or None
    homs: Any = None                     # their board_homographies (vision.features), or None


def image_array(image: Any, what: str) -> np.ndarray:
    """``image`` as the step takes it: a numpy array, grey (h, w) or colour (h, w, 3 or 4: BGR,
    BGRA), 8 or 16 bit or float in 0..1; UvsError naming ``what`` for anything else."""
    if not isinstance(image, np.ndarray):
        raise UvsError(f"{what}: expected a numpy image array (grey h×w, or BGR h×w×3), "
                       f"got {type(image).__name__}")
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] in (1, 3, 4))):
        raise UvsError(f"{what}: expected a grey h×w or colour h×w×3 (BGR) or h×w×4 (BGRA) image, got an array of shape "
                       f"{image.shape}")
    if image.dtype.kind not in "uif":
        raise UvsError(f"{what}: expected integer or float pixels, got dtype {image.dtype}")
    if image.dtype.kind in "ui" and image.dtype not in (np.uint8, np.uint16):
        # other integer types (int64 after numpy arithmetic, int16, uint32) have no brightness
        # convention the detector could follow: read as they are, they find no target
        raise UvsError(f"{what}: integer pixels must be uint8 or uint16, got dtype {image.dtype}: "
                       f"pass image.astype(np.uint8) (values 0..255) or float pixels in 0..1")
    if image.dtype.kind == "f":
        # float pixels are read as 0..1 (OpenCV's convention): 0..255 would be all white. The
        # range is judged on the finite pixels: a NaN or inf one is what a frame holds (its
        # status), not how the frames are given
        finite = image[np.isfinite(image)]
        if finite.size and float(finite.max()) > 1.0 + 1e-6:
            raise UvsError(f"{what}: float pixels must be in 0..1 (these reach {float(finite.max()):g}): "
                           f"pass uint8 (image.astype(np.uint8)) or divide by 255")
    return image


def non_finite(image: np.ndarray) -> int:
    """How many pixels of a float image are NaN or inf (0 for integer pixels)."""
    return int(np.count_nonzero(~np.isfinite(image))) if image.dtype.kind == "f" else 0


@dataclass(frozen=True)
class FrameResult:
    """What one frame gives: the command (SPEC §7 /uvs/cmd), the state (/uvs/state) and the
    quality record (/uvs/quality). Invalid frames have zero commands and zero e, q̄, R̄, α;
    φ̂ is then unchanged. Pixel quantities are in raw image coordinates."""
    stamp_ns: int
    frame_id: str
    valid: bool
    status: str            # "ok", "gap" (valid, φ̂ not updated), or why the frame is invalid
    reason: str            # the status in words: why invalid, or why a gap ("" when ok)
    v_c: np.ndarray        # (3,) linear velocity command, camera frame (30)
    omega_c: np.ndarray    # (3,) angular velocity command, camera frame (40)
    rbar: np.ndarray       # (3,3) R̄ = A R A⁻¹
    alpha: np.ndarray      # (4,) depth ratios z*/z_i
    e: np.ndarray          # (3,) translation error
    q0: float              # scalar part of q̄
    qv: np.ndarray         # (3,) vector part of q̄ (exactly 0 when R̄ is below the noise level)
    points: np.ndarray     # (4,2) pixels of O_1..O_4
    phi1: np.ndarray       # φ̂ after this frame's update (41)
    phi2: np.ndarray
    phi3: np.ndarray
    vanishing_points: np.ndarray  # (3·families,) homogeneous, zeros when vision got none
    quality: dict[str, Any]       # diagnostic_msgs/DiagnosticStatus of /uvs/quality
    corners: Any                  # FrameCorners vision used, or None
    vision: Any = None            # VisionResult (after the R̄ filter), or None
    size: tuple[int, int] | None = None
    trivial: bool = False         # the frame is the desired image itself (e = 0 by construction)
    point_marks: tuple[tuple[Any, str, str, str], ...] | None = None  # points target: (xy, name, state, why)
    camera: Any = None            # the camera estimate (CameraModel) when it changed at this frame
    late: bool = False            # stamped before the latest frame stepped: its image is older than one already used

    @property
    def e_norm(self) -> float | None:
        return float(np.linalg.norm(self.e)) if self.valid else None


@dataclass(frozen=True)
class Goal:
    """The desired image as the step needs it."""
    target: Any          # for a points target, seeded for tracking (vision.points)
    gray: Any            # the grey desired image (None for a points target)
    corners: Any         # its FrameCorners
    what: str = "desired image"


# frames closer than this (ns) come from no camera (1 µs: a million frames a second): the live
# loop's stamps are then not nanoseconds (whole seconds, read as frames 1 ns apart)
MIN_FRAME_GAP_NS = 1_000


def estimator_label(target: Any, estimator: str) -> str:
    """The concrete estimator behind a config/CLI name (ValueError for an unknown one)."""
    return kind_of(target).estimator_label(estimator)


def desired_problem(target: Any, gray: Any, corners: Any, estimator: str) -> str | None:
    """Why the desired image cannot serve (it does not show the target well enough to
    measure), in words, or None. ValueError for an unknown estimator name."""
    check = measure(target, corners, corners, estimator=estimator)
    if check.status == Status.OK:
        return None
    # a wrong dictionary or marker ids say more than which corners are missing; an image
    # with no marker at all gets both
    which = kind_of(target).explain(corners, check)
    cause = explain_missing_target(target, gray) if gray is not None else NOT_FULLY_VISIBLE
    if cause == NOT_FULLY_VISIBLE:
        why = which or cause
    elif cause.startswith(NO_MARKER_AT_ALL) and which:
        why = f"{which}; {cause}"
    else:
        why = cause
    note = kind_of(target).desired_note()
    return f"{check.status}: {why}" + (f" ({note})" if note else "")


def _frozen(x: Any) -> np.ndarray:
    """A read-only float copy: a FrameResult is frozen, its arrays too (a live loop that clips
    the command in place gets an error, not a changed record; the controller's own state, which
    some of them come from, is not shared)."""
    a = np.array(x, dtype=float)
    a.flags.writeable = False
    return a


def _zeros_if_none(x: Any, n: int) -> np.ndarray:
    return np.zeros(n) if x is None else np.asarray(x, float).reshape(-1)


class ServoStep:
    """The controller's step, one frame at a time, with its adaptive state and the tracking.

    ``ServoStep(config, desired)``: ``config`` is what ``load_config`` returns, ``desired`` the
    desired image (numpy array, grey or BGR, or an image file's path). ``track`` False detects the target in every frame
    (as ``uvs replay --no-track``). ``calibration`` (default the config's) is where the camera
    matrix measuring R̄ comes from (replay.calibration: ``causal`` learns it from the desired
    image and the frames so far; ``per-frame`` does without). Raises UvsError when the desired image does not show the
    target well enough to measure, or for a ``kind: points`` target (whose desired points come
    from tracking through a whole log: use ``replay``)."""

    def __init__(self, config: Any, desired: np.ndarray, *, estimator: str | None = None,
                 track: bool = True, calibration: str | None = None) -> None:
        if isinstance(config, (str, Path)):        # a config file's path: loaded as load_config does
            from uvs_cli.config import load_config

            config = load_config(config)
        target = config.load_target()
        if not kind_of(target).detected:
            raise UvsError(f"{target.path}: a {target.kind} target is tracked through a whole log to "
                           f"find its desired points: use replay() for it")
        estimator = estimator or config.estimator
        if (calibration or getattr(config, "calibration", "causal")) == "whole-log":
            raise UvsError("calibration: whole-log needs the whole log before its first frame: use "
                           "replay() for it, or calibration='causal' (learnt from the frames so far)")
        if isinstance(desired, (str, Path)):
            from uvs_cli.logs.images import read_image_file_or_say

            desired = read_image_file_or_say(desired, "desired image")
        desired = image_array(desired, "desired image")
        if desired.size == 0:
            raise UvsError(f"desired image: the image is empty ({desired.shape[1]}x{desired.shape[0]} px)")
        if non_finite(desired):     # every frame is measured against it: no frame could be trusted
            raise UvsError(f"desired image: {non_finite(desired)} NaN or inf pixel(s)")
        gray = to_gray(desired)
        corners = kind_of(target).detect(gray)
        try:
            problem = desired_problem(target, gray, corners, estimator)
        except ValueError as ex:
            raise UvsError(f"estimator: {ex}") from None
        if problem:
            raise UvsError(f"desired image: {problem}")
        self._setup(config, Goal(target, gray, corners), estimator, track, None, calibration, None)

    @classmethod
    def for_goal(cls, config: Any, goal: Goal, estimator: str, *, track: bool = True,
                 label: str | None = None, calibration: str | None = None,
                 camera: Any = None) -> "ServoStep":
        """A step towards a desired image found already (the replay's), measuring with
        ``estimator``; ``label`` is the estimator name the quality record gives; ``camera`` the
        Â of a ``whole-log`` calibration (replay.calibration.whole_log_camera)."""
        step = cls.__new__(cls)
        step._setup(config, goal, estimator, track, label, calibration, camera)
        return step

    def _setup(self, cfg: Any, goal: Goal, estimator: str, track: bool, label: str | None,
               calibration: str | None, camera: Any) -> None:
        self.target, self.desired, self.estimator = goal.target, goal.corners, estimator
        self.kind = kind_of(goal.target)
        self.points_kind = self.kind.named_points
        self.label = label if label is not None else self.kind.estimator_label(estimator)
        self.max_track_frames = int(cfg.max_track_frames)
        self.tracker = self.kind.make_tracker(self.max_track_frames)
        self.rbar_filter = filter_for(estimator)  # causal (past frames only), or None
        mode = calibration or getattr(cfg, "calibration", "causal")
        try:
            self.camera = StepCamera(goal.target, goal.corners, mode, camera, getattr(cfg, "bounds", None))
        except ValueError as ex:
            raise UvsError(str(ex)) from None
        self.ctrl = Controller(cfg.controller_config())
        self.n_families = len(goal.target.families)
        self.reused = 0                     # worker measurements reused (frame by frame)
        self.track = bool(track) and self.kind.detected
        self._des_key = image_key(goal.gray) if goal.gray is not None else None
        self._k = 0                         # frames given to frame() so far
        self._stamp_prev: int | None = None  # the latest stamp of the frames stepped (ns)
        self._segment: SegmentFrontend | None = None
        self._prev_gray: np.ndarray | None = None
        self._held: set[int] | None = None          # points held in the previous frame
        self._last_xy: dict[int, np.ndarray] = {}  # last position of every point seen
        self._untouched: deque[bool] = deque(maxlen=8)  # did tracking leave detections as they were?
        self._ahead: deque[Any] = deque()   # Â of the frames advance_many()d but not stepped yet
        self._model = self.camera.model     # Â as of the last frame stepped

    # -- one image (a live loop) --------------------------------------------------------------
    def frame(self, image: np.ndarray | None, stamp_ns: int, frame_id: str = "",
              reason: str = "") -> FrameResult:
        """One image (grey or BGR) taken at ``stamp_ns`` (ns): its corners (tracked, or
        detected), then :meth:`step`. Frames must come in time order. ``image`` None: a frame
        that could not be decoded (``reason`` says why); it gives an invalid result."""
        if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, (int, np.integer, float, np.floating)):
            raise UvsError(f"stamp_ns: expected the image's time stamp in nanoseconds (an int), got "
                           f"{type(stamp_ns).__name__}")
        if isinstance(stamp_ns, (float, np.floating)) and not float(stamp_ns).is_integer():
            # a fraction of a nanosecond: seconds (time.time()), which would read as a jump back
            # in time here and forward again at the next frame, two frames lost to gaps
            raise UvsError(f"stamp_ns: {float(stamp_ns):.6g} has a fraction of a nanosecond: are these "
                           f"seconds? give nanoseconds as an int (time.time_ns(), or the header's stamp)")
        if int(stamp_ns) < 0:
            # no clock a camera stamps with reads before 1970 (or before a simulation's start)
            raise UvsError(f"stamp_ns: {int(stamp_ns)} is negative: give the image's time stamp in "
                           f"nanoseconds (time.time_ns(), or the header's stamp)")
        prev = self._stamp_prev
        if prev is not None and 0 < int(stamp_ns) - prev < MIN_FRAME_GAP_NS:
            # whole seconds (int(time.time())) read as frames 1 ns apart: φ̂ would hardly move
            raise UvsError(f"stamp_ns: {int(stamp_ns)} is {int(stamp_ns) - prev} ns after the previous "
                           f"frame, faster than any camera: are these seconds? give nanoseconds "
                           f"(time.time_ns(), or the header's stamp)")
        return self.step(self.input_of(image, stamp_ns, frame_id, reason))

    def input_of(self, image: np.ndarray | None, stamp_ns: int, frame_id: str = "",
                 reason: str = "") -> FrameInput:
        """The FrameInput of one image (None: it could not be decoded, ``reason`` says why),
        with this step's corner tracking: in segments (replay.tracking.starts_segment), as the
        replay."""
        import cv2

        first = starts_segment(self._k)
        self._k += 1
        prev, self._prev_gray = self._prev_gray, None
        if self.track and (first or self._segment is None):  # a segment starts, usable or not
            self._segment = SegmentFrontend(self.target, self.max_track_frames, self._des_key,
                                            lead=lambda: prev)
        if image is None:
            return FrameInput(int(stamp_ns), frame_id, status=Status.BAD_IMAGE,
                              reason=reason or "no image (None was given for this frame)")
        image = image_array(image, "frame")
        if image.size == 0:
            return FrameInput(int(stamp_ns), frame_id, status=Status.BAD_IMAGE,
                              reason=f"the image is empty ({image.shape[1]}x{image.shape[0]} px)")
        if non_finite(image):
            # what one frame holds (a driver's bad frame), not how the frames are given
            return FrameInput(int(stamp_ns), frame_id, status=Status.BAD_IMAGE,
                              reason=f"the image has {non_finite(image)} NaN or inf pixel(s)")
        try:
            gray = to_gray(image)
            size = (int(gray.shape[1]), int(gray.shape[0]))
            if not self.track:
                return FrameInput(int(stamp_ns), frame_id, size=size, gray=gray,
                                  corners=self.kind.detect(gray))
            assert self._segment is not None
            corners = self._segment.update(gray, first)
        except cv2.error as ex:
            why = opencv_reason(ex)
            return FrameInput(int(stamp_ns), frame_id, status=Status.BAD_IMAGE, reason=why)
        self._prev_gray = gray
        return FrameInput(int(stamp_ns), frame_id, size=size, corners=corners)

    # -- one prepared frame (the replay, and frame()) ---------------------------------------------
    @property
    def speculate(self) -> bool:
        """Worth measuring in the workers: tracking lately kept the detected corners as they
        were (a points target, which only tracking fills, never does: no wasted work there)."""
        if self.camera.measures_with() is not None:
            return False        # Â measures the frames: the estimator's guess would go unused
        maxlen = self._untouched.maxlen or 0
        return len(self._untouched) < maxlen or any(self._untouched)

    def advance_many(self, inputs: list[FrameInput]) -> list[Any]:
        """Add frames' boards (``inp.corners``, tracked already) to the camera estimate before
        their step(), so that they can be measured elsewhere meanwhile: for each, the Â it is to
        be measured with (vision.camera CameraModel), or None when its estimator measures it.
        Frames are advanced in the order they are then stepped; step() does not add them again.
        The camera estimate's work on them is shared (CameraEstimate.add_many)."""
        models = self.camera.add_many([inp.corners for inp in inputs], [inp.view for inp in inputs])
        self._ahead.extend(models)
        return [self.camera.measures_with(m) for m in models]

    def step(self, inp: FrameInput) -> FrameResult:
        """The frame's measurement and command: the corners tracked into ``inp.gray`` when it is
        given, measured (unless ``inp.vision`` holds that already), the R̄ filter, the
        controller; then the frame's quality record."""
        t = int(inp.stamp_ns) * 1e-9
        prev = self._stamp_prev
        # the latest stamp: a late frame does not move it back (control.controller's Δt rule)
        self._stamp_prev = int(inp.stamp_ns) if prev is None else max(prev, int(inp.stamp_ns))
        dt = 0.0 if prev is None else (int(inp.stamp_ns) - prev) * 1e-9
        # out of time order, told from the integer stamps: in seconds since 1970 a float resolves
        # 0.24 µs, and a frame 10 ns before the latest would read as Δt = 0
        late = prev is not None and int(inp.stamp_ns) < prev
        vr: Any = None
        corners: Any = None
        why = other_size(inp.size, getattr(self.desired, "size", None)) if inp.status == Status.OK else ""
        if why:
            if inp.gray is None and inp.corners is not None and self._ahead:
                self._ahead.popleft()       # advanced already: its place in the queue goes with it
            inp = FrameInput(inp.stamp_ns, inp.frame_id, inp.log_time_ns, Status.BAD_IMAGE, why)
        if inp.gray is not None:
            corners = self.tracker.update(inp.gray, inp.corners)
            self.camera.add(corners)
            self._model = self.camera.model
            vr = self.camera.measure(corners, lambda: self._reuse_or_measure(inp, corners))
            vr, out = self._control(vr, t, late)
        elif inp.corners is not None:
            corners = inp.corners
            if self._ahead:
                self._model = self._ahead.popleft()
            else:
                self.camera.add(corners, inp.view)
                self._model = self.camera.model
            own = inp.vision if not inp.camera_version else None
            given = inp.vision if inp.camera_version and inp.camera_version == getattr(self._model, "version", 0) else None
            vr = self.camera.measure(corners, lambda: own if own is not None else self._measure(corners),
                                     self._model, given)
            vr, out = self._control(vr, t, late)
        else:
            out = self.ctrl.step(None, t, inp.status, late=late)
        return self._result(inp, out, vr, corners, dt, late)

    def _measure(self, corners: Any) -> Any:
        return measure(self.target, corners, self.desired, estimator=self.estimator)

    def _reuse_or_measure(self, inp: FrameInput, corners: Any) -> Any:
        """A worker's measurement when tracking left its corners exactly as detected (the same
        numbers measure() gives), else measure() here."""
        untouched = same_value(corners, inp.corners)
        self._untouched.append(untouched)
        if inp.vision is not None and untouched:
            self.reused += 1
            return inp.vision
        return self._measure(corners)

    def _control(self, vr: Any, t: float, late: bool = False) -> tuple[Any, ControlOutput]:
        """The causal R̄ filter (when the estimator has one), then one controller step on the
        measurement, or on its status when it is not ok (``late``: out of time order)."""
        if self.rbar_filter is not None:
            vr = self.rbar_filter.update(vr, t)
        if vr.status == Status.OK:
            m = Measurement(rbar=vr.rbar, alpha=vr.alpha, points=vr.points, points_des=vr.points_des)
            return vr, self.ctrl.step(m, t, Status.OK, late=late)
        return vr, self.ctrl.step(None, t, Status(vr.status), late=late)

    def _marks(self, corners: Any) -> tuple[list[tuple[str, str, str]] | None,
                                           tuple[tuple[Any, str, str, str], ...] | None]:
        """A points target's per-point states (tracked / redetected / lost) and their marks."""
        if not self.points_kind or corners is None:
            return None, None
        states = point_states(self.target, corners, self._held)
        held = present(corners)
        b = corners.boards[0] if corners.boards else None
        if b is not None:
            for i, xy in zip(np.asarray(b.ids, int).tolist(), np.asarray(b.xy, float)):
                self._last_xy[i] = xy
        marks = tuple((self._last_xy.get(i), n, st, why) for i, (n, st, why) in enumerate(states))
        self._held = held
        return states, marks

    def _label_of(self, vr: Any) -> str:
        """The estimator name of the frame's quality record: known_camera when Â measured it."""
        used = vr is not None and (getattr(vr, "quality", None) or {}).get("camera_used") == 1.0
        return KNOWN_CAMERA if used else self.label

    def _result(self, inp: FrameInput, out: ControlOutput, vr: Any, corners: Any, dt: float,
                late: bool = False) -> FrameResult:
        if out.valid:
            reason = gap_words(dt, self.ctrl.config.max_gap) if out.status == Status.GAP else ""
        else:
            reason = self.kind.explain(corners, vr) if vr is not None else inp.reason
        trivial = corners is not None and same_value(corners, self.desired)
        states, marks = self._marks(corners)
        size = inp.size if inp.gray is None else (int(inp.gray.shape[1]), int(inp.gray.shape[0]))
        vp = getattr(vr, "vanishing_points", None) if vr is not None else None
        return FrameResult(
            stamp_ns=int(inp.stamp_ns), frame_id=inp.frame_id, valid=bool(out.valid),
            status=out.status, reason=reason,
            v_c=_frozen(out.v), omega_c=_frozen(out.omega),
            rbar=_frozen(out.rbar), alpha=_frozen(out.alpha),
            e=_frozen(out.e), q0=float(out.q0), qv=_frozen(out.qv),
            points=_frozen(out.points),
            phi1=_frozen(out.phi1), phi2=_frozen(out.phi2),
            phi3=_frozen(out.phi3),
            vanishing_points=_frozen(_zeros_if_none(vp, 3 * self.n_families)),
            quality=quality_status(out, vr, reason, self._label_of(vr), states, trivial),
            corners=corners, vision=vr, size=size, trivial=trivial, point_marks=marks,
            camera=self.camera.changed(self._model), late=bool(late))
