"""Board-file readers: one ``read`` for Gerber, Excellon and G-code, the kind found from content.

Gerber and Excellon give a ``Layer`` (mm, see ``layer.py``) with its role set (copper_top,
copper_bottom, outline, drill, other); G-code gives a ``program.Program``.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError
from .detect import detect_kind, detect_role
from .layer import KINDS, ROLES, Draws, Holes, Layer, Slots

__all__ = ["read", "detect_kind", "detect_role", "Layer", "Draws", "Holes", "Slots", "KINDS", "ROLES"]

_HEAD_BYTES = 65536


def _head(path: str) -> str:
    from .inputs import check_input_file

    check_input_file(path)  # a regular file: a FIFO or a device is refused before it is opened
    p = Path(path)
    try:
        with p.open("rb") as fh:
            data = fh.read(_HEAD_BYTES)
    except OSError as e:
        raise InputError(f"cannot read file: {e.strerror}", path) from None
    if b"\x00" in data[:4096]:
        raise InputError("not a board file (binary data)", path, 1)
    return data.decode("utf-8", errors="replace")


def read(path: str, kind: str | None = None, gerber_backend: str = "gerbonara", progress=None,
         lenient: bool = False):
    """Read one board file: a Layer (Gerber, Excellon) or a Program (G-code).

    ``kind`` overrides detection ("gerber", "excellon", "gcode"). Raises InputError for a missing,
    unknown or bad file, and for geometry the reader cannot read (a garbled Gerber draw) unless
    ``lenient``: then it is skipped and said in the warnings. ``progress`` (a
    ``progress.Progress``) is told the bytes read (``set``) as the reader goes.
    """
    path = str(path)
    head = _head(path)
    if kind is None:
        kind = detect_kind(path, head)
    elif kind not in KINDS:
        raise InputError(f"unknown kind {kind!r} (choose from {', '.join(KINDS)})", path)
    if kind == "gerber":
        from .gerber import read_gerber

        layer = read_gerber(path, backend=gerber_backend, progress=progress, lenient=lenient)
    elif kind == "excellon":
        from .excellon import read_excellon

        layer = read_excellon(path)
    else:
        from .gcode import read_gcode

        return read_gcode(path, progress=progress)
    layer.role = detect_role(path, kind, head)
    return layer
