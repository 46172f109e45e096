"""Result files (report and compare plots, CSV, summaries, JSON, gains) written as every uvs
output is: to a temporary file beside the target, renamed onto it only when complete, so a
failed or interrupted write leaves nothing half-written; a full disk or an I/O error is one line
naming the file (exit 2), not an internal error. The file gets the mode a plain ``open()`` would
give it (0666 less the umask), not mkstemp's private 0600, which broke CI artefacts and shared
volumes."""

from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from uvs_cli.errors import UvsError, already_exists, io_failed

# the image files uvs reads as images (a config's desired image; a folder of them is no log)
IMAGE_SUFFIXES = frozenset({".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".pnm", ".webp"})


def refuse_existing(*paths: Path | str | None, force: bool = False, folders_exist: bool = True) -> None:
    """Before any work: a result file that exists is kept unless ``force`` (exit 2, one line),
    so that a second run never silently replaces the first one's results. With
    ``folders_exist`` each file's folder must exist too, as replay's OUT's must: uvs makes no
    folder the user did not ask for (a typo in a path would leave a stray folder)."""
    for path in paths:
        if path is None:
            continue
        if not force and (Path(path).exists() or Path(path).is_symlink()):
            raise already_exists(path)
        folder = Path(path).parent
        why = missing_folder(path) if folders_exist else None
        if why:
            raise UvsError(f"{path}: {why}")
        if folder.is_dir():
            _probe(Path(path), folder)


def missing_folder(path: Path | str) -> str | None:
    """Why ``path``'s folder cannot hold it (it does not exist, or is a file), or None."""
    folder = Path(path).parent if str(Path(path).parent) else Path(".")
    if folder.is_dir():
        return None
    if folder.exists():
        return f"{folder} is a file, not a folder"
    return f"output folder {folder} does not exist"


def _probe(path: Path, folder: Path) -> None:
    """A file can be made in ``folder`` (a read-only folder found now, not after the run)."""
    try:
        fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".probe", dir=folder)
    except OSError as exc:
        raise io_failed(path, "cannot write", exc) from None
    os.close(fd)
    os.unlink(name)


def umask() -> int:
    """The process's umask. Read from /proc where it is shown (no change, so no race with other
    threads), else set and restored at once."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    old = os.umask(0o022)
    os.umask(old)
    return old


def open_mode() -> int:
    """The mode a new file gets from ``open()``: 0666 less the umask."""
    return 0o666 & ~umask()


def widen_mode(fd_or_path: int | Path | str) -> None:
    """Give a temporary file from mkstemp (0600) the mode ``open()`` would have given it."""
    if isinstance(fd_or_path, int):
        os.fchmod(fd_or_path, open_mode())
    else:
        os.chmod(fd_or_path, open_mode())


@contextmanager
def replacing(path: Path | str) -> Iterator[Path]:
    """A temporary path beside ``path`` (same suffix, so matplotlib picks the format from it)
    for the block to write; renamed onto ``path`` when the block ends, removed if it raises."""
    path = Path(path)
    tmp: Path | None = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=path.parent)
        try:
            widen_mode(fd)
        finally:
            os.close(fd)
        tmp = Path(name)
        yield tmp
        os.replace(tmp, path)
        tmp = None
    except OSError as exc:
        raise io_failed(path, "cannot write", exc) from None
    finally:
        if tmp is not None:
            tmp.unlink(missing_ok=True)


def write_text(path: Path | str, text: str) -> None:
    with replacing(path) as tmp:
        tmp.write_text(text)


def save_figure(fig, png: Path | str, dpi: int) -> None:
    """A matplotlib figure written through :func:`replacing`, and closed whatever happens."""
    import matplotlib.pyplot as plt  # only callers that drew a figure get here

    try:
        with replacing(png) as tmp:
            fig.savefig(tmp, dpi=dpi)
    finally:
        plt.close(fig)
