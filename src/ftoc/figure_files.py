"""A figure's files: written once, atomically, and skipped when up to date.

* :func:`save` writes a figure as PNG (at :data:`ftoc.envelopes.DPI`), PDF and SVG, with a
  digest of what it was drawn from (:func:`ftoc.plots.figure_digest`) in each file's
  metadata; :func:`up_to_date` tells whether a figure's files carry a digest, and
  :func:`draw_or_reuse` draws a figure only when they do not.
* :func:`png_bytes` is the PNG writer: the rows unfiltered, zlib at :data:`PNG_LEVEL`,
  8-bit RGB when the image is opaque.  The pixels are those matplotlib draws (its
  ``savefig`` raw RGBA output); only the encoding differs from matplotlib's own PNG (PIL),
  which tried five filters on every row: 43 % of the instructions of drawing the four
  figures of ``ftoc plot`` (docs/performance.md, "ftoc plot in under 2 s").
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from ftoc.envelopes import DPI

__all__ = ["PNG_LEVEL", "save", "up_to_date", "draw_or_reuse", "png_bytes"]

#: the zlib level of the PNG files (:func:`png_bytes`)
PNG_LEVEL = 1


def _plt():
    import matplotlib

    if matplotlib.get_backend().lower() not in ("agg", "pdf", "svg", "cairo"):
        with contextlib.suppress(Exception):
            matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


_IMAGE_SUFFIXES = {".png", ".pdf", ".svg", ".eps", ".ps", ".jpg", ".jpeg", ".tif", ".tiff",
                   ".webp"}
#: the metadata entry that carries a figure's digest, per format (:func:`save`)
_DIGEST_KEY = {"png": "Description", "pdf": "Keywords", "svg": "Description"}
_DIGEST_TAG = "ftoc-digest:"


def _files_of(path: str | Path, fmts: Sequence[str]) -> list[Path]:
    path = Path(path)
    base = path.with_suffix("") if path.suffix.lower() in _IMAGE_SUFFIXES else path
    return [base.with_name(base.name + "." + fmt) for fmt in fmts]


def _formats(svg: bool, formats: Sequence[str] | None) -> list[str]:
    return list(formats) if formats is not None else ["png", "pdf"] + (["svg"] if svg else [])


def up_to_date(path: str | Path, digest: str, *, svg: bool = False,
               formats: Sequence[str] | None = None) -> list[Path] | None:
    """The files :func:`save` would write for ``path``, if every one exists and was written
    from ``digest`` (:func:`figure_digest`); None otherwise."""
    files = _files_of(path, _formats(svg, formats))
    tag = (_DIGEST_TAG + digest).encode()
    for f in files:
        try:
            if tag not in f.read_bytes():
                return None
        except OSError:
            return None
    return files


def draw_or_reuse(path: str | Path, digest: str, build: Callable[[], object], *,
                  svg: bool = False, formats: Sequence[str] | None = None,
                  tight: bool = False) -> list[Path]:
    """Skip unchanged work: the files of ``path`` when they are up to date with ``digest``
    (:func:`up_to_date`), else the figure ``build()`` returns, saved with it."""
    files = up_to_date(path, digest, svg=svg, formats=formats)
    if files is not None:
        return files
    return save(build(), path, svg=svg, formats=formats, tight=tight, digest=digest)


def save(fig, path: str | Path, *, svg: bool = False, formats: Sequence[str] | None = None,
         close: bool = True, tight: bool = False, digest: str | None = None) -> list[Path]:
    """Write ``fig`` as ``path`` with the suffixes .png (at :data:`DPI`) and .pdf (+ .svg).

    ``path``'s own suffix, if any, is replaced; files are written atomically.  ``tight``
    crops to the drawn artists (``bbox_inches="tight"``: a legend placed outside the axes
    stays in the file).  ``digest`` (:func:`figure_digest`) goes into each file's metadata,
    so that :func:`up_to_date` can tell an unchanged figure.  Returns the paths written.
    """
    from ftoc._files import atomic_write

    fmts = _formats(svg, formats)
    files = _files_of(path, fmts)
    out = []
    for i, (fmt, p) in enumerate(zip(fmts, files, strict=True)):
        buf = io.BytesIO()
        meta = ({_DIGEST_KEY[fmt]: _DIGEST_TAG + digest}
                if digest is not None and fmt in _DIGEST_KEY else None)
        if fmt != "png" or tight or not _write_png(fig, buf, meta):
            fig.savefig(buf, format=fmt, dpi=DPI, bbox_inches="tight" if tight else None,
                        metadata=meta, **({"pil_kwargs": {"compress_level": PNG_LEVEL}}
                                          if fmt == "png" else {}))
        if i == 0 and len(fmts) > 1:  # the layout is done: the other formats reuse it
            fig.set_layout_engine("none")
        atomic_write(p, buf.getvalue())
        out.append(p)
    if close and fig.canvas.manager is not None:  # a pyplot figure (new_figure)
        _plt().close(fig)
    return out


def _write_png(fig, buf: io.BytesIO, meta: Mapping[str, str] | None) -> bool:
    """Draw ``fig`` at :data:`DPI` (``savefig``'s raw RGBA output: the same pixels as its
    PNG) and write it into ``buf`` as a PNG (:func:`png_bytes`), with matplotlib's
    ``Software`` entry and ``meta``.  False (nothing written) when the pixels do not have
    the figure's size."""
    import matplotlib

    raw = io.BytesIO()
    fig.savefig(raw, format="rgba", dpi=DPI)
    W, H = fig.get_size_inches()
    w, h = round(W * DPI), round(H * DPI)
    data = raw.getbuffer()
    if data.nbytes != w * h * 4:
        return False
    text = {"Software": f"Matplotlib version{matplotlib.__version__}, https://matplotlib.org/",
            **(meta or {})}
    buf.write(png_bytes(np.frombuffer(data, np.uint8).reshape(h, w, 4), text, DPI))
    return True


