"""Derived message definitions of SPEC §7: the ``uvs_msgs/ServoState`` record and its text.

The ``.msg`` text is embedded (``logs/msgs/ServoState.msg`` ships with the package and is
copied into every output's schema record), so no ROS install is needed to read an output.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources

import numpy as np

from ..status import Status

SERVO_STATE_TYPE = "uvs_msgs/msg/ServoState"
SERVO_STATE_MSG: str = resources.files("uvs_cli.logs").joinpath("msgs/ServoState.msg").read_text()

# fixed lengths of the float64 arrays of ServoState (SPEC §7); vanishing_points is 3 per family
STATE_SIZES: dict[str, int] = {
    "e": 3, "qv": 3, "rbar": 9, "alpha": 4, "points": 8, "phi1": 15, "phi2": 13, "phi3": 5,
}


def _zeros(n: int):
    return field(default_factory=lambda: np.zeros(n))


@dataclass
class ServoState:
    """One frame of the servo loop, field for field the ``uvs_msgs/ServoState`` of SPEC §7.

    ``stamp_ns`` and ``frame_id`` form the header (the image's). Arrays are float64; ``rbar``
    is R̄ (11)–(16) row-major, ``points`` the u, v of O_1..O_4, ``vanishing_points`` 3 per family.
    An invalid frame (``valid`` False) keeps zeros here except ``phi*``, which stay φ̂ unchanged.
    """

    stamp_ns: int
    frame_id: str = ""
    valid: bool = False
    status: str = Status.OK
    e: np.ndarray = _zeros(3)
    q0: float = 0.0
    qv: np.ndarray = _zeros(3)
    rbar: np.ndarray = _zeros(9)
    alpha: np.ndarray = _zeros(4)
    points: np.ndarray = _zeros(8)
    vanishing_points: np.ndarray = _zeros(0)
    phi1: np.ndarray = _zeros(15)
    phi2: np.ndarray = _zeros(13)
    phi3: np.ndarray = _zeros(5)

    def to_ros_dict(self) -> dict:
        """The message as a dict mirroring the ROS 2 field structure (header.stamp.sec, ...).

        Arrays are flattened float64 numpy arrays (rbar (3,3) and points (4,2) are accepted);
        raises ValueError when a fixed-length field has the wrong length.
        """
        d: dict = {
            "header": header_dict(self.stamp_ns, self.frame_id),
            "valid": bool(self.valid),
            "status": str(self.status),
            "q0": float(self.q0),
        }
        for name, size in STATE_SIZES.items():
            arr = np.asarray(getattr(self, name), dtype=np.float64).reshape(-1)
            if arr.size != size:
                raise ValueError(f"ServoState.{name}: length {arr.size}, expected {size}")
            d[name] = arr
        vp = np.asarray(self.vanishing_points, dtype=np.float64).reshape(-1)
        if vp.size % 3:
            raise ValueError(f"ServoState.vanishing_points: length {vp.size} is not 3 per family")
        d["vanishing_points"] = vp
        return d


def header_dict(stamp_ns: int, frame_id: str = "") -> dict:
    """A std_msgs/Header as a ROS 2 shaped dict (sec may be negative only before 1970)."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return {"stamp": {"sec": sec, "nanosec": nanosec}, "frame_id": frame_id}


def stamp_ns_of(header: dict) -> int:
    """Nanoseconds of a header dict (ROS 2 ``nanosec`` or ROS 1 / foxglove ``nsec``)."""
    stamp = header.get("stamp", header)
    nsec = stamp.get("nanosec", stamp.get("nsec", 0))
    return int(stamp.get("sec", 0)) * 1_000_000_000 + int(nsec)
