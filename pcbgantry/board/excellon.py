"""Excellon (NC drill) reader: drill hits and routed slots, in mm, as a ``Layer``.

Covers what EDA tools write: KiCad, EAGLE, Allegro, Fritzing, gEDA, pcb-rnd, DipTrace, Altium-style
headers. The number format comes from the header; where the file does not say, the defaults are
the ones gerbonara and KiCad use:

- units: METRIC/INCH (or M71/M72); Allegro writes neither but gives tool sizes in MILS or MM in
  ``;Txx Holesize`` comments, which then set the units; with no hint at all, inch (Excellon's own
  default), with a warning.
- digits: ``METRIC,000.000`` / ``;FILE_FORMAT=3:3`` / KiCad's ``;FORMAT={3:3/...}`` / Siemens'
  ``; Format : 3.3 / ...``; otherwise 3:3 for metric and 2:4 for inch (Allegro's default is 2:4
  inch too, as its Gerbers confirm).
- zeros: ``LZ`` keeps leading zeros (trailing ones are suppressed: digits read from the left),
  ``TZ`` keeps trailing zeros (digits read from the right). Unset: TZ, as gerbonara assumes.
  A number with a decimal point is read as it is.

Routed slots: ``X..Y..G85X..Y..`` and route mode (G00 to a point, M15 plunge, G01/G02/G03 cut,
M16/M17 lift, G05 back to drilling); arcs are flattened to chords of at most 1 um sagitta, since a
Slot is straight. ``Rnn X.. Y..`` repeats the last hit nn times with the given step.

A file must end with M30 (or M00); one that does not is taken as truncated and refused.
"""

from __future__ import annotations

import math
import re

import numpy as np

from ..errors import InputError
from . import limits
from .layer import Holes, Layer, Slots

MM_PER_INCH = 25.4
ARC_SAGITTA_MM = 1e-3

_N = r"[+-]?(?:\d+\.?\d*|\.\d+)"
_XY = re.compile(rf"(?:X({_N}))?(?:Y({_N}))?")
_G85 = re.compile(rf"(?:X({_N}))?(?:Y({_N}))?G85(?:X({_N}))?(?:Y({_N}))?")
_ROUTE = re.compile(rf"G0?([0-3])(?:X({_N}))?(?:Y({_N}))?(?:A({_N}))?(?:I({_N}))?(?:J({_N}))?")
_REPEAT = re.compile(rf"R(\d+)(?:X({_N}))?(?:Y({_N}))?")
_TOOL = re.compile(r"T(\d+)((?:[A-Z][+-]?[\d.]+)*)")
_TOOL_PARAM = re.compile(r"([A-Z])([+-]?[\d.]+)")
_UNITS = re.compile(r"(METRIC|INCH|M71|M72)(?:,(LZ|TZ))?(?:,(0*)\.(0*))?(?:,(LZ|TZ))?")
_FILE_FORMAT = re.compile(r";\s*FILE_FORMAT\s*=\s*(\d+):(\d+)")
_KICAD_FORMAT = re.compile(r";\s*FORMAT\s*=\s*\{([-\d]+):([-\d]+)\s*/\s*(\w+)\s*/\s*(\w+)\s*/\s*([^}]*)\}", re.I)
_SIEMENS_FORMAT = re.compile(r";\s*Format\s*:\s*(\d+)\.(\d+)\s*/\s*(\w+)\s*/\s*(Inch|MM)\s*/\s*(Leading|Trailing)", re.I)
_ALLEGRO_TOOL = re.compile(r";\s*T(\d+)\s+Holesize\s+(\d+)\.\s*=\s*([\d.]+).*?\b(MILS|MM|INCH)\b", re.I)
_HEADER_NOOP = re.compile(
    r"(FMAT,?\d*|VER,?\d*|ICI,?(ON|OFF)|DETECT,?(ON|OFF)|ATC,?(ON|OFF)|OM48|R,T|M06|G40|BLKD,?\d*|SBK,?\d*|TCST,?(ON|OFF)|AFS|M47.*|G93X0*\.?0*Y0*\.?0*)"
)


def _err(msg: str, path: str, line: int) -> InputError:
    return InputError(msg, path, line)


