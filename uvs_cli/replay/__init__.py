"""The replay: every frame of a log through the servo step (SPEC §6–8).

Modules, each with one job: ``step`` (ServoStep: one frame to one command, the public step),
``tracking`` (corners frame to frame, in segments), ``frames`` (the workers' side: decode,
detect or track, measure), ``segments`` (the frames in segments, from the workers to the step
in log order), ``execution`` (the ordered parallel map, the pool, the writer
thread), ``channels`` (a frame's result as /uvs/* messages), ``desired`` (the desired image),
``summary`` (the run's outcome) and ``run`` (``replay(options)``, the loop).

``uvs_cli.replay`` is also callable, as ``uvs_cli.replay(options)``: the package's name is the
API's function name, and whichever of the two Python finds first under that name must work.
"""

from __future__ import annotations

import sys
import types
from typing import Any

__all__ = ["replay", "ReplayOptions", "ReplaySummary", "ServoStep", "FrameResult", "FrameInput"]

_LAZY = {
    "replay": "uvs_cli.replay.run", "ReplayOptions": "uvs_cli.replay.run",
    "ReplaySummary": "uvs_cli.replay.summary", "ServoStep": "uvs_cli.replay.step",
    "FrameResult": "uvs_cli.replay.step", "FrameInput": "uvs_cli.replay.step",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'uvs_cli.replay' has no attribute {name!r}")


class _CallablePackage(types.ModuleType):
    """``uvs_cli.replay(options, on_progress=None)`` runs :func:`uvs_cli.replay.run.replay`."""

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        from uvs_cli.replay.run import replay

        return replay(*args, **kwargs)


sys.modules[__name__].__class__ = _CallablePackage
