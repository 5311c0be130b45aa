"""The gerbonara backend: its graphics objects and apertures to ``_Features`` (``_GerbonaraSink``,
aperture macros evaluated here), its warnings sorted, and ``_read_gerbonara``."""

from __future__ import annotations

import re
import warnings

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from ...errors import InputError
from .. import limits
from ..limits import MAX_COORD_MM
from ..canvas import _union
from .features import _Features, _truncated
from .gerbonara_parser import _gerbonara_parser_class
from .shapes import (_EMPTY, _INCH, _Aperture, _circle, _MacroValues, _moire, _obround, _outline, _rect,
                     _regular_polygon, _rotate_pts, _thermal, _vector_line, _with_hole)


class _GerbonaraSink:
    """Turns what the parser finds into ``_Features`` calls as it finds it, in file order.

    The old reader converted gerbonara's object list after parsing; errors of the conversion
    (coordinates beyond any board, too many points, unsupported apertures) are therefore held
    here and raised only after the parse, the end-of-file check and the warnings, as before.
    """

    def __init__(self, f: _Features):
        from gerbonara import graphic_objects as go
        from gerbonara.utils import Inch

        self.f = f
        self.failed: BaseException | None = None
        self.regions = 0
        self.defined_at: dict[int, int] = {}  # id(aperture) -> line of its %AD
        self._go = go
        self._inch = Inch

    def aperture(self, ap) -> int | None:
        f = self.f
        idx = f._ap_index.get(id(ap))
        if idx is not None:
            return idx
        try:
            return f.aperture(id(ap), ap, lambda: _gerbonara_aperture(ap, f.tol))
        except InputError as e:  # raised after the parse, like the old reader
            self.failed = e.at(f.path, self.defined_at.get(id(ap)))
            return None
        except Exception as e:  # noqa: BLE001
            self.failed = e
            return None

    def __call__(self, obj) -> None:
        """One gerbonara graphics object (a Line, Arc, Flash or Region)."""
        if self.failed is not None:
            return
        try:
            self._convert(obj)
        except Exception as e:  # noqa: BLE001 - raised after the parse, like the old reader
            self.failed = e

    def _convert(self, obj) -> None:
        go, f = self._go, self.f
        k = _INCH if obj.unit == self._inch else 1.0
        line = getattr(obj, "_pcbg_line", 0)
        dark = bool(obj.polarity_dark)
        if isinstance(obj, go.Line):
            ap = self.aperture(obj.aperture)
            if ap is not None:
                f.line(k * obj.x1, k * obj.y1, k * obj.x2, k * obj.y2, ap, dark, line)
        elif isinstance(obj, go.Arc):
            ap = self.aperture(obj.aperture)
            if ap is not None:
                f.arc((k * obj.x1, k * obj.y1), (k * obj.x2, k * obj.y2),
                      (k * (obj.x1 + obj.cx), k * (obj.y1 + obj.cy)), bool(obj.clockwise), ap, dark, line)
        elif isinstance(obj, go.Flash):
            if obj.aperture is None:
                raise InputError("a flash (D03) before any aperture is selected (no Dnn statement "
                                 "before it)", f.path, line)
            ap = self.aperture(obj.aperture)
            if ap is not None:
                f.flash(k * obj.x, k * obj.y, ap, dark, line)
        elif isinstance(obj, go.Region):
            self.regions += 1
            outline, arcs = obj.outline, obj.arc_centers
            if len(outline) >= 2 and len(arcs) < len(outline) and not any(arcs):
                # straight edges only: the ring is the outline itself (Region.iter_segments'
                # closing edge adds the first point again, which region() drops)
                ring = np.array(outline, dtype=float)
                if k != 1.0:
                    ring = ring * k
                if (np.abs(ring) <= MAX_COORD_MM).all():
                    f.region_ring(ring, dark, line)
                    return
            segs = []
            for p1, p2, (cw, centre) in obj.iter_segments():
                a = None if cw is None else (bool(cw), (k * centre[0], k * centre[1]))
                segs.append(((k * p1[0], k * p1[1]), (k * p2[0], k * p2[1]), a))
            f.region(segs, dark, line)