class _Reader:
    def __init__(self, path: str):
        self.path = path
        self.units: str | None = None
        self.int_digits: int | None = None
        self.frac_digits: int | None = None
        self.zeros = "TZ"  # which zeros are kept
        self.absolute = True
        self.tools: dict[int, float] = {}  # tool number -> diameter mm
        self.tool: int | None = None
        self.in_header = False
        self.header_seen = False
        self.route = False  # route mode (after G00)
        self.route_motion = 0  # 0 G00, 1 G01, 2 G02, 3 G03
        self.plunged = False  # M15 ... M16/M17
        self.pos = (0.0, 0.0)
        self.hits: list[tuple[float, float, float, int]] = []
        self.slots: list[tuple[float, float, float, float, float, int]] = []
        self.warnings: list[str] = []
        self.ended = False
        self.lineno = 0
        self.pending_g = None  # a bare G00/G01 whose coordinates follow on the next line

    def err(self, msg: str) -> InputError:
        return _err(msg, self.path, self.lineno)

    def warn(self, msg: str) -> None:
        self.warnings.append(f"{self.path}:{self.lineno}: {msg}")

    # --- numbers ------------------------------------------------------------------------------

    @property
    def scale(self) -> float:
        return MM_PER_INCH if self.units == "inch" else 1.0

    def value(self, text: str) -> float:
        """A coordinate in file units, from the digits and the number format."""
        if "." in text:
            return float(text)
        neg = text[:1] == "-"
        digits = text.lstrip("+-")
        if not digits:
            raise self.err(f"malformed number {text!r}")
        units = self.units or "inch"
        idig = self.int_digits if self.int_digits is not None else (3 if units == "mm" else 2)
        fdig = self.frac_digits if self.frac_digits is not None else (3 if units == "mm" else 4)
        if self.zeros == "LZ":
            # leading zeros kept, trailing suppressed: the first idig digits are the integer part
            v = int(digits.ljust(idig + fdig, "0")) / 10**fdig if len(digits) <= idig + fdig else float(
                digits[:idig] + "." + digits[idig:]
            )
        else:
            v = int(digits) / 10**fdig
        return -v if neg else v

    def coord(self, x: str | None, y: str | None, base: tuple[float, float] | None = None) -> tuple[float, float]:
        """The point of an X/Y pair in mm; missing words keep the current value (modal)."""
        bx, by = self.pos if base is None else base
        s = self.scale
        if self.absolute:
            nx = bx if x is None else self.value(x) * s
            ny = by if y is None else self.value(y) * s
        else:
            nx = bx + (0.0 if x is None else self.value(x) * s)
            ny = by + (0.0 if y is None else self.value(y) * s)
        return self.point(nx, ny)

    def point(self, x: float, y: float) -> tuple[float, float]:
        """(x, y) in mm if both are within limits.MAX_COORD_MM, else InputError at this line."""
        return (limits.coord(x, "X", self.path, self.lineno), limits.coord(y, "Y", self.path, self.lineno))

    def tool_size(self, num: int, d: float) -> float:
        """A tool diameter (mm) within limits, else InputError at this line."""
        return limits.size(d, f"tool T{num} diameter", self.path, self.lineno, positive=True)

    # --- tools --------------------------------------------------------------------------------

    def diameter(self) -> float:
        if self.tool is None:
            raise self.err("drill hit before any tool is selected")
        return self.tools[self.tool]

    def define_tool(self, num: int, params: str) -> bool:
        """Read ``C..`` (and ignore feeds, speeds, depths) of a tool definition; True if it had C."""
        vals = dict(_TOOL_PARAM.findall(params))
        if "C" not in vals:
            return False
        if self.units is None:
            self.units = "inch"
            self.warn("tool defined before METRIC/INCH: inch assumed")
        c = vals["C"]
        if "." not in c:
            c = str(self.value(c))
        d = self.tool_size(num, float(c) * self.scale)
        if num in self.tools and abs(self.tools[num] - d) > 1e-9:
            self.warn(f"tool T{num} redefined")
        self.tools[num] = d
        return True

    # --- statements ---------------------------------------------------------------------------

    def comment(self, s: str) -> None:
        if m := _FILE_FORMAT.match(s):
            self.int_digits, self.frac_digits = int(m[1]), int(m[2])
        elif m := _KICAD_FORMAT.match(s):
            if m[1] != "-":
                self.int_digits, self.frac_digits = int(m[1]), int(m[2])
            self.absolute = not m[3].lower().startswith("incr")
            self.units = "inch" if m[4].lower() == "inch" else "mm"
            z = m[5].lower()
            if "leading" in z:
                self.zeros = "TZ"
            elif "trailing" in z:
                self.zeros = "LZ"
        elif m := _SIEMENS_FORMAT.match(s):
            # Siemens says 'Leading' where the statement says TZ: the meaning is swapped (gerbonara)
            self.int_digits, self.frac_digits = int(m[1]), int(m[2])
            self.absolute = m[3].lower().startswith("abs")
            self.units = "inch" if m[4].lower() == "inch" else "mm"
            self.zeros = "TZ" if m[5].lower() == "leading" else "LZ"
        elif m := _ALLEGRO_TOOL.match(s):
            num = int(m[1])
            size = float(m[3])
            unit = m[4].upper()
            if self.units is None:
                self.units = "mm" if unit == "MM" else "inch"
            mm = size * 0.0254 if unit == "MILS" else size * (MM_PER_INCH if unit == "INCH" else 1.0)
            self.tools.setdefault(num, self.tool_size(num, mm))

    def statement(self, s: str) -> None:
        if s[0] == ";":
            self.comment(s)
            return
        if self.ended:
            self.warn("ignored: statements after end of program (M30)")
            self.ended = None
            return
        if self.ended is None:
            return
        s = "".join(s.split()).upper()
        if self.pending_g is not None:
            if s[0] in "XY":
                s, self.pending_g = self.pending_g + s, None
            else:  # the G00/G01 had no coordinates after all
                pending, self.pending_g = self.pending_g, None
                self.route_move(_ROUTE.fullmatch(pending))
        if s in ("G00", "G01"):
            self.pending_g = s
            return
        c = s[0]
        if c == "X" or c == "Y":
            if m := _XY.fullmatch(s):
                self.hit_or_route(m[1], m[2])
                return
            if m := _G85.fullmatch(s):
                self.g85(*m.groups())
                return
            raise self.err(f"malformed coordinates {s!r}")
        if c == "T":
            m = _TOOL.fullmatch(s)
            if not m:
                raise self.err(f"malformed tool statement {s!r}")
            num = int(m[1])
            defined = self.define_tool(num, m[2]) if m[2] else False
            if self.in_header and defined:
                return
            if num == 0:
                self.tool = None  # unload
                return
            if num not in self.tools:
                raise self.err(f"tool T{num} selected but never defined (no diameter)")
            self.tool = num
            return
        if c == "G":
            if m := _ROUTE.fullmatch(s):
                self.route_move(m)
                return
            if s in ("G05", "G5", "G81"):
                self.route = False
                self.plunged = False
                return
            if s == "G90":
                self.absolute = True
                return
            if s == "G91":
                self.absolute = False
                return
        if c == "R" and (m := _REPEAT.fullmatch(s)):
            self.repeat(int(m[1]), m[2], m[3])
            return
        if m := _UNITS.fullmatch(s):
            self.units = "mm" if m[1] in ("METRIC", "M71") else "inch"
            zeros = m[2] or m[5]
            if zeros:
                self.zeros = zeros
            if m[3] is not None or m[4] is not None:
                self.int_digits, self.frac_digits = len(m[3] or ""), len(m[4] or "")
            return
        if s == "M48":
            self.in_header = self.header_seen = True
            return
        if s in ("%", "M95"):
            self.in_header = False
            return
        if s == "M15":
            self.plunged = True
            return
        if s in ("M16", "M17"):
            self.plunged = False
            return
        if s in ("M30", "M00", "M0"):
            self.ended = True
            return
        if _HEADER_NOOP.fullmatch(s):
            if s.startswith("FMAT") and s not in ("FMAT,2", "FMAT2"):
                self.warn(f"{s}: read as FMAT,2")
            return
        if s.startswith("G93"):
            raise self.err(f"unsupported: {s} (zero set other than X0Y0)")
        raise self.err(f"unknown Excellon statement {s[:40]!r}")

    def hit_or_route(self, x: str | None, y: str | None) -> None:
        if self.route:
            self.route_to(self.route_motion, x, y, None, None, None)
            return
        self.pos = self.coord(x, y)
        self.hits.append((self.pos[0], self.pos[1], self.diameter(), self.lineno))

    def g85(self, x1, y1, x2, y2) -> None:
        d = self.diameter()
        a = self.coord(x1, y1)
        b = self.coord(x2, y2, base=a)
        self.slots.append((a[0], a[1], b[0], b[1], d, self.lineno))
        self.pos = b

    def repeat(self, count: int, dx: str | None, dy: str | None) -> None:
        limits.count(count, "repeat count", limits.MAX_REPEAT_COPIES, self.path, self.lineno)
        d = self.diameter()
        sx = 0.0 if dx is None else self.value(dx) * self.scale
        sy = 0.0 if dy is None else self.value(dy) * self.scale
        x, y = self.pos
        self.point(x + count * sx, y + count * sy)  # the last hit within limits: so are the others
        for _ in range(count):
            x, y = x + sx, y + sy
            self.hits.append((x, y, d, self.lineno))
        self.pos = (x, y)

    def route_move(self, m: re.Match) -> None:
        g = int(m[1])
        self.route_motion = g
        if g == 0:
            self.route = True
            self.plunged = False
            self.pos = self.coord(m[2], m[3])
            return
        if not self.route:
            raise self.err(f"G0{g} cut outside route mode (no G00 before it)")
        self.route_to(g, m[2], m[3], m[4], m[5], m[6])

    def route_to(self, g: int, x, y, a, i, j) -> None:
        start = self.pos
        end = self.coord(x, y)
        self.pos = end
        if g == 0 or not self.plunged:
            return
        d = self.diameter()
        if g == 1:
            self.slots.append((*start, *end, d, self.lineno))
            return
        for p, q in self.arc_chords(g, start, end, a, i, j):
            self.slots.append((*p, *q, d, self.lineno))

    def arc_chords(self, g, start, end, a, i, j):
        s = self.scale
        sx, sy = start
        ex, ey = end
        if a is not None:
            r = self.value(a) * s
            dx, dy = ex - sx, ey - sy
            dd = math.hypot(dx, dy)
            if dd == 0 or r <= 0:
                raise self.err("routed arc with radius but no chord")
            h = math.sqrt(max(r * r - dd * dd / 4, 0.0))
            side = 1.0 if g == 3 else -1.0  # the short arc
            cx = sx + dx / 2 - side * h * dy / dd
            cy = sy + dy / 2 + side * h * dx / dd
        else:
            cx = sx + (0.0 if i is None else self.value(i) * s)
            cy = sy + (0.0 if j is None else self.value(j) * s)
        cx, cy = self.point(cx, cy)
        r = math.hypot(sx - cx, sy - cy)
        a0 = math.atan2(sy - cy, sx - cx)
        a1 = math.atan2(ey - cy, ex - cx)
        sweep = (a1 - a0) % (2 * math.pi) if g == 3 else -((a0 - a1) % (2 * math.pi))
        if sweep == 0:
            sweep = 2 * math.pi if g == 3 else -2 * math.pi
        step = 2 * math.acos(max(1 - ARC_SAGITTA_MM / r, -1.0)) if r > ARC_SAGITTA_MM else math.pi
        n = max(1, min(10_000, math.ceil(abs(sweep) / step)))
        pts = [(cx + r * math.cos(a0 + sweep * k / n), cy + r * math.sin(a0 + sweep * k / n)) for k in range(n + 1)]
        pts[0], pts[-1] = start, end
        return list(zip(pts[:-1], pts[1:]))


