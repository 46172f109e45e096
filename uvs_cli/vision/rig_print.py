"""`uvs rig print TARGET -o rig.pdf|rig.png`: the target's ChArUco boards, printable at true scale.

Each board is drawn by OpenCV (cv2.aruco.CharucoBoard.generateImage) at ``dpi`` with a white
margin of 10 mm or one square (detection needs the quiet zone, and ``uvs init`` recognises a board's extent
by it), above a caption with the sizes to check with a ruler after printing and a 100 mm scale bar.

- PDF (needs matplotlib, the ``plot`` extra): one page per board, each page exactly the board,
  its margin and the caption, in millimetres: print at 100 % ("actual size"), never "fit to page".
- PNG: one file per board (``rig.png`` for one board, ``rig-<board>.png`` for several), with the
  resolution stored in the file (pHYs), so image viewers and print dialogs know the true size.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from uvs_cli.errors import UvsError
from uvs_cli.files import replacing
from uvs_cli.vision.target import BoardSpec, Target, cv_board

MM_PER_INCH = 25.4
SCALE_BAR_MM = 100.0
CAPTION_MM = 22.0
MARGIN_MM = 10.0         # white quiet zone around a board (at most one square), so 180 mm boards fit A4


@dataclass(frozen=True)
class PrintedBoard:
    name: str
    path: Path
    width_mm: float          # page (board + margin + caption)
    height_mm: float
    lines: tuple[str, ...]   # what to measure after printing


def measurements(spec: BoardSpec) -> tuple[str, ...]:
    sq, mk = spec.square_length * 1000, spec.marker_length * 1000
    sx, sy = spec.squares
    return (
        f"board {spec.name}: {sx} x {sy} squares, {spec.dictionary} ids "
        f"{spec.first_marker_id}..{spec.first_marker_id + spec.n_markers - 1}",
        f"measure: square side {sq:.1f} mm, marker side {mk:.1f} mm, "
        f"board {sx * sq:.1f} x {sy * sq:.1f} mm, scale bar {SCALE_BAR_MM:.0f} mm",
        "if they differ, print at 100 % or set square_length and marker_length to what you measure",
    )


def _board_image(spec: BoardSpec, dpi: float) -> tuple[np.ndarray, int]:
    px_per_mm = dpi / MM_PER_INCH
    sq_px = spec.square_length * 1000 * px_per_mm
    if sq_px < 20:
        raise UvsError(f"board {spec.name}: {spec.square_length * 1000:g} mm squares are only "
                       f"{sq_px:.0f} px at {dpi:g} dpi: use a higher --dpi")
    margin = int(round(min(sq_px, MARGIN_MM * px_per_mm)))
    w = int(round(spec.squares[0] * sq_px)) + 2 * margin
    h = int(round(spec.squares[1] * sq_px)) + 2 * margin
    img = cv_board(spec).generateImage((w, h), marginSize=margin, borderBits=1)
    return img, margin


def _caption(width: int, dpi: float, lines: tuple[str, ...]) -> np.ndarray:
    px_per_mm = dpi / MM_PER_INCH
    h = int(round(CAPTION_MM * px_per_mm))
    cap = np.full((h, width), 255, np.uint8)
    scale = 0.9 * dpi / 300
    y = int(4 * px_per_mm)
    for line in lines:
        cv2.putText(cap, line, (int(4 * px_per_mm), y), cv2.FONT_HERSHEY_SIMPLEX, scale, 0,
                    max(1, int(round(2 * dpi / 300))), cv2.LINE_AA)
        y += int(4.5 * px_per_mm)
    bar = int(round(SCALE_BAR_MM * px_per_mm))
    x0 = int(4 * px_per_mm)
    cv2.rectangle(cap, (x0, y - int(1.5 * px_per_mm)), (min(x0 + bar, width - 1), y), 0, -1)
    return cap


def _png_with_dpi(img: np.ndarray, dpi: float) -> bytes:
    ok, buf = cv2.imencode(".png", img)
    if not ok:  # pragma: no cover - OpenCV always encodes a uint8 image
        raise RuntimeError("PNG encoding failed")
    data = buf.tobytes()
    ppm = int(round(dpi / 0.0254))
    body = b"pHYs" + struct.pack(">IIB", ppm, ppm, 1)
    chunk = struct.pack(">I", 9) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)
    end_ihdr = 8 + 4 + 4 + 13 + 4
    return data[:end_ihdr] + chunk + data[end_ihdr:]


MAX_DPI = 4800.0


def print_rig(target: Target, out: Path, dpi: float = 300.0) -> list[PrintedBoard]:
    """Write ``out`` (.pdf or .png); see the module docstring."""
    if not isinstance(target, Target):
        raise UvsError(f"{target.path}: a kind: {target.kind} target has no boards to print")
    if not (dpi > 0 and np.isfinite(dpi)):
        raise UvsError(f"--dpi: must be > 0, got {dpi:g}")
    if dpi > MAX_DPI:   # a page's pixels grow with its square: 1e6 dpi asked OpenCV for 62 TB
        raise UvsError(f"--dpi: at most {MAX_DPI:g} (a printer's finest is 2400 or so), got {dpi:g}")
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in (".pdf", ".png"):
        raise UvsError(f"{out}: the output must end in .pdf or .png")
    pages = []
    for spec in target.boards:
        img, _ = _board_image(spec, dpi)
        lines = measurements(spec)
        page = np.vstack([img, _caption(img.shape[1], dpi, lines)])
        pages.append((spec, page, lines))
    if suffix == ".png":
        return _write_pngs(pages, out, dpi)
    return _write_pdf(pages, out, dpi)


def output_paths(target: Target, out: Path) -> list[Path]:
    """The files print_rig writes for ``out``: the PDF, or one PNG per board."""
    out = Path(out)
    if out.suffix.lower() != ".png":
        return [out]
    boards = list(getattr(target, "boards", ()) or ())
    return [_png_path(out, spec, len(boards)) for spec in boards] or [out]


def _png_path(out: Path, spec, n_boards: int) -> Path:
    return out if n_boards == 1 else out.with_name(f"{out.stem}-{spec.name}{out.suffix}")


def _write_pngs(pages, out: Path, dpi: float) -> list[PrintedBoard]:
    done = []
    for spec, page, lines in pages:
        path = _png_path(out, spec, len(pages))
        with replacing(path) as tmp:
            Path(tmp).write_bytes(_png_with_dpi(page, dpi))
        done.append(PrintedBoard(spec.name, path, page.shape[1] / dpi * MM_PER_INCH,
                                 page.shape[0] / dpi * MM_PER_INCH, lines))
    return done


def _write_pdf(pages, out: Path, dpi: float) -> list[PrintedBoard]:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.backends.backend_pdf import PdfPages
    except ImportError as ex:
        raise UvsError(f"{out}: a PDF needs matplotlib: pip install 'uvs-cli[plot]' (or '.[plot]' "
                       f"in a clone of the repository), or write a .png ({ex})") from None
    done = []
    with replacing(out) as tmp:
        with PdfPages(str(tmp)) as pdf:
            for spec, page, lines in pages:
                h, w = page.shape
                fig = plt.figure(figsize=(w / dpi, h / dpi), dpi=dpi)
                ax = fig.add_axes((0, 0, 1, 1))
                ax.imshow(page, cmap="gray", vmin=0, vmax=255, interpolation="nearest",
                          extent=(0, w, h, 0))
                ax.set_axis_off()
                pdf.savefig(fig, dpi=dpi)
                plt.close(fig)
                done.append(PrintedBoard(spec.name, out, w / dpi * MM_PER_INCH, h / dpi * MM_PER_INCH, lines))
    return done
