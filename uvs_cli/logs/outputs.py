"""Where and in which format a log-writing command (replay, simulate) writes its output.

The format follows ``-o``: ``.mcap`` an MCAP file, ``.bag`` a ROS 1 bag, a name without a
suffix (or ending in ``/``) a ROS 2 bag directory with MCAP storage; any other suffix is refused,
since writing MCAP bytes under another name only misleads the next tool. ``--out-format``
chooses explicitly. Bags are written by converting the finished MCAP with rosbags' writers
(logs.convert): the MCAP is written to a work folder beside OUT, so OUT appears only when
complete. An existing OUT is refused unless ``force``.
"""

from __future__ import annotations

import glob
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from ..errors import LogError, UvsError, already_exists, io_failed
from ..files import missing_folder

FORMATS = ("mcap", "rosbag1", "rosbag2")
_SUFFIX = {".mcap": "mcap", ".bag": "rosbag1"}


def output_format(out: str | Path | None, explicit: str | None = None) -> str:
    """The output format: ``explicit`` (mcap, rosbag1, rosbag2), else from OUT's name, else mcap.
    A name that contradicts an explicit format, or has an unknown suffix, is a UvsError."""
    if explicit is not None and explicit not in FORMATS:
        raise UvsError(f"--out-format: unknown format {explicit!r} (mcap, rosbag1 or rosbag2)")
    if out is None:
        return explicit or "mcap"
    text = str(out)
    path = Path(text)
    folder = text.endswith(("/", "\\")) or (not path.suffix and not path.is_file()) or path.is_dir()
    implied = "rosbag2" if folder else _SUFFIX.get(path.suffix.lower())
    if explicit is None:
        if implied is None:
            raise UvsError(f"{out}: unknown output suffix {path.suffix!r}: use .mcap (MCAP), .bag "
                           f"(ROS 1 bag) or a folder name without a suffix (ROS 2 bag)")
        return implied
    if implied is not None and implied != explicit:
        want = {"mcap": "a .mcap name", "rosbag1": "a .bag name",
                "rosbag2": "a folder name without a suffix"}[explicit]
        raise UvsError(f"{out}: --out-format {explicit} needs {want}")
    return explicit


def default_out(log: Path, fmt: str = "mcap") -> Path:
    """``<LOG stem>.uvs.mcap`` beside LOG (``.uvs.bag``, or a ``.uvs`` folder, for bags); a ROS 2
    bag directory gets it beside the directory."""
    log = Path(log)
    stem = log.name if log.is_dir() else log.stem
    name = {"mcap": f"{stem}.uvs.mcap", "rosbag1": f"{stem}.uvs.bag", "rosbag2": f"{stem}.uvs"}[fmt]
    return log.parent / name


def _is_ros2_bag(path: Path) -> bool:
    return path.is_dir() and (path / "metadata.yaml").is_file()


def refuse_existing(out: Path, fmt: str, force: bool) -> None:
    """Before any work: an existing OUT is kept unless ``force``; even then, only a file (mcap,
    rosbag1) or a ROS 2 bag directory (rosbag2) is replaced, never some other folder."""
    out = Path(out)
    if not (out.exists() or out.is_symlink()):
        return
    if not force:
        raise already_exists(out)
    if fmt == "rosbag2":
        if not _is_ros2_bag(out):
            raise UvsError(f"{out}: exists and is not a ROS 2 bag directory; not replacing it")
    elif out.is_dir():
        raise UvsError(f"{out}: OUT is a directory")


def check_family(out: Path, fmt: str, family: str) -> None:
    """A bag holds only ROS messages: a json-family log (foxglove json images) cannot become one,
    and a ROS 1 log's messages have no CDR form for a ROS 2 bag here."""
    if fmt == "rosbag1" and family not in ("ros1", "ros2"):
        raise UvsError(f"{out}: the input's images are {family} messages, which a ROS 1 bag cannot "
                       f"hold; write MCAP (.mcap) instead")
    if fmt == "rosbag2" and family != "ros2":
        raise UvsError(f"{out}: the input's images are {family} messages, which a ROS 2 bag cannot "
                       f"hold; write MCAP (.mcap){' or a ROS 1 bag (.bag)' if family == 'ros1' else ''}")


def stale_partials(out: Path) -> list[Path]:
    """What runs writing ``out`` leave beside it while they write (the MCAP's temporary file,
    a bag's work folder: ``.OUT.*``), found there now: left by a run that was killed (SIGKILL,
    a power cut: no chance to remove them), or being written by another run at this moment."""
    out = Path(out)
    folder = out.parent if str(out.parent) else Path(".")
    try:
        return sorted(p for p in folder.glob(f".{glob.escape(out.name)}.*")
                      if p.name.endswith(".tmp") or p.is_dir())
    except OSError:
        return []


def stale_note(partial: Path, out: Path) -> str:
    """The note on one of stale_partials: what it is and what to do with it."""
    try:
        mb = f", {partial.stat().st_size / 1e6:.1f} MB" if partial.is_file() else ""
    except OSError:
        mb = ""
    return (f"{partial}{mb} is the unfinished output of an earlier run to {out} that was stopped "
            f"before it could clean up (killed?): delete it, unless another uvs is writing {out} now")


@contextmanager
def output_log(out: Path, fmt: str, force: bool = False) -> Iterator[tuple[Path, list[str]]]:
    """(the MCAP path to write, notes). For ``mcap`` that is OUT itself (the writer renames its
    temporary file onto it); for a bag, an MCAP in a work folder beside OUT, converted into OUT
    when the block ends without an exception. Notes say what a bag left out (json channels)."""
    out = Path(out)
    notes: list[str] = [stale_note(p, out) for p in stale_partials(out)]
    if fmt == "mcap":
        yield out, notes
        return
    folder = out.parent if str(out.parent) else Path(".")
    why = missing_folder(out)
    if why:
        raise LogError(f"{out}: {why}")
    try:
        work = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=folder))
    except OSError as exc:
        raise io_failed(out, "cannot write", exc) from None
    try:
        mcap_path = work / "out.mcap"
        yield mcap_path, notes
        from . import convert

        staged = work / out.name
        if fmt == "rosbag1":
            skipped = convert.mcap_to_rosbag1(mcap_path, staged, shown_as=out)
        else:
            skipped = convert.mcap_to_rosbag2(mcap_path, staged, storage="mcap", shown_as=out)
        if skipped:
            notes.append(f"{out}: {skipped} message(s) of non-ROS channels (json, protobuf) left out: "
                         f"a bag holds only ROS messages")
        try:
            if force and _is_ros2_bag(out):
                shutil.rmtree(out)
            staged.replace(out)  # a file onto a file is atomic; a folder needs the old one gone
        except OSError as exc:
            raise io_failed(out, "cannot write", exc) from None
    finally:
        shutil.rmtree(work, ignore_errors=True)
