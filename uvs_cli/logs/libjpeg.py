"""JPEG decoding that hears what libjpeg says.

OpenCV's JPEG decoder (libjpeg-turbo) decodes damaged data as far as it can and says so only
on the process's stderr ("Corrupt JPEG data: premature end of data segment"): a line with no
name of a file or a frame in the middle of a replay's output, and an image whose rows after the
damage are garbage or grey, which detection, tracking and the camera estimate would then take
for a picture of the target. ``imdecode_jpeg`` decodes with stderr (file descriptor 2) pointed
at a file of this process's own for the call, and returns what libjpeg wrote there; anything
else written to stderr in that window (another thread's) is written back to it.

What the caller makes of it is ``damage``: a warning that the entropy-coded data is corrupt or
ends early means the image cannot be trusted. One does not: a few extraneous bytes before the
end-of-image marker (EOI_PADDING_MAX), which some USB cameras append to every frame of an intact
image.
"""

from __future__ import annotations

import os
import re
import tempfile
import threading

import cv2
import numpy as np

__all__ = ["imdecode_jpeg", "damage", "EOI_PADDING_MAX"]

EOI_PADDING_MAX = 4   # bytes before the end-of-image marker taken as a camera's padding

_LIBJPEG = re.compile(r"^(Corrupt JPEG data|Premature end of JPEG file|Warning|Invalid |Inconsistent |"
                      r"Application transferred too)")
_PADDING = re.compile(r"^Corrupt JPEG data: (\d+) extraneous bytes before marker 0xd9$")
_LOCK = threading.Lock()          # fd 2 is the process's: one redirection at a time
_SINK: dict[int, int] = {}        # pid -> the file stderr goes to during a decode


def _sink() -> int:
    """This process's capture file (a forked worker makes its own: the parent's offset is shared)."""
    fd = _SINK.get(os.getpid())
    if fd is None:
        f = tempfile.TemporaryFile()
        fd = os.dup(f.fileno())
        f.close()
        _SINK[os.getpid()] = fd
    return fd


def imdecode_jpeg(buf: np.ndarray, flags: int) -> tuple[np.ndarray | None, list[str]]:
    """cv2.imdecode of JPEG data, and the lines libjpeg wrote to stderr meanwhile."""
    with _LOCK:
        try:
            sink = _sink()
            saved = os.dup(2)
        except OSError:             # no stderr at all (closed): nothing to hear, nothing to hide
            return cv2.imdecode(buf, flags), []
        try:
            os.lseek(sink, 0, os.SEEK_SET)
            os.ftruncate(sink, 0)
            os.dup2(sink, 2)
            try:
                img = cv2.imdecode(buf, flags)
            finally:
                os.dup2(saved, 2)
        finally:
            os.close(saved)
        n = os.lseek(sink, 0, os.SEEK_CUR)
        if n == 0:
            return img, []
        os.lseek(sink, 0, os.SEEK_SET)
        text = os.read(sink, n).decode("utf-8", "replace")
    said, other = [], []
    for piece in text.splitlines(keepends=True):
        line = piece.rstrip("\r\n")
        if _LIBJPEG.match(line):
            said.append(line)
        else:
            other.append(piece)
    if other:                       # not libjpeg's: whoever wrote it meant it for the terminal, as it was
        os.write(2, "".join(other).encode())
    return img, said


def damage(said: list[str]) -> str:
    """libjpeg's first warning that the image is damaged, or "" (none, or only a camera's few
    padding bytes before the end-of-image marker, or a harmless warning)."""
    for line in said:
        pad = _PADDING.match(line)
        if pad is not None and int(pad.group(1)) <= EOI_PADDING_MAX:
            continue
        if line.startswith(("Corrupt JPEG data", "Premature end of JPEG file")):
            return line
    return ""
