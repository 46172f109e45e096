"""uvs: the robust adaptive uncalibrated visual servo controller of Hu, MacKunis, Gans and Dixon, replayed offline over image logs.

The Python API (see docs/python-api.md)::

    from uvs_cli import ReplayOptions, load_config, replay

    summary = replay(ReplayOptions(log="run.mcap", config=load_config("config.yaml"), out="run.uvs.mcap"))

Safe to call from a script or a notebook: no ``if __name__ == "__main__":`` guard is needed.
The names are imported on first use, so ``import uvs_cli`` (and the ``uvs`` command) stays fast.
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"

__all__ = ["replay", "ReplayOptions", "ReplaySummary", "load_config", "Config", "UvsError", "__version__"]

_LAZY = {
    "replay": ("uvs_cli.pipeline", "replay"),
    "ReplayOptions": ("uvs_cli.pipeline", "ReplayOptions"),
    "ReplaySummary": ("uvs_cli.pipeline", "ReplaySummary"),
    "load_config": ("uvs_cli.config", "load_config"),
    "Config": ("uvs_cli.config", "Config"),
    "UvsError": ("uvs_cli.errors", "UvsError"),
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        module, attr = _LAZY[name]
        value = getattr(importlib.import_module(module), attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'uvs_cli' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
