"""`uvs diff A B`: compare the derived channels of two `uvs replay` outputs (SPEC §6), for
golden-file CI.

The derived channels are `/uvs/cmd`, `/uvs/state` and `/uvs/annotations` (SPEC §7). They are
compared message by message: message counts, strings and bools exactly, numbers with a physical
tolerance per field in the field's own units (DEFAULT_TOLERANCES, documented in
docs/golden-ci.md; a YAML file overrides them). R̄ is compared as a rotation: the angle of
R̄_B R̄_A⁻¹, which is similar to R_B R_Aᵀ, so the angle is that of the conditioned matrix
T R̄ T⁻¹ for every conditioning T and needs no calibration. The adaptive estimates φ̂ compare
relative to the largest |φ̂| of their field over the file (their scale is set by the gains Γ).

Every differing field is reported: how many messages differ, the largest difference and where
(message index = frame, time since the first message; /uvs/camera_info, written when the
camera estimate changes, by its own message index). Channel metadata (uvs_version, sha256 of
config/target) is deliberately not compared: a golden file must survive a version bump that
changes no number. Times compare by value whatever their spelling (foxglove json ``{sec, nsec}``
or ROS ``{sec, nanosec}``), so the replay of the same images from an MCAP, a ROS 1 bag or a ROS 2
bag compares equal. A file with no derived channel is not a uvs output: UvsError (exit 2).
"""

from __future__ import annotations

import json
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uvs_cli.errors import UvsError
from uvs_cli.logs.readback import channel_metadata, read_derived

DERIVED_TOPICS = ("/uvs/cmd", "/uvs/state", "/uvs/annotations", "/uvs/camera_info")
# said beside an "equal": the diagnostics are not compared (their wording may change between
# versions without a number changing; every number they judge is in the channels above)
NOT_COMPARED = "/uvs/quality not compared"
NOT_PER_FRAME = ("/uvs/camera_info",)   # written when the camera estimate changes, not every frame

# channel -> field path (dotted, list indices dropped; the longest matching prefix wins) ->
# tolerance. kinds: abs (|a - b| <= tol, in `unit`), rotation (angle of R̄_B R̄_A⁻¹ <= tol rad),
# rel_scale (|a - b| <= tol · max |a| of that field over the file), text (numbers inside the
# string within tol relative, the rest exact).
DEFAULT_TOLERANCES: dict[str, dict[str, dict[str, Any]]] = {
    "/uvs/cmd": {
        "twist.linear": {"kind": "abs", "tol": 1e-7, "unit": "m/s"},
        "twist.angular": {"kind": "abs", "tol": 1e-7, "unit": "rad/s"},
    },
    "/uvs/state": {
        "points": {"kind": "abs", "tol": 1e-4, "unit": "px"},
        "e": {"kind": "abs", "tol": 1e-4, "unit": "px (e1, e2), 1 (e3 = -ln α1)"},
        "rbar": {"kind": "rotation", "tol": 1e-7, "unit": "rad"},
        "alpha": {"kind": "abs", "tol": 1e-7, "unit": "1"},
        "q0": {"kind": "abs", "tol": 1e-7, "unit": "1"},
        "qv": {"kind": "abs", "tol": 1e-7, "unit": "1"},
        "vanishing_points": {"kind": "abs", "tol": 1e-6, "unit": "(unit vector)"},
        "phi1": {"kind": "rel_scale", "tol": 1e-6, "unit": "of max |φ̂1|"},
        "phi2": {"kind": "rel_scale", "tol": 1e-6, "unit": "of max |φ̂2|"},
        "phi3": {"kind": "rel_scale", "tol": 1e-6, "unit": "of max |φ̂3|"},
    },
    "/uvs/annotations": {
        "circles.position": {"kind": "abs", "tol": 1e-4, "unit": "px"},
        "points.points": {"kind": "abs", "tol": 1e-4, "unit": "px"},
        "texts.text": {"kind": "text", "tol": 1e-2, "unit": "relative (|e| is printed to 3 digits)"},
        "metadata.value": {"kind": "text", "tol": 1e-4, "unit": "relative (e_norm is printed to 6 digits)"},
    },
    "/uvs/camera_info": {
        "k": {"kind": "abs", "tol": 1e-4, "unit": "px"},
        "p": {"kind": "abs", "tol": 1e-4, "unit": "px"},
    },
}
# numbers a tolerance does not cover (header stamps, sizes, colours): exactly, to rounding
FALLBACK = {"kind": "abs", "tol": 1e-9, "unit": ""}
KINDS = ("abs", "rotation", "rel_scale", "text")


