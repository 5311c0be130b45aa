"""What a number read from a board file or G-code may be: finite and within what any board needs.

Every reader checks the numbers it reads here, where it reads them, so a hostile or garbled value
(NaN, an overflow to infinity, a size of a kilometre or a count of a hundred million) is an
InputError naming the file and line, never an exception or an allocation deep in the geometry.
"""

from __future__ import annotations

import math

from ..errors import InputError

# No board is 100 m across: a coordinate (or an offset, a step, an arc centre) beyond this is a
# format error (wrong format digits, garbage) and would make geometry sizes meaningless.
MAX_COORD_MM = 1.0e5
# An arc's centre may lie far beyond the board (a nearly straight arc of a huge radius), not this
# far: products of such coordinates stay far from overflowing
MAX_ARC_CENTRE_MM = 1.0e12
# An aperture, tool or macro primitive size above 10 m is no pen, drill or pad.
MAX_SIZE_MM = 1.0e4
# A size that must be positive (a tool diameter) and a non-zero size below 1 nm: rounding garbage.
MIN_SIZE_MM = 1.0e-6
# Vertices of one regular polygon (aperture or macro primitive)
MAX_VERTICES = 10_000
# Copies one step-and-repeat block makes (X count times Y count), and the objects it makes in all
MAX_REPEAT_COPIES = 10_000
MAX_REPEATED_OBJECTS = 500_000
# Rings of one moire macro primitive
MAX_MOIRE_RINGS = 100
# Characters of one G-code or Excellon line (LinuxCNC reads 255): a longer one is garbage or a
# file without line breaks, refused at its line before it is split into words
MAX_LINE_CHARS = 100_000
# Vertices of one region contour (G36/G37, after flattening arcs): printing fills a pad by eroding
# its outline, which costs more than linear time in the vertices of a dense outline (1e5: ~25 s)
MAX_REGION_VERTICES = 300_000


def coord(v: float, what: str, path: str | None, line: int | None, limit: float = MAX_COORD_MM) -> float:
    """``v`` (mm) if it is a finite coordinate within ``limit``, else InputError(path, line)."""
    if not -limit <= v <= limit:  # NaN fails too
        raise InputError(f"{what} {v:.6g} mm is beyond any board (limit {limit:.0e} mm); "
                         "check the format digits and units", path, line)
    return v


def size(v: float, what: str, path: str | None, line: int | None, positive: bool = False) -> float:
    """``v`` (mm) if it is 0 (unless ``positive``) or within [MIN_SIZE_MM, MAX_SIZE_MM], else
    InputError(path, line)."""
    if v == 0 and not positive:
        return v
    if not MIN_SIZE_MM <= v <= MAX_SIZE_MM:
        raise InputError(f"{what} {v:.6g} mm is not {'' if positive else '0 or '}between "
                         f"{MIN_SIZE_MM:g} mm and {MAX_SIZE_MM:g} mm", path, line)
    return v


def count(n: float, what: str, limit: int, path: str | None, line: int | None) -> int:
    """``n`` as an int if it is a whole number in 0..limit, else InputError(path, line)."""
    if not (0 <= n <= limit and float(n).is_integer()):
        raise InputError(f"{what}: {n:.6g} (must be a whole number from 0 to {limit:,})", path, line)
    return int(n)


def finite(v: float, what: str, path: str | None, line: int | None) -> float:
    """``v`` if it is a finite number, else InputError(path, line)."""
    if not math.isfinite(v):
        raise InputError(f"{what} {v}: not a finite number", path, line)
    return v


def bounded_lines(fh, path: str | None, what: str = "line"):
    """The lines of text stream ``fh``, each read with at most MAX_LINE_CHARS characters: a
    longer line is an InputError at its line, and is never held whole in memory."""
    n = 0
    read = fh.readline
    while True:
        s = read(MAX_LINE_CHARS + 1)
        if not s:
            return
        n += 1
        if len(s) > MAX_LINE_CHARS and s[-1] != "\n":
            raise InputError(f"{what} longer than {MAX_LINE_CHARS:,} characters (no line breaks?)", path, n)
        yield s
