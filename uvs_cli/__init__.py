"""uvs: the robust adaptive uncalibrated visual servo controller of Hu, MacKunis, Gans and Dixon, replayed offline over image logs.

The Python API (see docs/python-api.md)::

    from uvs_cli import ReplayOptions, load_config, replay

    summary = replay(ReplayOptions(log="run.mcap", config=load_config("config.yaml"), out="run.uvs.mcap"))

and, for a live loop, the step of one frame::

    from uvs_cli import ServoStep

    step = ServoStep(load_config("config.yaml"), desired_image)
    result = step.frame(image, stamp_ns)   # result.v_c, result.omega_c

Safe to call from a script or a notebook: no ``if __name__ == "__main__":`` guard is needed.
The names are imported on first use, so ``import uvs_cli`` (and the ``uvs`` command) stays fast.
``replay`` is the package ``uvs_cli.replay``, which is callable as the function.
"""

from __future__ import annotations

from typing import Any

from uvs_cli.version import __version__

__all__ = ["replay", "ReplayOptions", "ReplaySummary", "ServoStep", "FrameResult", "load_config",
           "Config", "UvsError", "__version__"]

_LAZY = {
    "ReplayOptions": ("uvs_cli.replay.run", "ReplayOptions"),
    "ReplaySummary": ("uvs_cli.replay.summary", "ReplaySummary"),
    "ServoStep": ("uvs_cli.replay.step", "ServoStep"),
    "FrameResult": ("uvs_cli.replay.step", "FrameResult"),
    "load_config": ("uvs_cli.config", "load_config"),
    "Config": ("uvs_cli.config", "Config"),
    "UvsError": ("uvs_cli.errors", "UvsError"),
}


def __getattr__(name: str) -> Any:
    import importlib

    if name == "replay":
        # the package itself, callable as replay(options): importing any of its modules makes
        # Python set this attribute to the package anyway, so it is the package from the start
        value = importlib.import_module("uvs_cli.replay")
    elif name in _LAZY:
        module, attr = _LAZY[name]
        value = getattr(importlib.import_module(module), attr)
    else:
        raise AttributeError(f"module 'uvs_cli' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