@dataclass
class FieldDiff:
    channel: str
    field: str
    messages: int            # how many messages differ in this field
    largest: float           # the largest difference, in `unit` (inf: a structural difference)
    unit: str
    tolerance: float
    frame: int               # message index of the largest difference
    time: float | None       # its header time, seconds since the channel's first message
    a: Any = None
    b: Any = None

    def line(self) -> str:
        # most channels have one message a frame; the others (NOT_PER_FRAME) are counted as
        # the channel's own messages, and their time from its own first message
        what = f"message {self.frame} of the channel" if self.channel in NOT_PER_FRAME else f"frame {self.frame}"
        where = what + (f" (t = {self.time:.3f} s)" if self.time is not None else "")
        if not np.isfinite(self.largest):
            # values a line can show (a rotation, compared as one, has none: it says only where)
            values = "" if self.a is None and self.b is None else f": {self.a} != {self.b}"
            return f"{self.channel} {self.field}: {self.messages} message(s) differ, first at {where}{values}"
        # "1": a plain number; e's "px (e1, e2), 1 (e3 = -ln α1)" said with words for the 1
        unit = "" if self.unit in ("", "1") else f" {self.unit.replace(', 1 (', ', no unit (')}"
        # a rotation's difference is its angle; its two matrices are not worth a line
        values = "" if self.a is None and self.b is None else f": {_fmt(self.a)} != {_fmt(self.b)}"
        return (f"{self.channel} {self.field}: {self.messages} message(s) differ, largest {self.largest:.3g}"
                f"{unit} (tolerance {self.tolerance:g}) at {where}{values}")


@dataclass
class DiffResult:
    equal: bool
    message: str                                   # the printable report
    differences: list[FieldDiff] = field(default_factory=list)
    counts: dict[str, tuple[int, int]] = field(default_factory=dict)
    tolerances: dict = field(default_factory=dict)
    made_differently: dict[str, list[str]] = field(default_factory=dict)   # {metadata key: [A's, B's]}

    @property
    def same(self) -> bool:
        return self.equal

    def __str__(self) -> str:
        return self.message

    def to_dict(self) -> dict:
        return {"equal": self.equal,
                "channels": {t: {"messages_a": a, "messages_b": b} for t, (a, b) in self.counts.items()},
                "differences": [_jsonable(asdict(d)) for d in self.differences],
                "tolerances": self.tolerances, "made_differently": self.made_differently}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, float) and not np.isfinite(x):
        return None if np.isnan(x) else ("inf" if x > 0 else "-inf")
    if isinstance(x, (bytes, bytearray)):
        return f"<{len(x)} bytes>"
    return x


def _plain(x: Any) -> Any:
    """Decoded messages may hold numpy arrays or dataclasses; reduce to dict/list/scalars."""
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, dict):
        if set(x) == {"sec", "nsec"}:  # foxglove json time == builtin_interfaces/Time
            return {"sec": _plain(x["sec"]), "nanosec": _plain(x["nsec"])}
        return {k: _plain(v) for k, v in x.items() if not k.isupper()}  # ROS constants: type, not data
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if hasattr(x, "__dataclass_fields__"):
        return {k: _plain(getattr(x, k)) for k in x.__dataclass_fields__}
    return x


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _fmt(x: Any) -> str:
    s = repr(x)
    return s if len(s) <= 60 else s[:57] + "..."


def load_tolerances(path: Path | None) -> dict:
    """DEFAULT_TOLERANCES updated from a YAML file ``{channel: {field: {tol, kind?, unit?}}}``
    (a bare number is the tolerance), or from its ``tolerances`` key (the .golden.yaml beside a
    golden file); UvsError naming the file on anything else."""
    return _user_tolerances(path)[0]


