"""G-code (RS274/NGC as LinuxCNC and GRBL read it, the subset PCB CAM tools emit) to a motion table.

``parse_gcode`` turns a program into a ``Program``: one row per motion (rapid, feed line, arc,
dwell), in mm and absolute work coordinates, with the source line of each row. Arcs stay exact
(centre and direction); flattening them is the toolpath module's business.

Why our own parser: none on PyPI is both kept up and right (see design.md section 5).

Decisions (the field's controllers differ here; these are the choices and why):

- Start position: where the tool is, as a controller runs it. An axis is unknown (NaN in the
  rows) until the program first gives it an absolute value; a move before that keeps the axis
  where the tool is (``join_parts`` fills it in from the tool's position when the program is
  planned). What needs the position of an unknown axis (an arc, an incremental G91 move, G92 on
  that axis, a canned cycle) is an error: give an absolute value first.
- Words on one line apply in LinuxCNC's order (F, S, T, M6, spindle, dwell G4, plane, units,
  distance modes, G92, motion, stop), except that G20/G21 on a line already applies to that
  line's F and axis words (as GRBL does). Feed is kept physical (mm/s) when units change later.
- G92 (set axis offsets) is honoured: coordinates after it are mapped back so every row stays in
  the frame the program started in; G92.1 clears, G92.2 suspends, G92.3 restores the offsets.
- G54 is a no-op; G55-G59.3 are accepted (offsets unknown, so taken as zero, with a warning) but
  switching to a second coordinate system after motion is an error, since the rows would mix frames.
- G53 (machine coordinates), G28/G30 (go to a machine-defined home) are errors: their targets
  depend on machine state this file does not hold, and guessing (e.g. Z0) could drive a pen or
  cutter into the board. G28.1/G30.1 (store a home) do not move and are accepted.
- M0/M1/M60 (pause) and M6 (tool change) are accepted with a warning: the operator acts there.
  M2/M30 end the program; anything after them is ignored (as LinuxCNC does), with a warning.
- Canned cycles G73 G81 G82 G83 G84 G85 G86 G89 are expanded to rows (G84 as a plain feed in and
  out; spindle reversal is not motion). G87/G88 are errors. The default retract mode is G98.
  Peck depth clearance for G83 and the G73 chip-break retract are LinuxCNC's 0.254 mm (0.010 in).
- Arcs: I/J incremental by default (G91.1), R-form picks the short arc for R>0 and the long one
  for R<0; a full circle is an I/J arc whose end equals its start (within 1e-9 mm). Radius check
  as LinuxCNC: start and end radius may differ by 0.5 mm (0.05 in) at most, and by 0.005 mm
  (0.0005 in) unless that is under 0.1 percent of the radius. K in the XY plane is an error.
- Limits: L repeats and G83/G73 pecks are capped (MAX_CYCLE_ROWS) so a bad number cannot blow up
  memory; 'nan', 'inf' and exponents are not G-code numbers and are malformed words.
"""

from __future__ import annotations

import io
import math
import re
from array import array

import numpy as np

from ..errors import InputError
from . import limits
from .limits import MAX_COORD_MM

from .program import ARC_CCW, ARC_CW, DWELL, FULL_CIRCLE_TOL_MM, LINE, RAPID, Program

MM_PER_INCH = 25.4
MAX_CYCLE_ROWS = 100_000  # rows one canned-cycle line may expand to (L repeats x pecks)


# --- tokenising -------------------------------------------------------------------------------

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)"
_WORD = re.compile(r"([A-Z])(" + _NUM + ")")
_LINE = re.compile(r"(?:[A-Z]" + _NUM + r")*")
# the common line: optional G0/G1, then X Y Z F in this order
_FAST = re.compile(r"(?:G0*([01])(?:\.0*)?)?(?:X(" + _NUM + "))?(?:Y(" + _NUM + "))?(?:Z(" + _NUM + "))?(?:F(" + r"\+?(?:\d+\.?\d*|\.\d+)))?")
_CHECKSUM = re.compile(r"\*\d*$")
_SPACE = re.compile(r"\s+")
_PAREN = re.compile(r"\([^()]*\)")

