"""The simulator's servo step: exactly the per-frame computation of `uvs replay`.

`uvs replay --no-track` of a simulated log must reproduce the simulator's /uvs/cmd, /uvs/state
and /uvs/annotations to 1e-9 (tests/sim/test_simulator_replay.py), so nothing here re-implements
the loop: each image goes as serialized message bytes through the replay worker's own
decode-and-detect function (replay.frames), then through the replay's ServoStep (tracking →
measure → Controller) and its derived channels (replay.channels).
"""

from __future__ import annotations

from typing import Any

from uvs_cli.logs.reader import RawMessage
from uvs_cli.logs.schemas import schema_record
from uvs_cli.replay.channels import write_frame
from uvs_cli.replay.frames import decode_detect
from uvs_cli.replay.step import FrameInput, FrameResult, Goal, ServoStep

__all__ = ["ServoLoop", "raw_message"]


def raw_message(writer: Any, topic: str, type_name: str, msg: dict, log_time_ns: int,
                sequence: int = 0) -> RawMessage:
    """The message as it will sit in the log (schema, encoding, serialized bytes)."""
    name, schema_encoding, schema_data = schema_record(type_name, writer.family)
    message_encoding = {"ros2": "cdr", "ros1": "ros1", "json": "json"}[writer.family]
    return RawMessage(topic=topic, schema_name=name, schema_encoding=schema_encoding,
                      schema_data=schema_data, message_encoding=message_encoding,
                      channel_metadata={}, data=writer.encode(type_name, msg),
                      log_time=int(log_time_ns), publish_time=int(log_time_ns),
                      sequence=int(sequence))


class ServoLoop:
    """The replay's step driven frame by frame by the simulator, detecting every frame (as
    ``uvs replay --no-track``), writing the derived channels of each."""

    def __init__(self, config: Any, target: Any, writer: Any, estimator: str, metadata: dict) -> None:
        self.config, self.target, self.writer = config, target, writer
        self.estimator, self.metadata = estimator, metadata
        self._step: ServoStep | None = None

    def set_desired(self, raw: RawMessage) -> Any:
        """Desired FrameCorners from the /sim/desired_image message, as replay resolves them."""
        det = decode_detect(self.target, raw)
        if det.gray is None:
            raise RuntimeError(f"desired image cannot be decoded: {det.reason}")
        goal = Goal(self.target, det.gray, det.corners)
        self._step = ServoStep.for_goal(self.config, goal, self.estimator, track=False,
                                        label=self.metadata.get("estimator", self.estimator))
        return det.corners

    def step(self, raw: RawMessage) -> tuple[FrameResult, FrameInput]:
        """One frame: the replay's computation and derived channels; returns (result, input)."""
        assert self._step is not None, "set_desired first"
        inp = decode_detect(self.target, raw)
        result = self._step.step(inp)
        write_frame(self.writer, result, int(raw.log_time), self.metadata)
        return result, inp