def _user_tolerances(path: Path | None) -> tuple[dict, set[tuple[str, str]]]:
    """load_tolerances, and the (channel, field) keys the file set."""
    import copy

    tol = copy.deepcopy(DEFAULT_TOLERANCES)
    if path is None:
        return tol, set()
    import yaml

    try:
        data = yaml.safe_load(Path(path).read_text())
    except FileNotFoundError:
        raise UvsError(f"{path}: no such file") from None
    except (OSError, yaml.YAMLError) as exc:
        raise UvsError(f"{path}: cannot read tolerances ({str(exc).splitlines()[0]})") from None
    if data is None:
        return tol, set()
    if isinstance(data, dict) and isinstance(data.get("tolerances"), dict):
        data = data["tolerances"]         # a golden file's .golden.yaml (tools/make_golden.py)
    return tol, merge_tolerances(tol, data, str(path))


def merge_tolerances(tol: dict, data: Any, where: str) -> set[tuple[str, str]]:
    """``data`` (channel -> field -> tolerance or {tol, kind?, unit?}) merged into ``tol`` in
    place; the keys it set. A field given replaces the defaults under it too (``twist`` covers
    ``twist.linear`` and ``twist.angular``, which would otherwise win as the longer prefixes),
    unless ``data`` gives those as well. UvsError naming ``where`` on a channel that is not
    compared or a malformed tolerance."""
    if not isinstance(data, dict):
        raise UvsError(f"{where}: tolerances must be a mapping channel -> field -> tolerance")
    given: set[tuple[str, str]] = set()
    for ch, fields in data.items():
        ch = str(ch)
        if ch not in DERIVED_TOPICS:
            hint = " (it is not compared)" if ch == "/uvs/quality" else ""
            raise UvsError(f"{where}: {ch}: not a compared channel{hint}; the channels: {', '.join(DERIVED_TOPICS)}")
        if not isinstance(fields, dict):
            raise UvsError(f"{where}: {ch}: must map fields to tolerances")
        for f, spec in fields.items():
            f = str(f)
            old = tol.get(ch, {}).get(f, dict(FALLBACK))
            if _is_number(spec):
                spec = {"tol": spec}
            if not isinstance(spec, dict) or not _is_number(spec.get("tol")) or not spec["tol"] >= 0:
                raise UvsError(f"{where}: {ch}.{f}: needs a tolerance >= 0 (a number or {{tol: N}})")
            kind = spec.get("kind", old["kind"])
            if kind not in KINDS:
                raise UvsError(f"{where}: {ch}.{f}: kind must be one of {', '.join(KINDS)}, got {kind!r}")
            tol.setdefault(ch, {})[f] = {"kind": kind, "tol": float(spec["tol"]),
                                         "unit": str(spec.get("unit", old["unit"]))}
            given.add((ch, f))
    for ch, f in given:
        for g in [g for g in tol.get(ch, {}) if g.startswith(f + ".") and (ch, g) not in given]:
            del tol[ch][g]
    return given


def _unmatched(given: set[tuple[str, str]], seen: dict[str, set[str]], where: str) -> None:
    """UvsError for a field of the tolerances that no compared message has (a typo would
    otherwise leave its default in force without a word)."""
    for ch, f in sorted(given):
        paths = seen.get(ch)
        if paths is None:       # the channel is in neither output: nothing to match
            continue
        if not any(p == f or p.startswith(f + ".") for p in paths):
            tops = sorted({p.split(".")[0] for p in paths if p})
            raise UvsError(f"{where}: {ch}: no field {f!r} in these outputs (its fields: {', '.join(tops)})")


CAMERA_INFO = "/uvs/camera_info"


