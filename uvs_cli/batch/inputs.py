"""The logs of a batch, from the command line's LOG arguments, and the name of each one's OUT.

A LOG argument is a log (a .mcap file, a ROS 1 .bag, a ROS 2 bag directory), a glob of them
(quoted, so that uvs expands it: ``'corpus/**/*.mcap'``), a list file (``@list.txt``, or any
``*.txt`` / ``*.list`` file: one log or glob a line, ``#`` comments, paths relative to the
current folder), or an fsspec URL (``s3://bucket/x.mcap``, needs fsspec and its backend).
"""

from __future__ import annotations

import glob
import os
from dataclasses import dataclass
from pathlib import Path

from uvs_cli.errors import UvsError

LIST_SUFFIXES = (".txt", ".list")
OUT_SUFFIX = ".uvs.mcap"
_GLOB_CHARS = set("*?[")


@dataclass(frozen=True)
class LogInput:
    source: str  # as the workers open it: an absolute path, or a URL
    shown: str  # as the user gave it (messages, batch.csv)
    name: str  # the OUT file name inside OUT_DIR
    is_url: bool = False


def is_url(arg: str) -> bool:
    return "://" in arg and not arg.startswith("file://")


def _fsspec(url: str):
    try:
        import fsspec
    except ImportError:
        raise UvsError(f"{url}: a LOG URL needs fsspec: pip install 'uvs-cli[cluster]' (and the "
                       "backend of its protocol, e.g. s3fs)") from None
    return fsspec


def _url_logs(arg: str) -> list[str]:
    try:
        fs, path = _fsspec(arg).core.url_to_fs(arg)
    except ImportError as exc:     # the protocol's backend (s3fs, gcsfs, ...) is not installed
        raise UvsError(f"{arg}: {exc}") from None
    except ValueError as exc:      # a protocol fsspec does not know
        raise UvsError(f"{arg}: {exc}") from None
    paths = sorted(fs.glob(path)) if _GLOB_CHARS & set(path) else [path]
    if not paths:
        raise UvsError(f"{arg}: no log matches")
    protocol = arg.split("://", 1)[0]
    return [p if "://" in p else f"{protocol}://{p}" for p in paths]


def _list_file(path: Path) -> list[tuple[int, str]]:
    """(line number, entry) of each log a list file names."""
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise UvsError(f"{path}: cannot read the list of logs ({getattr(exc, 'strerror', None) or exc})") from None
    entries = [(k, ln.strip()) for k, ln in enumerate(lines, start=1)]
    entries = [(k, e) for k, e in entries if e and not e.startswith("#")]
    if not entries:
        raise UvsError(f"{path}: the list of logs is empty")
    return entries


def _is_list_file(arg: str) -> bool:
    return arg.startswith("@") or (Path(arg).suffix.lower() in LIST_SUFFIXES and Path(arg).is_file())


def _check_log(path: Path, shown: str) -> None:
    if not path.exists():
        raise UvsError(f"{shown}: no such file or directory")
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        raise UvsError(f"{shown}: a folder but not a ROS 2 bag (no metadata.yaml); give its logs "
                       f"or a glob such as '{shown.rstrip('/')}/*.mcap'")


def _expand(arg: str, depth: int = 0) -> tuple[list[tuple[str, str]], list[str]]:
    """[(source, shown)] of one argument, and notes for the user."""
    notes: list[str] = []
    if arg.startswith("file://"):
        arg = arg[len("file://"):]
    if _is_list_file(arg):
        if depth > 0:
            raise UvsError(f"{arg}: a list of logs may not name another list")
        path = Path(arg[1:] if arg.startswith("@") else arg)
        out: list[tuple[str, str]] = []
        for lineno, entry in _list_file(path):
            try:
                got, more = _expand(entry, depth + 1)
            except UvsError as exc:      # which line of which list: paths are the current folder's
                raise UvsError(f"{path}: line {lineno}: {exc}") from None
            out += got
            notes += more
        return out, notes
    if is_url(arg):
        return [(u, u) for u in _url_logs(arg)], notes
    if _GLOB_CHARS & set(arg) and not Path(arg).exists():
        matches = sorted(glob.glob(arg, recursive=True))
        kept = [m for m in matches if not m.endswith(OUT_SUFFIX)]
        if len(kept) < len(matches):
            notes.append(f"{arg}: left out {len(matches) - len(kept)} uvs output(s) (*{OUT_SUFFIX})")
        if not kept:
            raise UvsError(f"{arg}: no log matches")
        for m in kept:
            _check_log(Path(m), m)
        return [(str(Path(m).resolve()), m) for m in kept], notes
    _check_log(Path(arg), arg)
    return [(str(Path(arg).resolve()), arg)], notes


def out_stem(source: str) -> str:
    """replay's rule: `<LOG stem>.uvs.mcap`, a ROS 2 bag directory by its own name."""
    base = source.rstrip("/").rsplit("/", 1)[-1]
    if is_url(source) or not Path(source).is_dir():
        base = Path(base).stem if Path(base).suffix else base
    return base


def _unique_names(sources: list[tuple[str, str]]) -> tuple[list[str], list[str]]:
    """OUT names, the same whatever order the logs are given in (a batch's golden files are
    found by these names). Of the logs sharing a stem, an MCAP first (then a ROS 2 bag folder,
    then the others), and of those the first path, gets `<stem>.uvs.mcap`; the others their
    whole file names (approach.bag.uvs.mcap), then a number (approach-2.uvs.mcap)."""
    stems = [out_stem(src) for src, _ in sources]
    groups: dict[str, list[int]] = {}
    for i, stem in enumerate(stems):
        groups.setdefault(stem, []).append(i)
    names = [stem + OUT_SUFFIX for stem in stems]
    taken = {names[g[0]] for g in groups.values()}
    notes: list[str] = []

    def rank(i: int) -> tuple[int, str]:
        src = sources[i][0]
        kind = 0 if src.endswith(".mcap") else 1 if not is_url(src) and Path(src).is_dir() else 2
        return kind, src

    for stem, members in groups.items():
        for i in sorted(members, key=rank)[1:]:
            full = sources[i][0].rstrip("/").rsplit("/", 1)[-1]
            candidates = [full + OUT_SUFFIX] + [f"{stem}-{k}{OUT_SUFFIX}" for k in range(2, len(sources) + 2)]
            name = next(c for c in candidates if c not in taken)
            taken.add(name)
            names[i] = name
            notes.append(f"{sources[i][1]}: its OUT name {stem + OUT_SUFFIX} is another log's: writing {name}")
    return names, notes


def expand_logs(args: list[str]) -> tuple[list[LogInput], list[str]]:
    """Every log the arguments name, once each, in the order given (globs sorted), with its OUT
    name; and notes (outputs left out of a glob, logs named twice, OUT names made unique)."""
    if not args:
        raise UvsError("no LOG given (paths, globs or @list.txt)")
    found: list[tuple[str, str]] = []
    notes: list[str] = []
    for arg in args:
        got, more = _expand(arg)
        found += got
        notes += more
    seen: set[str] = set()
    unique: list[tuple[str, str]] = []
    for src, shown in found:
        key = src if is_url(src) else os.path.realpath(src)
        if key in seen:
            notes.append(f"{shown}: named more than once, replayed once")
            continue
        seen.add(key)
        unique.append((src, shown))
    names, more = _unique_names(unique)
    notes += more
    logs = [LogInput(src, shown, name, is_url(src)) for (src, shown), name in zip(unique, names)]
    return logs, notes
