"""Errors that mean "bad input": the CLI turns each into exit code 2 and its one-line message.

Every message names the file (and, where there is one, the key) and says what is wrong,
in the form ``config.yaml: bounds.a11: lower bound must be > 0``. And WorkerDied, which is not
bad input (exit 3), but which the CLI also shows as its one line, without a traceback.
"""

from __future__ import annotations

import difflib
import signal


class UvsError(Exception):
    """Bad usage or bad input. ``str(err)`` is the whole one-line message shown to the user;
    ``cli_message``, where set, is the command line's wording of it (its options, not the
    Python API's arguments)."""

    def __init__(self, message: str = "", cli_message: str | None = None) -> None:
        super().__init__(message)
        self.cli_message = cli_message


def opencv_reason(ex: BaseException) -> str:
    """An OpenCV error in the words a frame's status gives: "OpenCV: " and the last line of
    what OpenCV said (its message ends a multi-line dump of the call site)."""
    return f"OpenCV: {str(ex).strip().splitlines()[-1]}"


def interrupt_in(exc: BaseException) -> KeyboardInterrupt | None:
    """The Ctrl-C or SIGTERM (a KeyboardInterrupt) ``exc`` was raised from, or None: Python
    wraps one that lands while a class is being built (a dataclass's ``__set_name__``, during an
    import) in a RuntimeError, which would otherwise read as an internal error."""
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return e
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return None


def add_note(exc: BaseException, note: str) -> None:
    """BaseException.add_note (Python 3.11), also on 3.10: the note in ``exc.__notes__``, where
    the command line's one line reads it (commands.shell.errors)."""
    notes = getattr(exc, "__notes__", None)
    if notes is None:
        notes = []
        exc.__notes__ = notes  # type: ignore[attr-defined]
    notes.append(note)


def apart(a: float, b: float, digits: int = 6) -> tuple[str, str]:
    """``a`` and ``b`` in as few significant digits (``digits`` at least) as tell them apart:
    a gain that misses its (31) bound by 1e-7 must not read as equal to it."""
    for n in range(digits, 18):
        x, y = f"{a:.{n}g}", f"{b:.{n}g}"
        if x != y or a == b:
            return x, y
    return repr(a), repr(b)


def already_exists(path: object) -> UvsError:
    """The error for a result file that exists and may not be replaced: how to replace it in
    the Python API (force=True), and on the command line (--force)."""
    return UvsError(f"{path}: already exists (pass force=True to replace it)",
                    cli_message=f"{path}: already exists (use --force to replace it)")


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


def closest_key(bad: object, allowed) -> str | None:
    """The allowed key a misspelt ``bad`` most likely means, or None: among those difflib finds
    alike (ratio ≥ 0.6), the fewest typing edits away, then the one of the same length (a key
    mistyped, k1l for k11, is more often a letter changed than one dropped)."""
    word = str(bad)
    near = difflib.get_close_matches(word, [str(a) for a in allowed], n=5, cutoff=0.6)
    if not near:
        return None
    return min(near, key=lambda a: (_edits(word, a), len(a) != len(word), near.index(a)))


def _edits(a: str, b: str) -> int:
    """Levenshtein distance (insertions, deletions, substitutions)."""
    row = list(range(len(b) + 1))
    for i, ca in enumerate(a, 1):
        prev, row[0] = row[0], i
        for j, cb in enumerate(b, 1):
            prev, row[j] = row[j], min(row[j] + 1, row[j - 1] + 1, prev + (ca != cb))
    return row[-1]


def unknown_key(keys, allowed, what: str = "") -> str:
    """The problem of an unknown key, in words: "unknown key (kind: dots; did you mean
    vanishing_families? allowed: ...)" for the one first_key names; ``what`` qualifies it."""
    names = [str(a) for a in sorted(allowed, key=str)]
    near = closest_key(sorted(keys, key=str)[0], names)
    head = f"{what}; " if what else ""
    mean = f"did you mean {near}? " if near else ""
    return f"unknown key ({head}{mean}allowed: {', '.join(names)})"


def first_key(keys) -> str:
    """The first of ``keys`` in sorted order, as a message shows it: the one an unknown-keys
    error names. Sorted as text, since YAML keys may mix types (1, true, "a")."""
    return shown(sorted(keys, key=str)[0])


def io_failed(path: object, doing: str, exc: BaseException) -> LogError:
    """The one line for a file that could not be read or written (a full disk, a file-size
    limit, an I/O error, sqlite's own errors for a ROS 2 bag): the user's to fix, exit 2."""
    return LogError(f"{path}: {doing} ({getattr(exc, 'strerror', None) or exc})")


class WorkerDied(RuntimeError):
    """A pool worker ended abruptly, BrokenProcessPool: killed (the out-of-memory killer, a
    kill -9) or crashed in native code. The message says how, from the workers' exit codes."""

    def __init__(self, exit_codes: list[int | None]) -> None:
        signals = [-c for c in exit_codes if c is not None and c < 0 and -c != signal.SIGTERM]
        how = f"was killed by {signal.Signals(signals[0]).name}" if signals else "ended abruptly"
        if signals and signals[0] == signal.SIGKILL:
            how += " (as the out-of-memory killer does: fewer --jobs need less memory)"
        super().__init__(f"a worker process {how}; nothing was written")