def _camera_info(m: dict) -> dict:
    """/uvs/camera_info in one shape for every family: foxglove.CameraCalibration (json) and
    sensor_msgs/CameraInfo (ROS; binning and ROI, which uvs leaves at zero, dropped) as header,
    size, distortion model and the matrices d, k, r, p."""
    if "timestamp" in m:
        t = m["timestamp"]
        header = {"stamp": {"sec": t.get("sec", 0), "nanosec": t.get("nsec", t.get("nanosec", 0))},
                  "frame_id": m.get("frame_id", "")}
    else:
        header = m.get("header", {})
    out = {"header": header, "width": m.get("width"), "height": m.get("height"),
           "distortion_model": m.get("distortion_model", "")}
    out.update({k: m.get(k, m.get(k.upper(), [])) for k in ("d", "k", "r", "p")})
    return out


def _rule(tolerances: dict, channel: str, path: str) -> tuple[str, dict]:
    """(matched field name, tolerance) for a dotted path without indices."""
    rules = tolerances.get(channel, {})
    best = ""
    for name in rules:
        if (path == name or path.startswith(name + ".")) and len(name) > len(best):
            best = name
    return (best, rules[best]) if best else (path, FALLBACK)


def _rotation_angle(ra: list, rb: list) -> float:
    """Angle (rad) of R̄_B R̄_A⁻¹ from its complex eigenvalue pair (similarity-invariant).
    Matrices that are not a valid R̄ (NaN or zero on invalid frames) must be equal: 0 or inf."""
    A, B = np.reshape(np.asarray(ra, float), (3, 3)), np.reshape(np.asarray(rb, float), (3, 3))
    with np.errstate(all="ignore"):
        da, db = np.linalg.det(A) if np.all(np.isfinite(A)) else np.nan, \
            np.linalg.det(B) if np.all(np.isfinite(B)) else np.nan
        if not (da > 0 and db > 0):
            return 0.0 if np.array_equal(A, B, equal_nan=True) else np.inf
        M = B @ np.linalg.inv(A)
        ev = np.linalg.eigvals(M / np.cbrt(np.linalg.det(M)))
    return float(np.max(np.abs(np.angle(ev)))) if np.all(np.isfinite(ev)) else np.inf


def _rbar_words(r: list) -> str:
    """What an R̄ field holds, in words, where it is not one to take an angle from."""
    m = np.asarray(r, float)
    if not np.all(np.isfinite(m)):
        return "NaN (no measurement)"
    if not np.any(m):
        return "zeros (an invalid frame)"
    return "an R̄" if np.linalg.det(m.reshape(3, 3)) > 0 else "not a rotation"


_NUM = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


def _text_difference(a: str, b: str, tol: float) -> float:
    """0 when the strings agree outside their numbers and the numbers agree to ``tol`` relative;
    else the largest relative difference of a number (inf for any other change)."""
    if _NUM.sub("#", a) != _NUM.sub("#", b):
        return np.inf
    worst = 0.0
    for x, y in zip(_NUM.findall(a), _NUM.findall(b)):
        fx, fy = float(x), float(y)
        d = abs(fx - fy) / max(abs(fx), abs(fy), 1e-300) if fx != fy else 0.0
        worst = max(worst, d)
    return worst


