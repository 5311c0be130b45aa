"""Reading the files a user names (or the files in a directory), and describing them for `info`."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from .board.layer import Layer
from .errors import InputError
from .progress import Progress, null_progress

# Extensions worth trying when a directory is given; the kind is still detected from content.
_BOARD_SUFFIXES = {".gbr", ".gtl", ".gbl", ".gko", ".gm1", ".ger", ".art", ".pho", ".drl", ".xln",
                   ".exc", ".cnc", ".txt", ".nc", ".ngc", ".gcode", ".tap", ".gc"}


def expand_paths(paths: Sequence[str]) -> list[str]:
    """Files as given; a directory stands for the board files in it (sorted by name)."""
    out: list[str] = []
    for p in paths:
        if os.path.isdir(p):
            found = sorted(str(q) for q in Path(p).iterdir()
                           if q.is_file() and q.suffix.lower() in _BOARD_SUFFIXES)
            if not found:
                raise InputError("directory holds no board or G-code files", p)
            out.extend(found)
        else:
            out.append(p)
    return out


def read_inputs(paths: Sequence[str], kind: str | None = None, gerber_backend: str = "gerbonara",
                progress: Progress | None = None) -> list:
    """Read every file: a ``Layer`` for Gerber and Excellon, a ``Program`` for G-code."""
    from .board import read

    progress = progress or null_progress()
    files = expand_paths(paths)
    out = []
    for i, p in enumerate(files):
        progress.stage(f"reading {Path(p).name}"[:22])
        out.append(read(p, kind=kind, gerber_backend=gerber_backend))
    progress.finish()
    return out


def _bounds(b) -> list[float] | None:
    return None if b is None else [float(v) for v in b]


def describe(value) -> dict:
    """The `info --json` object of one input. Its keys are a contract other tools read."""
    if isinstance(value, Layer):
        d = {"path": value.path, "kind": value.kind, "role": value.role, "units": value.units,
             "bounds_mm": _bounds(value.bounds_mm)}
        if value.kind == "gerber":
            d.update(dark_area_mm2=float(value.dark.area), n_draws=int(value.n_draws),
                     n_flashes=int(value.n_flashes), n_regions=int(value.n_regions),
                     backend=value.backend)
        else:
            dia = np.concatenate([value.holes.diameters, value.slots.diameters])
            tools = []
            if len(dia):
                u, counts = np.unique(np.round(dia, 6), return_counts=True)
                tools = [{"diameter_mm": float(a), "count": int(c)} for a, c in zip(u, counts)]
            d.update(n_holes=len(value.holes), tools=tools, n_slots=len(value.slots))
        if value.warnings:
            d["warnings"] = list(value.warnings)
        return d
    # G-code program
    from .board.gcode import RAPID, DWELL

    # a move from where the tool is (before the program gives an axis) has no known length: the
    # lengths are of the other moves, and how many were left out is said
    lengths = value.lengths()
    kind = np.asarray(value.kind)
    known = ~np.isnan(lengths)
    b = value.bounds_mm
    d = {"path": value.path, "kind": "gcode", "role": "toolpath", "units": value.units,
         "bounds_mm": None if b is None else [float(b[0]), float(b[1]), float(b[3]), float(b[4])],
         "bounds_z_mm": None if b is None or math.isnan(b[2]) else [float(b[2]), float(b[5])],
         "n_lines": int(value.n_lines),
         "rapid_length_mm": float(lengths[known & (kind == RAPID)].sum()),
         "feed_length_mm": float(lengths[known & (kind != RAPID) & (kind != DWELL)].sum()),
         "n_moves_unknown_length": int((~known).sum())}
    if value.warnings:
        d["warnings"] = list(value.warnings)
    return d


def format_description(d: dict) -> str:
    """Human-readable form of ``describe``."""
    lines = [f"{d['path']}", f"  kind: {d['kind']}   role: {d['role']}   units: {d['units']}"]
    b = d.get("bounds_mm")
    if b:
        lines.append(f"  bounds: x {b[0]:.3f} .. {b[2]:.3f} mm, y {b[1]:.3f} .. {b[3]:.3f} mm "
                     f"({b[2] - b[0]:.2f} x {b[3] - b[1]:.2f} mm)")
    else:
        lines.append("  bounds: (empty)")
    if d["kind"] == "gerber":
        lines.append(f"  dark area: {d['dark_area_mm2']:.3f} mm^2   draws: {d['n_draws']}   "
                     f"flashes: {d['n_flashes']}   regions: {d['n_regions']}")
    elif d["kind"] == "excellon":
        lines.append(f"  holes: {d['n_holes']}   slots: {d['n_slots']}")
        for t in d["tools"]:
            lines.append(f"    {t['diameter_mm']:.3f} mm x {t['count']}")
    else:
        lines.append(f"  lines: {d['n_lines']}   feed length: {d['feed_length_mm']:.2f} mm   "
                     f"rapid length: {d['rapid_length_mm']:.2f} mm")
        if d.get("n_moves_unknown_length"):
            lines.append(f"  lengths leave out {d['n_moves_unknown_length']} moves from where the tool is "
                         f"(before the program gives their axes)")
    for w in d.get("warnings", []):
        lines.append(f"  warning: {w}")
    return "\n".join(lines)