def _gerbonara_aperture(ap, tol) -> _Aperture:
    from gerbonara import apertures as ga
    from gerbonara.utils import MM

    def mm(v):
        return None if v is None else MM(v, ap.unit)

    if isinstance(ap, ga.CircleAperture):
        return _Aperture.circle(mm(ap.diameter), mm(ap.hole_dia), tol)
    if isinstance(ap, ga.RectangleAperture):
        w, h = mm(ap.w), mm(ap.h)
        return _Aperture.from_shape(_with_hole(_rect(w, h), mm(ap.hole_dia), tol), min(w, h))
    if isinstance(ap, ga.ObroundAperture):
        w, h = mm(ap.w), mm(ap.h)
        return _Aperture.from_shape(_with_hole(_obround(w, h, tol), mm(ap.hole_dia), tol), min(w, h))
    if isinstance(ap, ga.PolygonAperture):
        # gerbonara 1.5 stores the file's rotation (degrees) unconverted in .rotation
        d = mm(ap.diameter)
        shape = _regular_polygon(d, ap.n_vertices, float(ap.rotation or 0.0))
        return _Aperture.from_shape(_with_hole(shape, mm(ap.hole_dia), tol), d)
    if isinstance(ap, ga.ApertureMacroInstance):
        return _Aperture.from_shape(_gerbonara_macro_shape(ap, tol))
    raise InputError(f"unsupported aperture {ap!r}")


def _gerbonara_macro_shape(ap, tol) -> BaseGeometry:
    """Evaluate an aperture macro's primitives ourselves (mm, exposure in order): gerbonara 1.5's
    own conversion drops polygon centres, breaks thermals and rotated rectangles."""
    from gerbonara.aperture_macros import primitive as amp
    from gerbonara.utils import MM

    macro = ap.macro
    binding = {i + 1: float(v) for i, v in enumerate(ap.parameters)}
    for k in range(1, macro.num_parameters + 1):
        binding.setdefault(k, 0.0)  # missing modifiers read as 0, as gerbv does
    shape = _EMPTY
    dark: list = []
    for prim in macro.primitives:
        if isinstance(prim, amp.Comment):
            continue
        c = _MacroValues(prim, binding, MM, f"aperture macro {macro.name} {type(prim).__name__}")
        if isinstance(prim, amp.Thermal):
            # Thermal (code 7) has no exposure modifier (centre, outer, inner, gap, rotation);
            # gerbonara 1.5 reads one, so its fields are shifted by one: undo that here
            k = MM(1.0, prim.unit)
            x, y, d_out, d_in, gap = k * c.exposure, c.x, c.y, c.d_outer, c.d_inner
            rot = c.plain(prim.gap_w, "rotation")
            g = _thermal(x, y, d_out, d_in, gap, rot, tol)
            exposure = 1
        elif isinstance(prim, amp.Moire):
            g = _moire(c, tol)
            exposure = 1
        else:
            exposure = c.exposure
            rot = c.rotation
            if isinstance(prim, amp.Circle):
                cx, cy = _rotate_pts(np.array([[c.x, c.y]]), rot)[0]
                g = _circle(c.diameter, tol, cx, cy)
            elif isinstance(prim, amp.VectorLine):
                g = _vector_line(c.width, c.start_x, c.start_y, c.end_x, c.end_y, rot)
            elif isinstance(prim, amp.CenterLine):
                g = _rect(c.width, c.height, c.x, c.y, rot)
            elif isinstance(prim, amp.Polygon):
                cx, cy = _rotate_pts(np.array([[c.x, c.y]]), rot)[0]
                n = c.count("n_vertices", limits.MAX_VERTICES)
                g = _regular_polygon(c.diameter, n, rot, cx, cy)
            elif isinstance(prim, amp.Outline):
                pts = np.array([(c(x), c(y)) for x, y in prim.points], dtype=float)
                g = _outline(_rotate_pts(pts, rot))
            else:
                raise InputError(f"unsupported aperture macro primitive {type(prim).__name__}")
        if exposure:
            dark.append(g)  # a run of dark primitives is merged by one union (not one by one:
        else:  # 5,000 primitives took quadratic time)
            shape = shapely.difference(_union([shape] + dark), g)
            dark = []
    return _union([shape] + dark) if dark else shape