class _Collector:
    def __init__(self, channel: str, tolerances: dict, times: list[float | None], scales: dict):
        self.channel, self.tolerances, self.times, self.scales = channel, tolerances, times, scales
        self.found: dict[str, FieldDiff] = {}
        self._counted: set[tuple[str, int]] = set()
        self._rules: dict[str, tuple[str, dict]] = {}
        self._numbers = self._numbers_default
        self.uniform = False            # one np.isclose tolerance for everything (rtol/atol)
        self.seen: set[str] = set()     # the dotted paths walked (a tolerance must name one)

    def add(self, name: str, k: int, size: float, tol: float, unit: str, a: Any, b: Any) -> None:
        d = self.found.get(name)
        if d is None:
            d = self.found[name] = FieldDiff(self.channel, name, 0, -1.0, unit, tol, k, self.times[k], a, b)
        if (name, k) not in self._counted:
            self._counted.add((name, k))
            d.messages += 1
        if size > d.largest:
            d.largest, d.frame, d.time, d.a, d.b = size, k, self.times[k], a, b

    def rule(self, bare: str) -> tuple[str, dict]:
        hit = self._rules.get(bare)
        if hit is None:
            hit = self._rules[bare] = _rule(self.tolerances, self.channel, bare)
        return hit

    def walk(self, a: Any, b: Any, bare: str, k: int) -> None:
        """Compare a and b at the dotted field path ``bare`` (list indices are not part of it)."""
        self.seen.add(bare)
        if isinstance(a, dict) and isinstance(b, dict):
            for key in (a.keys() | b.keys()) if a.keys() != b.keys() else a.keys():
                sub = f"{bare}.{key}" if bare else key
                if key not in a or key not in b:
                    self.add(sub, k, np.inf, 0.0, "", "missing" if key not in a else "present",
                             "missing" if key not in b else "present")
                else:
                    self.walk(a[key], b[key], sub, k)
            return
        if _is_number(a) and _is_number(b):
            if a == b:
                return
            name, rule = self.rule(bare)
            if rule["kind"] != "rel_scale" and not self.uniform:
                d = abs(float(a) - float(b))
                if d <= rule["tol"]:
                    return
            self._numbers(np.array([float(a)]), np.array([float(b)]), name, rule, k)
            return
        name, rule = self.rule(bare)
        if rule["kind"] == "rotation" and isinstance(a, list) and isinstance(b, list) and len(a) == len(b) == 9:
            ang = _rotation_angle(a, b)
            if ang > rule["tol"]:
                # no angle between a rotation and an invalid frame's zeros: say which is which
                words = (None, None) if np.isfinite(ang) else (_rbar_words(a), _rbar_words(b))
                self.add(name, k, ang, rule["tol"], rule["unit"], *words)
            return
        if isinstance(a, list) and isinstance(b, list):
            if len(a) != len(b):
                self.add(bare, k, np.inf, 0.0, "", f"length {len(a)}", f"length {len(b)}")
                return
            if a and all(_is_number(v) for v in a) and all(_is_number(v) for v in b):
                if a != b:
                    self._numbers(np.asarray(a, float), np.asarray(b, float), name, rule, k)
                return
            for x, y in zip(a, b):
                self.walk(x, y, bare, k)
            return
        if isinstance(a, str) and isinstance(b, str) and rule["kind"] == "text":
            if a != b:
                d = _text_difference(a, b, rule["tol"])
                if d > rule["tol"]:
                    self.add(name, k, d, rule["tol"], rule["unit"], a, b)
            return
        if type(a) is not type(b) or a != b:
            self.add(bare, k, np.inf, 0.0, "", _fmt(a), _fmt(b))

    def _numbers_default(self, va: np.ndarray, vb: np.ndarray, name: str, rule: dict, k: int) -> None:
        both_nan = np.isnan(va) & np.isnan(vb)
        diff = np.where(both_nan, 0.0, np.abs(va - vb))
        diff = np.where(np.isnan(diff), np.inf, diff)
        if rule["kind"] == "rel_scale":
            diff = diff / max(self.scales.get(name, 0.0), 1e-300)
        if not diff.size or diff.max() <= rule["tol"]:
            return
        i = int(np.argmax(diff))
        a = va[i].item() if va.size > 1 else va[0].item()
        b = vb[i].item() if vb.size > 1 else vb[0].item()
        self.add(name, k, float(diff[i]), rule["tol"], rule["unit"], a, b)


def _stamps(msgs: list[dict]) -> list[int | None]:
    """Each message's stamp (ns): its header's, else (annotations) its first circle's or text's;
    None where it has none."""
    out: list[int | None] = []
    for m in msgs:
        st = m.get("header", {}).get("stamp") if isinstance(m.get("header"), dict) else None
        if st is None and m.get("circles"):
            st = m["circles"][0].get("timestamp")
        if st is None and m.get("texts"):
            st = m["texts"][0].get("timestamp")
        ok = isinstance(st, dict) and "sec" in st
        out.append(int(st["sec"]) * 1_000_000_000 + int(st.get("nanosec", st.get("nsec", 0))) if ok else None)
    return out


