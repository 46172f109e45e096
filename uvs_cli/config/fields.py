"""Reading one value of a YAML mapping as the type it must be, or one line naming the file, the
dotted key and the problem (``Ctx.err``): ``config.yaml: bounds.a11: lower bound must be > 0``."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from uvs_cli.errors import ConfigError, closest_key, shown


class Ctx:
    def __init__(self, path: Path):
        self.path = path
        self.file = str(path)

    def err(self, key: str, problem: str) -> ConfigError:
        return ConfigError(f"{self.file}: {key}: {problem}" if key else f"{self.file}: {problem}")


class Within(Ctx):
    """A section nested in another file's own structure (a compare study's controller):
    its keys are reported under ``prefix``."""

    def __init__(self, where: str, prefix: str) -> None:
        super().__init__(Path(where))
        self.prefix = prefix

    def err(self, key: str, problem: str) -> ConfigError:
        return super().err(f"{self.prefix}.{key}" if key else self.prefix, problem)


def type_name(value: Any) -> str:
    return "null" if value is None else type(value).__name__


def number(ctx: Ctx, key: str, value: Any) -> float:
    if isinstance(value, bool) or value is None:
        raise ctx.err(key, f"must be a number, got {type_name(value)}")
    if isinstance(value, (int, float)):
        out = float(value)
    elif isinstance(value, str):
        # PyYAML reads 1e-13 (no dot) as a string (YAML 1.1); accept it as the number meant.
        try:
            out = float(value)
        except ValueError:
            raise ctx.err(key, f"must be a number, got {value!r}") from None
    else:
        raise ctx.err(key, f"must be a number, got {type_name(value)}")
    if not math.isfinite(out):
        raise ctx.err(key, f"must be finite, got {value!r}")
    return out


def positive(ctx: Ctx, key: str, value: Any) -> float:
    out = number(ctx, key, value)
    if not out > 0:
        raise ctx.err(key, f"must be > 0, got {out:g}")
    return out


def nonneg(ctx: Ctx, key: str, value: Any) -> float:
    out = number(ctx, key, value)
    if out < 0:
        raise ctx.err(key, f"must be >= 0, got {out:g}")
    return out


def integer(ctx: Ctx, key: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise ctx.err(key, f"must be an integer, got {value!r}")
    return value


def string(ctx: Ctx, key: str, value: Any) -> str:
    if not isinstance(value, str) or not value:
        raise ctx.err(key, f"must be a non-empty string, got {type_name(value)}")
    return value


def mapping(ctx: Ctx, key: str, value: Any, allowed: tuple[str, ...]) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ctx.err(key, f"must be a mapping, got {type_name(value)}")
    bad = [shown(k) for k in value if k not in allowed]
    if bad:
        near = closest_key(bad[0], allowed)
        raise ctx.err(
            key,
            f"unknown key{'s' if len(bad) > 1 else ''} {', '.join(bad)} "
            f"({f'did you mean {near}? ' if near else ''}allowed: {', '.join(allowed)})",
        )
    return value


def optional(m: dict[str, Any], name: str) -> Any:
    """An optional sub-mapping: absent or null means all its defaults."""
    v = m.get(name)
    return {} if v is None else v


def subkey(key: str, name: str) -> str:
    return f"{key}.{name}" if key else name


def vector(ctx: Ctx, key: str, value: Any, n: int) -> np.ndarray:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise ctx.err(key, f"must be a list of {n} numbers, got {type_name(value)}"
                      + (f" of length {len(value)}" if isinstance(value, (list, tuple)) else ""))
    return np.array([number(ctx, f"{key}[{i}]", v) for i, v in enumerate(value)])


def require(ctx: Ctx, key: str, mapping: dict[str, Any], name: str) -> Any:
    if name not in mapping or mapping[name] is None:
        raise ctx.err(subkey(key, name), "missing")
    return mapping[name]