_TRANSFORMS = re.compile(r"%\s*L[MRS][^*%]*\*")
_WARNING_AT = re.compile(r'^.*?:(\d+) "(?:[^"]*)": (.*)$', re.DOTALL)
# gerbonara's warnings that mean geometry of the file is not in the layer: a statement it could
# not read that holds a coordinate, a D code or a G code (a draw with a stray byte in it), and an
# arc drawn as a straight line (D01 in circular mode without I/J). Skipping an unknown statement
# without them (an unknown extended command, an attribute) is harmless and stays a warning.
_UNREAD_GEOMETRY = re.compile(r'Unknown statement found: "[^"]*([XYIJD][+-]?\d|G\d)|Linear segment implied '
                              r'during arc', re.DOTALL)


def _unread_geometry(path: str, messages, lenient: bool, skipped: list[str]) -> list[str]:
    """The warnings of ``messages`` (gerbonara's) that are not about geometry left out. Those
    that are raise InputError at the first one's line, or, ``lenient``, go to ``skipped``, each
    with its line."""
    rest = []
    for m in messages:
        if not _UNREAD_GEOMETRY.search(m):
            rest.append(m)
            continue
        hit = _WARNING_AT.match(m)
        line, text = (int(hit[1]), hit[2]) if hit else (None, m)
        stmt = re.search(r'Unknown statement found: ("[^"]*")', text)
        if stmt:
            what = f"unreadable statement {stmt[1]}: a draw, flash or move the layer would lose"
            done = "skipped"
        else:
            what = "an arc (D01 in G02/G03 mode) without I/J offsets: its shape is unknown"
            done = "drawn as a straight line"
        if not lenient:
            raise InputError(f"{what} (--lenient: {done}, with a warning)", path, line)
        skipped.append((f"line {line}: " if line else "") + f"{what}; {done} (--lenient)")
    return rest


def _summarise_warnings(messages) -> list[str]:
    """gerbonara warns once per statement; say each kind once, with its first line and count."""
    seen: dict[str, list] = {}
    for m in messages:
        hit = _WARNING_AT.match(m)
        line, text = (int(hit[1]), hit[2]) if hit else (0, m)
        text = text.split(". ")[0].strip().rstrip(".")
        if text in seen:
            seen[text][1] += 1
        else:
            seen[text] = [line, 1]
    return [(f"line {line}: " if line else "") + text + (f" ({n} times)" if n > 1 else "")
            for text, (line, n) in seen.items()]


def _read_gerbonara(path: str, text: str, f: _Features, fast: bool = True, lenient: bool = False,
                    progress=None) -> str:
    """Parse with gerbonara into ``f``; ``fast=False`` reads every statement with gerbonara's own
    code (the fast path's reference). Geometry gerbonara cannot read is an InputError unless
    ``lenient`` (see ``_unread_geometry``). ``progress.set`` is told the characters parsed."""
    from gerbonara.rs274x import GerberFile
    from gerbonara.utils import Inch

    target = GerberFile()
    sink = _GerbonaraSink(f)
    parser = _gerbonara_parser_class()(target, sink, fast=fast)
    parser.progress = progress
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            parser.parse(text, filename=path)
        except InputError as e:
            raise e.at(path, parser.lineno or None) from None
        except (SyntaxError, ValueError, KeyError, IndexError, TypeError, AttributeError) as e:
            if isinstance(e.__cause__, InputError):  # a check inside one of gerbonara's statements
                raise e.__cause__.at(path, parser.lineno or None) from None
            msg = str(e)
            m = re.match(r'.*?:\d+ "[^"]*": (.*)', msg, re.DOTALL)
            raise InputError(f"bad Gerber statement: {m[1] if m else msg}", path,
                             parser.lineno or None) from None
    messages = _unread_geometry(path, [str(w.message) for w in caught], lenient, f.skipped)
    f.warnings.extend(_summarise_warnings(m for m in messages if "missing mandatory M02" not in m))
    if not parser.eof_found:
        raise _truncated(path, text)
    if _TRANSFORMS.search(text):
        f.warnings.append("LM/LR/LS aperture transformations are not applied by gerbonara 1.5; "
                          "backend='pygerber' applies them")
    if re.search(r"%\s*IPNEG", text):
        f.warnings.append("negative image polarity (IPNEG) is read as polarity-inverted objects, "
                          "not as a dark background")
    if sink.failed is not None:
        raise sink.failed
    f.counts = {"draws": len(f.draw_n), "flashes": len(f.flash_ap), "regions": sink.regions}
    return "inch" if target.unit == Inch else "mm"