def _first_apart(pa: list[dict], pb: list[dict]) -> int:
    """Where two channels of different lengths part: the first message whose stamps differ
    (a frame one of them lacks), else where the shorter ends."""
    sa, sb = _stamps(pa), _stamps(pb)
    for k, (x, y) in enumerate(zip(sa, sb)):
        if x is None or y is None:
            break
        if x != y:
            return k
    return min(len(pa), len(pb))


def _lacking(pa: list[dict], pb: list[dict], what: str = "frame") -> str:
    """Which frames (``what``: or messages, on a channel not written every frame) one output
    has and the other lacks, by stamp, in words ("" when that cannot be told): messages are
    compared in order, so one missing in the middle (a damaged chunk of the input) shifts every
    later pair, and this says where the difference is."""
    sa, sb = _stamps(pa), _stamps(pb)
    if None in sa or None in sb or not sa:
        return ""
    t0 = min(sa + sb)
    words = []
    for name, mine, other in (("B", sa, set(sb)), ("A", sb, set(sa))):
        gone = sorted(t for t in mine if t not in other)
        if gone:
            words.append(f"{name} lacks {len(gone)} {what}(s) stamped {(gone[0] - t0) * 1e-9:.3f}–"
                         f"{(gone[-1] - t0) * 1e-9:.3f} s after the first")
    return "; ".join(words)


def _times(msgs: list[dict]) -> list[float | None]:
    """Each message's stamp in s from the first stamped one (None where it has none)."""
    stamps = _stamps(msgs)
    t0 = next((t for t in stamps if t is not None), None)
    return [None if t is None or t0 is None else (t - t0) * 1e-9 for t in stamps]


def _scales(msgs: list[dict], rules: dict) -> dict[str, float]:
    """max |value| over the file (A) of every rel_scale field."""
    out = {}
    for name, rule in rules.items():
        if rule["kind"] != "rel_scale":
            continue
        vals = [np.max(np.abs(np.asarray(m[name], float))) for m in msgs
                if isinstance(m.get(name), list) and len(m[name])]
        vals = [v for v in vals if np.isfinite(v)]
        out[name] = float(max(vals)) if vals else 0.0
    return out