# G codes as int(round(value*10)), by modal group
_G_MOTION = {0: RAPID, 10: LINE, 20: ARC_CW, 30: ARC_CCW}
_G_CYCLES = {730, 810, 820, 830, 840, 850, 860, 890}
_G_NOOP = {170, 400, 490, 540, 610, 611, 640, 940, 970, 281, 301}  # harmless for motion
_G_OTHER = {40, 200, 210, 800, 900, 901, 910, 911, 920, 921, 922, 923, 980, 990, 550, 560, 570, 580, 590, 591, 592, 593}
_G_UNSUPPORTED = {
    180: "only the XY plane (G17) is supported, not G18",
    190: "only the XY plane (G17) is supported, not G19",
    171: "only the XY plane (G17) is supported, not G17.1",
    410: "cutter compensation G41",
    420: "cutter compensation G42",
    411: "cutter compensation G41.1",
    421: "cutter compensation G42.1",
    430: "tool length offset G43",
    431: "tool length offset G43.1",
    432: "tool length offset G43.2",
    930: "inverse time feed G93 (only G94 units per minute)",
    950: "feed per revolution G95 (only G94 units per minute)",
    960: "constant surface speed G96",
    530: "G53 machine coordinates (the work offset of the machine is unknown)",
    280: "G28 return to a machine-defined home position",
    300: "G30 return to a machine-defined home position",
    870: "canned cycle G87 back boring",
    880: "canned cycle G88",
    100: "G10 setting offset tables",
    330: "spindle-synchronised motion G33",
    50: "splines G5",
    51: "splines G5.1",
    52: "NURBS G5.2",
    70: "lathe diameter mode G7",
    80: "lathe radius mode G8",
    383: "probing G38.x",
    382: "probing G38.x",
    384: "probing G38.x",
    385: "probing G38.x",
    520: "local offsets G52",
    150: "polar coordinates G15",
    160: "polar coordinates G16",
}
_M_STOP = {0: "M0 program pause", 1: "M1 optional pause", 60: "M60 pallet change pause"}
_M_OK = {3, 4, 5, 7, 8, 9, 48, 49}
_AXES = "XYZ"
_ALLOWED = set("GMXYZIJKRPQLFSTNDH")  # D, H only make sense with G41/G43, refused there


def _gname(code: int) -> str:
    return f"G{code // 10}" if code % 10 == 0 else f"G{code // 10}.{code % 10}"


def _sweep(ax: float, ay: float, bx: float, by: float, ccw: bool) -> float:
    """The signed sweep (radians, CCW positive) from a to b about the origin, as Program.sweep
    has it: 2 pi for a full circle (b within FULL_CIRCLE_TOL_MM of a)."""
    if math.hypot(bx - ax, by - ay) <= FULL_CIRCLE_TOL_MM:
        return 2 * math.pi if ccw else -2 * math.pi
    ang = math.atan2(ax * by - ay * bx, ax * bx + ay * by)
    return ang % (2 * math.pi) if ccw else -((-ang) % (2 * math.pi))