def png_bytes(rgba, text: Mapping[str, str] | None = None, dpi: float | None = None, *,
              level: int = PNG_LEVEL) -> bytes:
    """A PNG file of the image ``rgba`` (height x width x 4, uint8): 8-bit RGB when every
    pixel is opaque (a figure's), else RGBA; ``text`` as ``tEXt`` entries, ``dpi`` as the
    physical pixel size.

    Every row is stored unfiltered (PNG filter type 0) and compressed by zlib at ``level``:
    a figure is mostly runs of one colour, which deflate finds as well without a filter.
    PIL (matplotlib's PNG writer) tries the five filters on every row and keeps the best:
    more than half of its encoding time, for files 10-20 % larger than these.
    """
    import struct
    import zlib

    a = np.asarray(rgba, dtype=np.uint8)
    if a.ndim != 3 or a.shape[2] != 4:
        raise ValueError(f"expected an RGBA image (height x width x 4), got shape {a.shape}")
    if bool((a[..., 3] == 255).all()):
        a = a[..., :3]
    h, w, c = a.shape
    rows = np.empty((h, w * c + 1), np.uint8)
    rows[:, 0] = 0  # filter type 0 (None) on every row
    rows[:, 1:] = a.reshape(h, w * c)

    def chunk(tag: bytes, body: bytes) -> bytes:
        return (struct.pack(">I", len(body)) + tag + body
                + struct.pack(">I", zlib.crc32(tag + body) & 0xFFFFFFFF))

    out = [b"\x89PNG\r\n\x1a\n",
           chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2 if c == 3 else 6, 0, 0, 0))]
    if dpi is not None:
        ppm = round(dpi / 0.0254)  # pixels per metre
        out.append(chunk(b"pHYs", struct.pack(">IIB", ppm, ppm, 1)))
    for key, value in (text or {}).items():
        out.append(chunk(b"tEXt", key.encode("latin-1") + b"\0" + value.encode("latin-1")))
    out += [chunk(b"IDAT", zlib.compress(rows.data, level)), chunk(b"IEND", b"")]
    return b"".join(out)