def diff_outputs(a: Path, b: Path, tolerances: dict | Path | str | None = None, *,
                 rtol: float | None = None, atol: float | None = None) -> DiffResult:
    """Compare the derived channels of outputs ``a`` and ``b`` (module docstring).

    ``tolerances``: a mapping like DEFAULT_TOLERANCES (merged over the defaults) or a YAML file.
    ``rtol``/``atol``: instead, one np.isclose tolerance for every number (``rtol=0, atol=0``:
    bit-for-bit, for determinism checks on one machine). Raises UvsError (exit 2) when a file
    cannot be read or holds no derived channel.
    """
    given: set[tuple[str, str]] = set()
    where = str(tolerances) if isinstance(tolerances, (str, Path)) else "tolerances"
    if rtol is not None or atol is not None:
        tol = {}
        uniform = {"kind": "abs", "tol": 0.0, "unit": ""}
    elif isinstance(tolerances, (str, Path)):
        (tol, given), uniform = _user_tolerances(Path(tolerances)), None
    else:
        tol, uniform = load_tolerances(None), None
        given = merge_tolerances(tol, tolerances or {}, where)
    da, db = read_derived(Path(a)), read_derived(Path(b))
    for d in (da, db):
        if CAMERA_INFO in d:
            d[CAMERA_INFO] = [_camera_info(m) for m in d[CAMERA_INFO]]
    for path, d in ((a, da), (b, db)):
        if not any(t in d for t in DERIVED_TOPICS):
            raise UvsError(f"{path}: no derived /uvs/* channels: not a uvs replay output")
    diffs: list[FieldDiff] = []
    counts: dict[str, tuple[int, int]] = {}
    seen: dict[str, set[str]] = {}      # every field path compared, per channel
    for topic in DERIVED_TOPICS:
        ma, mb = da.get(topic), db.get(topic)
        if ma is None and mb is None:
            continue
        counts[topic] = (len(ma or []), len(mb or []))
        if ma is None or mb is None:
            where = "A" if ma is None else "B"
            diffs.append(FieldDiff(topic, "(channel)", max(len(ma or []), len(mb or [])), np.inf, "", 0.0, 0,
                                   None, "missing" if ma is None else "present", "missing" if mb is None else "present"))
            continue
        pa, pb = [_plain(x) for x in ma], [_plain(x) for x in mb]
        times = _times(pa)
        col = _Collector(topic, tol, times + [None] * max(0, len(pb) - len(pa)), _scales(pa, tol.get(topic, {})))
        if uniform is not None:
            col.tolerances = {}
            col._numbers = _isclose_numbers(col, rtol or 0.0, atol or 0.0)  # type: ignore[method-assign]
            col.uniform = True
        for k, (x, y) in enumerate(zip(pa, pb)):
            col.walk(x, y, "", k)
        seen[topic] = col.seen
        found = sorted(col.found.values(), key=lambda d: d.field)
        if len(pa) != len(pb):
            n = _first_apart(pa, pb)
            lacking = _lacking(pa, pb, "message" if topic in NOT_PER_FRAME else "frame")
            found.insert(0, FieldDiff(topic, "(message count)", abs(len(pa) - len(pb)), np.inf, "", 0.0, n,
                                      times[n] if n < len(times) else None,
                                      f"{len(pa)} messages", f"{len(pb)} messages" + (f" ({lacking})" if lacking else "")))
        diffs += found
    _unmatched(given, seen, where)
    counts_txt = ", ".join(f"{t} {n}" for t, (n, _) in counts.items())
    made = _made_with(Path(a), Path(b))
    if diffs:
        head = f"{a} and {b} differ in {len(diffs)} field(s){_made_differently(made)}:"
        msg = "\n".join([head] + ["  " + d.line() for d in diffs])
    elif uniform is not None:
        msg = f"equal within rtol={rtol or 0:g}, atol={atol or 0:g} ({counts_txt} messages)"
    else:
        msg = f"equal within the tolerances ({counts_txt} messages)"
    if not diffs:
        msg += f"; {NOT_COMPARED}"
        other = _made_differently(made)
        if other:   # equal, but not from the same inputs: say so (a golden check of another config)
            msg += "; " + other.strip(" ()")
    return DiffResult(not diffs, msg, diffs, counts, tol if uniform is None else {"rtol": rtol, "atol": atol},
                      made)


_MADE_WITH = ("config_sha256", "target_sha256", "estimator", "calibration", "desired", "topic", "uvs_version")


def _made_with(a: Path, b: Path) -> dict[str, list[str]]:
    """Where the two outputs were made from other inputs (their /uvs/state metadata: config,
    target, estimator, calibration, desired image, topic, uvs), what of those differs: {key:
    [A's, B's]}. Then a difference says little about the code."""
    try:
        ma, mb = channel_metadata(a, "/uvs/state"), channel_metadata(b, "/uvs/state")
    except Exception:  # noqa: BLE001 - the metadata only adds a hint to a difference found already
        return {}
    return {k: [ma[k], mb[k]] for k in _MADE_WITH if k in ma and k in mb and ma[k] != mb[k]}


def _made_differently(made: dict[str, list[str]]) -> str:
    """_made_with in words: " (made with another estimator: best in A, paper in B; config)" (a
    file's hash is named, not shown)."""
    if not made:
        return ""
    said = [k if k.endswith("_sha256") else f"{k}: {va} in A, {vb} in B" for k, (va, vb) in made.items()]
    said = [w.replace("_sha256", "") for w in said]
    return f" (made with another {'; '.join(said)})"


def _isclose_numbers(col: _Collector, rtol: float, atol: float):
    def numbers(va: np.ndarray, vb: np.ndarray, name: str, rule: dict, k: int) -> None:
        close = np.isclose(va, vb, rtol=rtol, atol=atol, equal_nan=True)
        if close.all():
            return
        i = int(np.argmin(close))
        d = abs(va[i] - vb[i])
        col.add(name, k, float(d) if np.isfinite(d) else np.inf, atol, "", va[i].item(), vb[i].item())
    return numbers