class _Parser:
    def __init__(self, path: str, start=None):
        self.path = path
        self.start = [math.nan] * 3 if start is None else [float(v) for v in start]
        self.warnings: list[str] = []
        self.scale = 1.0  # mm per program unit
        self.units: str | None = None
        self.mixed_units = False
        self.absolute = True
        self.arc_absolute = False
        self.motion: int | None = None  # RAPID..ARC_CCW, or a canned cycle code, or None (G80)
        self.feed = math.nan  # mm/s
        self.pos = list(self.start)  # mm, the start frame; NaN: not given yet (where the tool is)
        self.offset = [0.0, 0.0, 0.0]  # G92 offset, mm: start frame = program + offset
        self.saved_offset = [0.0, 0.0, 0.0]
        self.retract_r = False  # G99
        self.cycle_initial_z: float | None = None  # Z when the current run of cycles began
        self.cycle_r: float | None = None  # sticky R, Q, P of the cycle (program units)
        self.cycle_q: float | None = None
        self.cycle_p: float | None = None
        self.cycle_z: float | None = None
        self.coord_system = 540
        self.moved = False
        self.ended: bool | None = False  # True after M2/M30, None once warned
        # rows: floats ex, ey, ez, feed per row; ints line*16 + kind*2 + drill; arcs and dwells sparse
        self.f = array("d")
        self.i = array("q")
        self.arcs: list[tuple[int, float, float]] = []
        self.dwells: list[tuple[int, float]] = []
        self.n = 0
        self.lineno = 0

    def err(self, msg: str) -> InputError:
        return InputError(msg, self.path, self.lineno)

    def unknown(self, k: int, before: str) -> InputError:
        a = _AXES[k]
        return self.err(f"{a} is not known yet: give an absolute {a} (G90) before {before}")

    def warn(self, msg: str) -> None:
        self.warnings.append(f"{self.path}:{self.lineno}: {msg}")

    # --- rows ---------------------------------------------------------------------------------

    def _row(self, kind: int, x: float, y: float, z: float, feed: float, drill: bool = False) -> None:
        self.check_point(x, y, z)
        self.f.extend((x, y, z, feed))
        self.i.append(self.lineno * 16 + kind * 2 + drill)
        self.pos = [x, y, z]
        self.n += 1
        self.moved = True

    def check_point(self, x: float, y: float, z: float) -> None:
        """Every row's end point (mm) within limits.MAX_COORD_MM, else InputError at this line
        (a 400-digit number reads as inf, a big one times 25.4 or a G91 sum overflows to it)."""
        for a, v in zip(_AXES, (x, y, z)):
            if v == v:  # NaN: an axis the program has not given yet (where the tool is)
                limits.coord(v, f"{a}", self.path, self.lineno)

    def rapid(self, x: float, y: float, z: float) -> None:
        self._row(RAPID, x, y, z, math.nan)

    def line(self, x: float, y: float, z: float, drill: bool = False) -> None:
        self._row(LINE, x, y, z, self.need_feed(), drill)

    def need_feed(self) -> float:
        f = self.feed
        if f != f:
            raise self.err("feed move with no feed rate: give an F word before the first G1/G2/G3")
        if f <= 0:
            raise self.err("feed rate is zero")
        return f

    def rapid_to(self, x: float, y: float, z: float) -> None:
        """A rapid a canned cycle generates; skipped when it would not move."""
        if [x, y, z] != self.pos:
            self._row(RAPID, x, y, z, math.nan)

    def dwell(self, seconds: float) -> None:
        x, y, z = self.pos
        self.dwells.append((self.n, seconds))
        self._row(DWELL, x, y, z, math.nan)

    # --- one line -----------------------------------------------------------------------------

    def run(self, lines) -> int:
        """Parse all lines; returns how many were read. The common G0/G1 line takes a fast path."""
        fast = _FAST.fullmatch
        fext, iapp, nan = self.f.extend, self.i.append, math.nan
        started = None  # '%' delimiters: a program between two '%' lines
        n = 0
        for n, raw in enumerate(lines, 1):
            s = raw
            if ";" in s:
                s = s[: s.index(";")]
            if "(" in s or ")" in s:
                s = _PAREN.sub("", s)  # comments, (MSG,...) included: no motion
                if "(" in s or ")" in s:
                    self.lineno = n
                    raise self.err("unbalanced or nested parenthesis comment")
            s = "".join(s.split()).upper()
            if not s:
                continue
            self.lineno = n
            if s[0] == "%":
                if started is None and s == "%":
                    started = True
                    continue
                break  # LinuxCNC ignores what follows the closing '%'
            started = False if started is None else started
            if self.ended is not False:
                if self.ended:
                    self.warn("ignored: words after program end (M2/M30)")
                    self.ended = None  # warn once
                continue
            m = fast(s)
            if m is not None:
                g, x, y, z, f = m.groups()
                mode = self.motion
                if g is not None:
                    mode = RAPID if g == "0" else LINE
                    self.motion = mode
                    self.cycle_initial_z = None
                if mode == RAPID or mode == LINE:
                    if f is not None:
                        self.feed = limits.finite(float(f) * self.scale / 60.0, "feed rate (mm/s)", self.path, n)
                    if x is not None or y is not None or z is not None:
                        px, py, pz = self.pos
                        sc = self.scale
                        if self.absolute:
                            off = self.offset
                            if x is not None:
                                px = float(x) * sc + off[0]
                            if y is not None:
                                py = float(y) * sc + off[1]
                            if z is not None:
                                pz = float(z) * sc + off[2]
                        else:
                            for k, v in enumerate((x, y, z)):
                                if v is not None and self.pos[k] != self.pos[k]:
                                    raise self.unknown(k, "an incremental (G91) move of it")
                            if x is not None:
                                px += float(x) * sc
                            if y is not None:
                                py += float(y) * sc
                            if z is not None:
                                pz += float(z) * sc
                        if not (-MAX_COORD_MM <= px <= MAX_COORD_MM and -MAX_COORD_MM <= py <= MAX_COORD_MM
                                and -MAX_COORD_MM <= pz <= MAX_COORD_MM):
                            self.check_point(px, py, pz)
                        # inline _row: this is the hot loop
                        if mode == RAPID:
                            fext((px, py, pz, nan))
                            iapp(n * 16)  # kind RAPID = 0
                        else:
                            feed = self.feed
                            if not feed > 0:
                                self.need_feed()  # raises the right error
                            fext((px, py, pz, feed))
                            iapp(n * 16 + 2)  # kind LINE = 1
                        self.pos = [px, py, pz]
                        self.n += 1
                        self.moved = True
                    continue
            try:
                self.parse_words(s)
            except (ValueError, OverflowError) as e:
                raise self.err(f"bad number: {e}") from e
        return n

    def parse_words(self, s: str) -> None:
        """The general path for one line, comments and spaces already gone, upper case."""
        if s[0] == "/":  # block delete: read as if the switch is off
            s = s[1:]
        if "*" in s:
            s = _CHECKSUM.sub("", s)
        if not _LINE.fullmatch(s):
            m = _LINE.match(s)
            bad = s[m.end() : m.end() + 12]
            what = {"#": "parameters (#)", "[": "expressions ([ ])", "O": "O-word program control"}.get(bad[:1])
            if what:
                raise self.err(f"unsupported: {what}")
            raise self.err(f"malformed word at {bad!r}")
        words = _WORD.findall(s)

        gs: list[int] = []
        ms: list[int] = []
        w: dict[str, float] = {}
        for letter, num in words:
            if letter == "G":
                gs.append(int(round(float(num) * 10)))
                if abs(float(num) * 10 - gs[-1]) > 1e-6:
                    raise self.err(f"unknown G word G{num}")
            elif letter == "M":
                ms.append(int(round(float(num) * 10)))
            else:
                if letter not in _ALLOWED:
                    raise self.err(f"unsupported word {letter}{num}")
                if letter in w:
                    raise self.err(f"word {letter} given twice on one line")
                v = float(num)
                if not math.isfinite(v):
                    raise self.err(f"number out of range in {letter}{num}")
                w[letter] = v
        self.execute(gs, ms, w)

    def execute(self, gs: list[int], ms: list[int], w: dict[str, float]) -> None:
        motion = None  # a motion or cycle G on this line
        nonmodal = None  # G4, G92.x
        for g in gs:
            if g in _G_MOTION or g in _G_CYCLES or g == 800:
                if motion is not None:
                    raise self.err(f"two motion words on one line: {_gname(motion)} and {_gname(g)}")
                motion = g
            elif g in (40, 920, 921, 922, 923):
                if nonmodal is not None:
                    raise self.err(f"two non-modal words on one line: {_gname(nonmodal)} and {_gname(g)}")
                nonmodal = g
            elif g in _G_NOOP or g in _G_OTHER:
                pass
            elif g in _G_UNSUPPORTED:
                raise self.err("unsupported: " + _G_UNSUPPORTED[g])
            else:
                raise self.err(f"unknown G word {_gname(g)}")
        if 200 in gs and 210 in gs:
            raise self.err("G20 and G21 on one line")
        if 900 in gs and 910 in gs:
            raise self.err("G90 and G91 on one line")

        # units first, so this line's F and coordinates are read in them (as GRBL does)
        for g in gs:
            if g in (200, 210):
                units = "inch" if g == 200 else "mm"
                if self.units is None:
                    self.units = units
                elif units != self.units and not self.mixed_units:
                    self.mixed_units = True
                    self.warn(f"units change from {self.units} to {units} within the program")
                self.scale = MM_PER_INCH if g == 200 else 1.0
        scale = self.scale

        for k in ("D", "H"):
            if k in w:
                raise self.err(f"unsupported word {k}{w[k]:g} (tool offsets are not supported)")
        if "F" in w:
            if w["F"] < 0:
                raise self.err("negative feed rate")
            self.feed = w["F"] * scale / 60.0
        if "S" in w and w["S"] < 0:
            raise self.err("negative spindle speed")
        for m10 in ms:
            if m10 % 10:
                raise self.err(f"unknown M word M{m10 / 10:g}")
            m = m10 // 10
            if m == 6:
                self.warn("tool change M6: the program pauses for the operator")
            elif m in _M_OK or m in _M_STOP or m in (2, 30):
                pass
            else:
                raise self.err(f"unknown M word M{m}")

        if 40 == nonmodal:  # G4 dwell, P in seconds (LinuxCNC, GRBL)
            if "P" not in w:
                raise self.err("G4 dwell without P (seconds)")
            if w["P"] < 0:
                raise self.err("negative dwell time")
            self.dwell(w["P"])

        for g in gs:
            if g == 900:
                self.absolute = True
            elif g == 910:
                self.absolute = False
            elif g == 901:
                self.arc_absolute = True
            elif g == 911:
                self.arc_absolute = False
            elif g == 980:
                self.retract_r = False
            elif g == 990:
                self.retract_r = True
            elif g in (540, 550, 560, 570, 580, 590, 591, 592, 593):
                if g != self.coord_system:
                    if self.moved:
                        raise self.err(f"unsupported: switching coordinate system to {_gname(g)} after motion")
                    if g != 540:
                        self.warn(f"{_gname(g)}: its work offset is unknown and taken as zero")
                    self.coord_system = g

        has_axes = "X" in w or "Y" in w or "Z" in w
        if nonmodal in (920, 921, 922, 923):
            self.g92(nonmodal, w)
            has_axes = False  # the axis words belonged to G92

        if motion == 800:
            if has_axes:
                raise self.err("axis words with G80 (cancel canned cycle)")
            self.motion = None
            self.cycle_initial_z = None
        elif motion is not None:
            self.motion = motion if motion in _G_CYCLES else _G_MOTION[motion]
            if self.motion < 100:  # leaving a run of canned cycles
                self.cycle_initial_z = None

        if has_axes:
            m = self.motion
            if m is None:
                raise self.err("axis words with no motion mode (after G80 or before any G0/G1)")
            if m == RAPID or m == LINE:
                if "I" in w or "J" in w or "K" in w or "R" in w:
                    raise self.err(f"I/J/K/R words with a straight move {'G0' if m == RAPID else 'G1'}")
                x, y, z = self.target(w)
                if m == RAPID:
                    self.rapid(x, y, z)
                else:
                    self.line(x, y, z)
            elif m == ARC_CW or m == ARC_CCW:
                self.arc(m, w)
            else:
                self.cycle(m, w)
        elif motion in (20, 30):
            raise self.err("arc without an end point (X/Y/Z)")

        if any(m in (0, 10, 600) for m in ms):
            self.warn({0: "M0 program pause", 10: "M1 optional pause", 600: "M60 pallet change pause"}[
                next(m for m in ms if m in (0, 10, 600))] + ": the program waits for the operator")
        if 20 in ms or 300 in ms:
            self.ended = True

    # --- coordinates --------------------------------------------------------------------------

    def target(self, w: dict[str, float]) -> tuple[float, float, float]:
        """End point in mm, start frame, from the axis words and the distance mode."""
        s = self.scale
        p = self.pos
        out = []
        for k, a in enumerate(_AXES):
            if a in w:
                if self.absolute:
                    out.append(w[a] * s + self.offset[k])
                elif p[k] != p[k]:
                    raise self.unknown(k, "an incremental (G91) move of it")
                else:
                    out.append(p[k] + w[a] * s)
            else:
                out.append(p[k])
        return out[0], out[1], out[2]

    def g92(self, code: int, w: dict[str, float]) -> None:
        if code == 920:
            if not ("X" in w or "Y" in w or "Z" in w):
                raise self.err("G92 without axis words")
            for k, a in enumerate(_AXES):
                if a in w:
                    if self.pos[k] != self.pos[k]:
                        raise self.unknown(k, f"G92 {a} (it sets the offset from where the tool is)")
                    # the current point gets program coordinate w[a]
                    self.offset[k] = self.pos[k] - w[a] * self.scale
            self.saved_offset = list(self.offset)
        elif code == 921:
            self.offset = [0.0, 0.0, 0.0]
            self.saved_offset = [0.0, 0.0, 0.0]
        elif code == 922:
            self.offset = [0.0, 0.0, 0.0]
        elif code == 923:
            self.offset = list(self.saved_offset)

    # --- arcs ---------------------------------------------------------------------------------

    def arc(self, kind: int, w: dict[str, float]) -> None:
        if "K" in w:
            raise self.err("K word in an XY-plane (G17) arc")
        if "P" in w and w["P"] != 1:
            raise self.err("unsupported: arc with P turns")
        for k in (0, 1):
            if self.pos[k] != self.pos[k]:
                raise self.unknown(k, "an arc (it starts where the tool is)")
        feed = self.need_feed()
        sx, sy, sz = self.pos
        ex, ey, ez = self.target(w)
        if sz != sz and ez == ez:
            raise self.unknown(2, "a helical arc (one with a Z word)")
        s = self.scale
        if "R" in w:
            if "I" in w or "J" in w:
                raise self.err("arc with both R and I/J")
            r = w["R"] * s
            dx, dy = ex - sx, ey - sy
            d = math.hypot(dx, dy)
            if d == 0:
                raise self.err("R-form arc with end equal to start: a full circle needs I/J")
            if r == 0:
                raise self.err("R-form arc with radius 0")
            half = d / 2
            h2 = r * r - half * half
            if h2 < 0:
                # a semicircle written with rounded numbers may fall just short
                if half - abs(r) > (0.005 if s == 1.0 else 0.0005 * MM_PER_INCH):
                    raise self.err(f"R-form arc radius {w['R']:g} smaller than half the chord")
                h2 = 0.0
            h = math.sqrt(h2)
            # centre left of the chord for CCW short arcs, right for CW; R<0 takes the long arc
            side = 1.0 if kind == ARC_CCW else -1.0
            if r < 0:
                side = -side
            cx = sx + dx / 2 - side * h * dy / d
            cy = sy + dy / 2 + side * h * dx / d
        else:
            if "I" not in w and "J" not in w:
                raise self.err("arc without I/J or R")
            i = w.get("I", 0.0) * s
            j = w.get("J", 0.0) * s
            if self.arc_absolute:
                cx, cy = i + self.offset[0], j + self.offset[1]
            else:
                cx, cy = sx + i, sy + j
            r0 = math.hypot(sx - cx, sy - cy)
            r1 = math.hypot(ex - cx, ey - cy)
            diff = abs(r0 - r1)
            big, small = (0.05 * MM_PER_INCH, 0.0005 * MM_PER_INCH) if s != 1.0 else (0.5, 0.005)
            if diff > big or (diff > small and diff > 0.001 * max(r0, r1)):
                raise self.err(
                    f"arc radius to end {r1 / s:.6g} differs from radius to start {r0 / s:.6g} "
                    f"by {diff / s:.6g} {'inch' if s != 1.0 else 'mm'}"
                )
            if r0 == 0:
                raise self.err("arc with zero radius (centre at the start point)")
        limits.coord(cx, "arc centre X", self.path, self.lineno, limits.MAX_ARC_CENTRE_MM)
        limits.coord(cy, "arc centre Y", self.path, self.lineno, limits.MAX_ARC_CENTRE_MM)
        # no point of the arc is farther from its start than its length or its diameter: within
        # MAX_COORD_MM of the start, it stays on a board (and its chords are bounded); a long
        # arc around a huge circle does not
        r = math.hypot(sx - cx, sy - cy)
        if min(r * abs(_sweep(sx - cx, sy - cy, ex - cx, ey - cy, kind == ARC_CCW)), 2 * r) > MAX_COORD_MM:
            raise self.err(f"arc of radius {r / s:.6g} {'inch' if s != 1.0 else 'mm'} reaches beyond "
                           f"any board (limit {MAX_COORD_MM:.0e} mm from its start)")
        self.arcs.append((self.n, cx, cy))
        self._row(kind, ex, ey, ez, feed)

    # --- canned cycles ------------------------------------------------------------------------

    def cycle(self, code: int, w: dict[str, float]) -> None:
        s = self.scale
        if "R" in w:
            self.cycle_r = w["R"]
        if "Z" in w:
            self.cycle_z = w["Z"]
        if "Q" in w:
            self.cycle_q = w["Q"]
        if "P" in w:
            self.cycle_p = w["P"]
        if self.cycle_r is None:
            raise self.err(f"canned cycle {_gname(code)} without an R plane")
        if self.cycle_z is None:
            raise self.err(f"canned cycle {_gname(code)} without a Z depth")
        self.need_feed()  # a canned cycle feeds: refused without a feed rate
        reps = int(w.get("L", 1))
        if reps != w.get("L", 1) or reps < 0:
            raise self.err("L must be a whole number of repeats")
        x0, y0, z0 = self.pos
        if z0 != z0:
            raise self.unknown(2, f"a canned cycle {_gname(code)} (it starts from the Z where the tool is)")
        if self.cycle_initial_z is None:
            self.cycle_initial_z = z0
        initial = self.cycle_initial_z
        if self.absolute:
            r_plane = self.cycle_r * s + self.offset[2]
            bottom = self.cycle_z * s + self.offset[2]
        else:
            # G91: R from the Z where the run of cycles began (LinuxCNC), Z depth from the R plane
            r_plane = initial + self.cycle_r * s
            bottom = r_plane + self.cycle_z * s
        if bottom > r_plane:
            raise self.err("canned cycle Z depth above its R plane")
        peck = None
        if code in (730, 830):
            q = self.cycle_q
            if q is None or q <= 0:
                raise self.err(f"{_gname(code)} needs a positive Q peck depth")
            peck = q * s
        npecks = math.ceil((r_plane - bottom) / peck) if peck else 1
        if reps * max(npecks, 1) * 3 > MAX_CYCLE_ROWS:
            raise self.err(f"canned cycle expands to more than {MAX_CYCLE_ROWS} moves (L or Q)")
        dwell_s = (self.cycle_p or 0.0) if code in (820, 890) else 0.0
        clear = 0.010 * MM_PER_INCH  # LinuxCNC's G83 clearance and G73 retract
        retract_to = r_plane if self.retract_r else max(initial, r_plane)
        for rep in range(reps):
            # where the hole is: absolute repeats drill the same XY, incremental steps along
            if self.absolute:
                tx, ty, _ = self.target({k: v for k, v in w.items() if k in "XY"})
            else:
                tx = self.pos[0] + w.get("X", 0.0) * s
                ty = self.pos[1] + w.get("Y", 0.0) * s
            for k, v in enumerate((tx, ty)):
                if v != v:
                    raise self.unknown(k, f"a canned cycle {_gname(code)} at where the tool is")
            x, y, z = self.pos
            if z < r_plane:  # preliminary: come up to R before moving across
                self.rapid_to(x, y, r_plane)
            self.rapid_to(tx, ty, self.pos[2])
            self.rapid_to(tx, ty, r_plane)
            if peck is None:
                self.line(tx, ty, bottom, drill=True)
            else:
                depth = r_plane
                while depth > bottom:
                    nxt = max(depth - peck, bottom)
                    self.line(tx, ty, nxt, drill=True)
                    depth = nxt
                    if depth > bottom:
                        if code == 830:
                            self.rapid_to(tx, ty, r_plane)
                            self.rapid_to(tx, ty, depth + clear)
                        else:
                            self.rapid_to(tx, ty, depth + clear)
            if dwell_s:
                self.dwell(dwell_s)
            if code in (850, 890, 840):
                self.line(tx, ty, r_plane)  # feed out
                if retract_to != r_plane:
                    self.rapid_to(tx, ty, retract_to)
            else:
                self.rapid_to(tx, ty, retract_to)

    def finish(self, n_lines: int) -> Program:
        n = self.n
        f = np.frombuffer(self.f, dtype=np.float64).reshape(n, 4) if n else np.zeros((0, 4))
        ints = np.frombuffer(self.i, dtype=np.int64) if n else np.zeros(0, dtype=np.int64)
        end = f[:, :3].copy()
        start = np.empty_like(end)
        if n:
            start[0] = self.start
            start[1:] = end[:-1]
        centre = np.full((n, 2), np.nan)
        if self.arcs:
            a = np.array(self.arcs)
            centre[a[:, 0].astype(np.int64)] = a[:, 1:]
        dwell = np.zeros(n)
        if self.dwells:
            d = np.array(self.dwells)
            dwell[d[:, 0].astype(np.int64)] = d[:, 1]
        if self.units is None:
            self.warnings.append(f"{self.path}: no G20/G21 in the program: mm assumed")
        return Program(
            path=self.path,
            units=self.units or "mm",
            kind=((ints >> 1) & 7).astype(np.int8),
            start=start,
            end=end,
            centre=centre,
            feed=f[:, 3].copy(),
            dwell=dwell,
            line=(ints >> 4).copy(),
            drill=(ints & 1).astype(bool),
            n_lines=n_lines,
            warnings=self.warnings,
        )


