"""Errors that mean "bad input": the CLI turns each into exit code 2 and its one-line message.

Every message names the file (and, where there is one, the key) and says what is wrong,
in the form ``config.yaml: bounds.a11: lower bound must be > 0``.
"""

from __future__ import annotations


class UvsError(Exception):
    """Bad usage or bad input. ``str(err)`` is the whole one-line message shown to the user."""


class ConfigError(UvsError):
    """A configuration file is missing, malformed or inconsistent."""


class TargetError(UvsError):
    """A target file is missing, malformed or describes impossible geometry."""


class LogError(UvsError):
    """A log cannot be opened or read, or holds no usable image topic."""


def shown(key: object) -> str:
    """A key as a message shows it: as written, or quoted when it is empty or holds whitespace or
    control characters, so that the message stays one readable line."""
    s = str(key)
    return s if s and s.isprintable() and not any(c.isspace() for c in s) else repr(s)
