"""The simulator's servo step: exactly the per-frame computation of `uvs replay`.

`uvs replay` of a simulated log must reproduce the simulator's /uvs/cmd, /uvs/state and
/uvs/annotations to 1e-9 (tests/sim/test_simulator_replay.py), so nothing here re-implements the
loop: each image goes as serialized message bytes through the replay worker's own
decode-and-detect function, and then through the
pipeline's own sequential step (tracker → measure → Controller → derived channels).

Layering: the sequential step lives in ``uvs_cli.pipeline`` (a layer above sim); it is imported
lazily here, on purpose, because a second copy of it could silently drift from the replay.
"""

from __future__ import annotations

from typing import Any

from uvs_cli.control.controller import ControlOutput
from uvs_cli.logs.reader import RawMessage
from uvs_cli.logs.schemas import schema_record

__all__ = ["ServoLoop", "raw_message"]


def raw_message(writer: Any, topic: str, type_name: str, msg: dict, log_time_ns: int,
                sequence: int = 0) -> RawMessage:
    """The message as it will sit in the log (schema, encoding, serialized bytes)."""
    name, schema_encoding, schema_data = schema_record(type_name, writer.family)
    message_encoding = {"ros2": "cdr", "ros1": "ros1", "json": "json"}[writer.family]
    return RawMessage(topic=topic, schema_name=name, schema_encoding=schema_encoding,
                      schema_data=schema_data, message_encoding=message_encoding,
                      channel_metadata={}, data=writer._encode(type_name, msg),
                      log_time=int(log_time_ns), publish_time=int(log_time_ns),
                      sequence=int(sequence))


class _Capture:
    """Controller proxy keeping the last ControlOutput (the pipeline step returns nothing)."""

    def __init__(self, ctrl: Any) -> None:
        self._ctrl = ctrl
        self.last: ControlOutput | None = None

    def step(self, *args: Any, **kwargs: Any) -> ControlOutput:
        self.last = self._ctrl.step(*args, **kwargs)
        return self.last

    def __getattr__(self, name: str) -> Any:
        return getattr(self._ctrl, name)


def _detected(raw: RawMessage, target: Any) -> Any:
    """What a replay worker makes of one raw image message (its very function, in-process)."""
    from uvs_cli import pipeline

    pipeline._WORKER_TARGET = target  # the worker global its initializer would have set
    return pipeline._safe_decode_detect(raw)


class ServoLoop:
    """The replay's sequential step driven frame by frame by the simulator."""

    def __init__(self, config: Any, target: Any, writer: Any, estimator: str, metadata: dict) -> None:
        self.config, self.target, self.writer = config, target, writer
        self.estimator, self.metadata = estimator, metadata
        self._servo: Any = None
        self._ctrl: _Capture | None = None

    def set_desired(self, raw: RawMessage) -> Any:
        """Desired FrameCorners from the /sim/desired_image message, as replay resolves them."""
        from uvs_cli import pipeline

        det = _detected(raw, self.target)
        if det.gray is None:
            raise RuntimeError(f"desired image cannot be decoded: {det.reason}")
        self._servo = pipeline._Servo(self.config, self.target, det.corners, self.estimator,
                                      self.writer, self.metadata)
        self._ctrl = _Capture(self._servo.ctrl)
        self._servo.ctrl = self._ctrl
        return det.corners

    def step(self, raw: RawMessage) -> tuple[ControlOutput, Any]:
        """One frame: the replay's computation and derived channels; returns (output, worker result)."""
        assert self._servo is not None and self._ctrl is not None, "set_desired first"
        det = _detected(raw, self.target)
        self._servo.frame(int(raw.log_time), det)
        out = self._ctrl.last
        assert out is not None
        return out, det