def _parse_lines(lines, path: str, start=None) -> Program:
    p = _Parser(path, start)
    n = p.run(lines)
    return p.finish(n)


def parse_gcode(text: str, path: str = "<gcode>", start=None) -> Program:
    """Parse G-code text into a ``Program``; raises InputError (path:line: what) on what it cannot run.
    ``start``: the tool's position in mm work coordinates when the program begins, if known (by
    default it is not: each axis is NaN until the program gives it)."""
    return _parse_lines(limits.bounded_lines(io.StringIO(text), path), path, start)


def _reported(lines, fh, progress):
    """``lines`` (read from ``fh``), telling ``progress.set`` the bytes read about every megabyte."""
    chars = 0
    for line in lines:
        chars += len(line)
        if chars >= 1 << 20:
            progress.set(fh.buffer.tell())
            chars = 0
        yield line


def read_gcode(path: str, progress=None) -> Program:
    """Read and parse a G-code file (streamed line by line, so big files do not sit in memory
    twice); ``progress`` (a ``progress.Progress``) is told the bytes read every megabyte."""
    try:
        with open(path, encoding="utf-8", errors="replace", newline=None) as fh:
            lines = limits.bounded_lines(fh, str(path))
            return _parse_lines(lines if progress is None else _reported(lines, fh, progress), str(path))
    except OSError as e:
        raise InputError(f"cannot read G-code file: {e.strerror or e}", str(path)) from e