def read_excellon(path: str) -> Layer:
    """Read an Excellon drill file into a Layer (kind "excellon", role "drill", values in mm)."""
    path = str(path)
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as e:
        raise InputError(f"cannot read drill file: {e.strerror or e}", path) from e
    if b"\0" in data:
        line = data[: data.index(b"\0")].count(b"\n") + 1
        raise InputError("binary data in a drill file (not Excellon text)", path, line)
    text = data.decode("utf-8", errors="replace")
    r = _Reader(path)
    n = 0
    for n, raw in enumerate(text.splitlines(), 1):
        if len(raw) > limits.MAX_LINE_CHARS:
            raise InputError(f"line longer than {limits.MAX_LINE_CHARS:,} characters (no line breaks?)", path, n)
        s = raw.strip()
        if not s:
            continue
        r.lineno = n
        try:
            r.statement(s)
        except (ValueError, OverflowError) as e:
            raise r.err(f"bad number: {e}") from e
    r.lineno = n
    if r.ended is False:
        raise r.err("file ends without M30 (end of program): truncated?")
    if r.units is None:
        r.units = "inch"
        r.warnings.append(f"{path}: no METRIC/INCH statement: inch assumed")
    holes = Holes()
    if r.hits:
        h = np.array(r.hits, dtype=float)
        holes = Holes(xy=h[:, :2].copy(), diameters=h[:, 2].copy(), lines=h[:, 3].astype(np.int64))
    slots = Slots()
    if r.slots:
        sl = np.array(r.slots, dtype=float)
        slots = Slots(segments=sl[:, :4].reshape(-1, 2, 2).copy(), diameters=sl[:, 4].copy(), lines=sl[:, 5].astype(np.int64))
    return Layer(
        path=path,
        kind="excellon",
        role="drill",
        units=r.units,
        holes=holes,
        slots=slots,
        backend="pcbgantry.excellon",
        warnings=r.warnings,
    )
