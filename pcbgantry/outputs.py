"""Writing output files safely: to a temporary name beside the target, then an atomic rename.

A command computes everything first and writes last, so a failure leaves no half-written file
and, for a new output directory, no directory at all.
"""

from __future__ import annotations

import io
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Iterable

import numpy as np


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_with(path: str | os.PathLike, write) -> None:
    """Call ``write(binary_file)`` on a temporary file beside ``path``, then rename it over
    ``path``; on any error the temporary file is removed and ``path`` is untouched. The file gets
    the usual permissions (0666 less the umask), not mkstemp's 0600."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as fh:
            write(fh)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def write_bytes_atomic(path: str | os.PathLike, data) -> None:
    """``data``: bytes-like, or an object with ``write_to(binary_file)`` (parallel.MemoryFile)."""
    write_with(path, data.write_to if hasattr(data, "write_to") else (lambda fh: fh.write(data)))


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    write_bytes_atomic(path, text.encode("utf-8"))


def json_text(data) -> str:
    return json.dumps(data, indent=2, sort_keys=False, allow_nan=False) + "\n"


def figure_png(fig, tight: bool = True) -> bytes:
    """The figure as PNG (and closed). ``tight`` crops to what is drawn, at the cost of drawing
    twice: figures whose margins are set need not."""
    buf = io.BytesIO()
    # zlib level 1: a fifth of the default's time for files about a third larger
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight" if tight else None,
                pil_kwargs={"compress_level": 1})
    plt = sys.modules.get("matplotlib.pyplot")
    if plt is not None:
        plt.close(fig)  # a pyplot figure stays in pyplot's list until closed; others are not in it
    return buf.getvalue()


def write_all(outdir: str | os.PathLike, files: Iterable[tuple[str, object]]) -> list[Path]:
    """Write every (name, content) into ``outdir``, each atomically; content is text, bytes or a
    function that writes the path itself (atomically). Returns the paths."""
    out = []
    for name, content in files:
        p = Path(outdir) / name
        if callable(content):
            p.parent.mkdir(parents=True, exist_ok=True)
            content(p)
        elif isinstance(content, str):
            write_text_atomic(p, content)
        else:
            write_bytes_atomic(p, content)
        out.append(p)
    return out
