"""gerbonara's GerberParser, subclassed: source lines on objects, combined G-code blocks split,
step-and-repeat that repeats every object, and the fast path for plain coordinate statements
(``_SCAN``, runs of XnYnD0n read with numpy by ``_run_statements``)."""

from __future__ import annotations

import copy
import functools
import math
import re

import numpy as np

from .. import limits
from .features import _check_standard_aperture, _check_step_repeat
from .shapes import _INCH


_COMBINED_G = re.compile(r"^(G0?[1-3]|G7[0145]|G9[01]|G5[45])(G\d.*)$", re.DOTALL)

# The fast path's statement: [G01|G02|G03] [X] [Y] [I] [J] D01|D02|D03, plain digits with an optional
# sign, nothing else (no spaces, no decimal point). Anything else goes to gerbonara's own regexes.
# (a one-digit G1/G2/G3 goes to gerbonara's code, where _parse_coord reads it as G01/G02/G03.)
_NUM = r"([+-]?\d{1,15})"
_FAST_BODY = rf"(?:G0([123]))?(?:X{_NUM})?(?:Y{_NUM})?(?:I{_NUM})?(?:J{_NUM})?D0?([123])"
_FAST_COORD = re.compile(_FAST_BODY + "$")
# A run of at least this many XnYnD0n statements in a row (with whitespace between them) is read
# as one: numbers by numpy, then whole stretches by array arithmetic (``_fast_run``).
FAST_RUN_MIN = 16
_RUN_ONE = r"X[+-]?[0-9]{1,15}Y[+-]?[0-9]{1,15}D0[123]\*\s*"
# gerbonara's statement splitter (GerberParser._split_commands) with fast statements as its first
# alternatives: the same spans, since a fast statement holds no '*', '%' or whitespace. First a
# run of XnYnD0n (group 1; its statements' spans are the next alternative's), then the commonest
# alone, XnYnD0n (groups 2-4, 5 its trailing whitespace), then any (groups 6-11, 12).
# (A run shorter than the minimum is matched statement by statement after the regex tried it, so
# the minimum bounds that waste: keep it small.)


def _scan_re(run_min: int) -> re.Pattern:
    return re.compile(rf"((?:{_RUN_ONE}){{{run_min},}})|X{_NUM}Y{_NUM}D0([123])\*(\s*)"
                      rf"|{_FAST_BODY}\*(\s*)|G04.*?\*\s*|%.*?%\s*|[^*%]*\*\s*", re.DOTALL)


_SCAN = _scan_re(FAST_RUN_MIN)
# one statement of a run, for runs that are not plain ASCII (Unicode whitespace between them)
_RUN_ITEM = re.compile(r"X([+-]?[0-9]{1,15})Y([+-]?[0-9]{1,15})D0([123])\*\s*")
# a run's letters and whitespace (str.isspace, as the regex's \s) to spaces: numbers remain
_RUN_BLANKS = str.maketrans({c: " " for c in "XYD*" + "".join(chr(i) for i in range(128) if chr(i).isspace())})


def _run_statements(blk: str):
    """The statements of a run: x, y (file integers), D code (1-3), each statement's start and
    end ('*') in ``blk``, and the positions of the newlines."""
    if blk.isascii():
        b = np.frombuffer(blk.encode("ascii"), dtype=np.uint8)
        # each statement has one X (its first character) and one '*' (its last)
        starts, ends, nl = np.flatnonzero(b == 88), np.flatnonzero(b == 42), np.flatnonzero(b == 10)
        v = np.fromstring(blk.translate(_RUN_BLANKS), dtype=np.int64, sep=" ")
        if len(v) == 3 * len(starts) == 3 * len(ends):
            v = v.reshape(-1, 3)
            return v[:, 0], v[:, 1], v[:, 2], starts, ends, nl
    ms = list(_RUN_ITEM.finditer(blk))
    v = np.array([[int(m[1]), int(m[2]), int(m[3])] for m in ms], dtype=np.int64).reshape(-1, 3)
    starts = np.array([m.start() for m in ms], dtype=np.int64)
    ends = np.array([m.start() + m.group().index("*") for m in ms], dtype=np.int64)
    nl = np.array([m.start() for m in re.finditer("\n", blk)], dtype=np.int64)
    return v[:, 0], v[:, 1], v[:, 2], starts, ends, nl


_ONE_DIGIT_G = {"G1": "G01", "G2": "G02", "G3": "G03"}


class _Groups:
    """A regex match's groups, changed: what GerberParser._parse_coord reads of its match."""

    def __init__(self, groups: tuple):
        self._groups = groups

    def groups(self) -> tuple:
        return self._groups


@functools.lru_cache(maxsize=1)
def _gerbonara_parser_class():
    from gerbonara.rs274x import GerberParser
    from gerbonara.utils import Inch, InterpMode, UnknownStatementWarning

    LINEAR, CW = InterpMode.LINEAR, InterpMode.CIRCULAR_CW
    G_MODE = {"1": LINEAR, "2": CW, "3": InterpMode.CIRCULAR_CCW}

    class ObjectLog(list):
        """The parser's object list; tags each object with its source line and, while a
        step-and-repeat block is open, routes objects into it (gerbonara 1.5 sends the block's
        first object and its regions to the image instead). The image's own log hands each
        object to the sink instead of keeping it."""

        def __init__(self, parser, block: bool = False, sink=None):
            super().__init__()
            self.parser = parser
            self.block = block
            self.sink = sink

        def append(self, obj):
            if not hasattr(obj, "_pcbg_line"):
                obj._pcbg_line = self.parser.lineno
            p = self.parser
            if not self.block and p.step_repeat_coords is not None:
                list.append(p.step_repeat_objects, obj)
            elif self.sink is not None:
                self.sink(obj)
            else:
                super().append(obj)

    class LineTrackingParser(GerberParser):
        """gerbonara's parser with three fixes: source lines on objects, combined G-code blocks
        (``G75G03X..D01``) split instead of ignored, and step-and-repeat that repeats every object
        of the block (regions too) copy by copy in file order, in the file's own units.

        With ``fast`` (the default) plain coordinate statements (see ``_FAST_BODY``) are read by
        a fast path that keeps gerbonara's graphics state exactly as gerbonara would and feeds
        the sink numbers instead of graphics objects; a statement it is not sure of (modes it
        does not handle, a first coordinate, warnings gerbonara would give, step-and-repeat,
        image transforms, other number formats) goes to gerbonara's own code. Without ``fast``
        every statement is gerbonara's (the reference the tests compare the fast path with).
        """

        def __init__(self, target, sink, fast: bool = True, **kw):
            super().__init__(target, **kw)
            self.sink = sink
            self.fast = fast
            target.objects = ObjectLog(self, sink=sink)

        def _split_commands(self, data):
            for cmd in super()._split_commands(data):
                m = _COMBINED_G.match(cmd)
                while m:
                    self.line = m[1]
                    yield m[1]
                    cmd = m[2]
                    m = _COMBINED_G.match(cmd)
                self.line = cmd
                yield cmd

        def _parse_coord(self, match):
            # Two readings gerbonara 1.5 gets wrong, put right before its own code runs:
            # a one-digit G1/G2/G3 (the spec's leading zero is optional: gerbonara matches them
            # but leaves the mode as it was, so an arc after "G2*" fails and lines after "G1*"
            # stay arcs), and incremental coordinates (%FS.I..%, G91), which it reads as
            # absolute: each X/Y becomes the current point plus the offset, rounded to the
            # format's decimals (the exact sum: every value is a whole number of those units).
            g = match.groups()
            if g[0] in _ONE_DIGIT_G:
                g = (_ONE_DIGIT_G[g[0]],) + g[1:]
            if self.file_settings.notation == "incremental" and (g[2] or g[4]):
                fs = self.file_settings
                dec = (fs.number_format or (2, 5))[1] or 5
                p = self.graphics_state.point or (0.0, 0.0)
                g = list(g)
                for k, cur in ((1, p[0]), (3, p[1])):
                    if g[k + 1]:
                        d = fs.parse_gerber_value(g[k + 1])
                        v = round((cur or 0.0) + (-d if g[k] else d), dec)
                        g[k], g[k + 1] = ("-" if v < 0 else ""), f"{abs(v):.{dec}f}"
            return super()._parse_coord(_Groups(tuple(g)))

        def _parse_aperture_definition(self, match):
            super()._parse_aperture_definition(match)
            # gerbonara has read the modifiers with float(): check them where they were read
            mods = [float(v) for v in match["modifiers"].strip(" ,").split("X")] if match["modifiers"] else []
            k = _INCH if self.file_settings.unit == Inch else 1.0
            what = f"aperture D{match['number']}"
            path = self.sink.f.path
            if match["shape"] in ("C", "R", "O", "P"):
                _check_standard_aperture(what, match["shape"], mods, k, path, self.lineno)
            else:
                for v in mods:
                    limits.finite(v, f"{what} macro parameter", path, self.lineno)
            self.sink.defined_at[id(self.aperture_map[int(match["number"])])] = self.lineno

        def _parse_region_start(self, match):
            super()._parse_region_start(match)
            self.current_region._pcbg_line = self.lineno

        def _parse_step_repeat(self, match):
            if match["coords"]:
                if self.step_repeat_coords is not None:
                    raise SyntaxError("SR step-repeat opened inside an open step-repeat")
                nx, ny = int(match["X"]), int(match["Y"])
                i, j = float(match["I"]), float(match["J"])
                if nx < 1 or ny < 1:
                    raise SyntaxError("SR step-repeat X and Y counts must be at least 1")
                k = _INCH if self.file_settings.unit == Inch else 1.0
                _check_step_repeat(nx, ny, k * i, k * j, self.sink.f.path, self.lineno)
                if nx == 1 and ny == 1:
                    return  # %SRX1Y1I0J0*% is how many tools say "no repeat"
                self.step_repeat_coords = [(i * a, j * b) for a in range(nx) for b in range(ny)]
                self.step_repeat_objects = ObjectLog(self, block=True)
            else:
                if self.step_repeat_coords is None:
                    return  # a closing %SR*% with nothing open is harmless
                coords, block = self.step_repeat_coords, self.step_repeat_objects
                self.step_repeat_coords = self.step_repeat_objects = None
                limits.count(len(coords) * len(block), f"step-and-repeat objects ({len(block):,} "
                             f"objects x {len(coords):,} copies)", limits.MAX_REPEATED_OBJECTS,
                             self.sink.f.path, self.lineno)
                for dx, dy in coords:
                    for obj in block:
                        self.target.objects.append(_shifted(obj, dx, dy))

        # ---- the fast path

        def _fast_context(self):
            """What the fast path needs of the state, or None where it must not run. Only
            gerbonara's statements change these (the fast path changes the current point, the
            interpolation mode and the last operation), so it is worked out again after each."""
            fs, gs = self.file_settings, self.graphics_state
            if self.sink.failed is not None:
                return None  # the result is an error anyway: let gerbonara finish the syntax
            dec = fs.number_format[1]
            if (fs.zeros != "leading" or fs.notation != "absolute" or not isinstance(dec, int)
                    or dec <= 0 or gs.unit is None or fs.unit is None
                    or self.step_repeat_coords is not None):
                return None
            region = self.current_region
            if region is not None and region.unit != gs.unit:
                return None
            # image transforms (IR, MI, SF, OF, AS) make map_coord more than the identity;
            # gerbonara fixes its matrix at the first D01/D03, which is then gerbonara's
            ident = gs._mat == (1, 0, 0, 1) and gs.image_offset == (0, 0)
            # [0] scale, [1] mm per file unit, [2] open region, [3] identity map, [4] aperture,
            # [5] dark, [6] aperture's index in f, [7] aperture not zero-size, [8] f, [9] run
            # ([6], [7], [9] worked out when first needed)
            return [10 ** dec, _INCH if gs.unit == Inch else 1.0, region, ident, gs.aperture,
                    gs._polarity_dark, None, None, self.sink.f, None]

        def _fast_coord(self, g, x, y, i, j, op, ctx) -> bool:
            """One coordinate statement (``_FAST_BODY``'s groups), as GerberParser._parse_coord
            would read it; False (and nothing changed) where it must go to gerbonara."""
            gs = self.graphics_state
            point = gs.point
            if point is None:  # the first coordinate: gerbonara may warn about omitted ones
                return False
            scale = ctx[0]
            # parse_gerber_value with leading zeros omitted is float("digits" with a point
            # put in): the same correctly rounded number as the integer divided by 10**dec
            # (the sign too: -(a / b) is (-a) / b, and int("-0") is 0, never -0.0)
            nx = point[0] if x is None else int(x) / scale
            ny = point[1] if y is None else int(y) / scale
            if op == "2":
                if ctx[2] is not None:
                    return False  # a D02 in a region starts a new contour: gerbonara's
                if g:
                    gs.interpolation_mode = G_MODE[g]
                gs.point = (nx, ny)
                self.last_operation = op
                return True
            if not ctx[3]:
                return False
            region = ctx[2]
            mode = G_MODE[g] if g else gs.interpolation_mode
            if op == "3":
                ap = ctx[4]
                if region is not None or ap is None:
                    return False
                if g:
                    gs.interpolation_mode = mode
                gs.point = (nx, ny)
                self.last_operation = op
                idx = ctx[6]
                if idx is None:
                    idx = ctx[6] = self.sink.aperture(ap)
                    if idx is None:
                        self._ctx = None  # failed: the rest is gerbonara's
                        return True
                # f.flash, inlined (the same run for every object until the context changes)
                f, k, run = ctx[8], ctx[1], ctx[9]
                if run is None:
                    run = ctx[9] = f._run(ctx[5])
                f.flash_xy += (k * (nx + 0.0), k * (ny + 0.0))
                f.flash_ap.append(idx)
                f.flash_run.append(run)
                f.flash_line.append(self.lineno)
                return True
            # op == "1"
            if mode is LINEAR:
                if i is not None or j is not None:
                    return False  # gerbonara's error
            elif self.multi_quadrant_mode is not False or i is None or j is None:
                return False  # G74, no G75 yet, or a missing I/J: gerbonara warns
            if region is None:
                ap = ctx[4]
                if ap is None:
                    return False
                wide = ctx[7]
                if wide is None:
                    try:
                        wide = ctx[7] = not math.isclose(ap.equivalent_width(), 0)
                    except Exception:  # noqa: BLE001 - gerbonara raises it, with its message
                        return False
                if not wide:
                    return False  # gerbonara warns about zero-size apertures on every draw
            # map_coord is the identity here, but it turns -0.0 into 0.0: so does "+ 0.0"
            x1, y1 = point[0] + 0.0, point[1] + 0.0
            x2, y2 = nx + 0.0, ny + 0.0
            if g:
                gs.interpolation_mode = mode
            gs.point = (nx, ny)
            self.last_operation = op
            if mode is not LINEAR:
                ci = int(i) / scale
                cj = int(j) / scale
            if region is not None:  # Region.append of the Line or Arc gerbonara would make
                if not region.outline:
                    region.outline.append((x1, y1))
                region.outline.append((x2, y2))
                region.arc_centers.append(None if mode is LINEAR else (mode is CW, (ci + x1, cj + y1)))
                return True
            idx = ctx[6]
            if idx is None:
                idx = ctx[6] = self.sink.aperture(ctx[4])
                if idx is None:
                    self._ctx = None
                    return True
            f, k = ctx[8], ctx[1]
            if mode is LINEAR:  # f.line, inlined
                run = ctx[9]
                if run is None:
                    run = ctx[9] = f._run(ctx[5])
                f.n_points += 2
                f._xy += (k * x1, k * y1, k * x2, k * y2)
                f.draw_n.append(2)
                f.draw_ap.append(idx)
                f.draw_run.append(run)
                f.draw_line.append(self.lineno)
            else:
                try:
                    f.arc((k * x1, k * y1), (k * x2, k * y2), (k * (x1 + ci), k * (y1 + cj)),
                          mode is CW, idx, ctx[5], self.lineno)
                except Exception as e:  # noqa: BLE001 - raised after the parse
                    self.sink.failed = e
                    self._ctx = None
            return True

        def _fast_run(self, blk: str, lineno: int, statement) -> int:
            """A run of XnYnD0n statements starting on line ``lineno``, read as ``_fast_coord``
            reads them one by one but a stretch at a time: from each statement on, as far as
            the context lets ``_fast_coord`` read every statement (which depends only on the
            D code: see ``_fast_stretch``), by arrays; the statement there (one the fast path
            must refuse, or the first needing a lazily found aperture) by ``statement``, as the
            scan loop would. Returns the line after the run."""
            x, y, op, starts, ends, nl = _run_statements(blk)
            line = lineno + np.searchsorted(nl, starts)  # newlines before each statement
            n = len(op)
            where = {d: np.flatnonzero(op == d) for d in (1, 2, 3)}
            k = 0
            while k < n:
                ctx = self._ctx
                if ctx is None:
                    ctx = self._ctx = self._fast_context() or False
                if ctx:
                    k = self._fast_stretch(ctx, x, y, op, line, where, k)
                if k < n:
                    self.lineno = int(line[k])
                    self.line = cmd = blk[starts[k]:ends[k]]
                    statement(cmd)
                    k += 1
            return lineno + len(nl)

        def _fast_stretch(self, ctx, x, y, op, line, where, k: int) -> int:
            """Statements k.. of a run as ``_fast_coord`` would read them (same numbers, same
            lists, same state after), up to the first one it would refuse or that needs a value
            of ``ctx`` not yet found; returns that statement's index (``k``: none read). In one
            context, whether ``_fast_coord`` reads an XnYnD0n statement depends only on its D
            code (and the current point, set by every statement)."""
            gs = self.graphics_state
            point = gs.point
            if point is None or ctx[0] > 10**22:  # (10**22 is the last power of 10 a float holds)
                return k
            region = ctx[2]
            linear = gs.interpolation_mode is LINEAR
            if region is not None:  # in a region only linear D01 (a D02 starts a new contour)
                ok = (False, bool(ctx[3] and linear), False, False)
            else:
                known = ctx[3] and ctx[4] is not None and ctx[6] is not None
                ok = (False, bool(known and linear and ctx[7] is True), True, bool(known))
            n = len(op)
            end = n
            for d in (1, 2, 3):
                if not ok[d]:
                    pos = where[d]
                    i = np.searchsorted(pos, k)
                    if i < len(pos):
                        end = min(end, int(pos[i]))
            if end <= k:
                return k
            scale = ctx[0]
            # int / int in Python is the correctly rounded quotient, as the float division of
            # two exactly held numbers is (|x| < 10**15 < 2**53)
            nx = x[k:end] / scale
            ny = y[k:end] / scale
            o = op[k:end]
            # each statement draws from the point before it; "+ 0.0" turns -0.0 into 0.0
            px = np.concatenate([[point[0]], nx[:-1]]) + 0.0
            py = np.concatenate([[point[1]], ny[:-1]]) + 0.0
            qx, qy = nx + 0.0, ny + 0.0
            gs.point = (float(nx[-1]), float(ny[-1]))
            self.last_operation = str(int(o[-1]))
            lines = o == 1
            if region is not None:  # Region.append of each Line, as _fast_coord
                if not region.outline:
                    region.outline.append((float(px[0]), float(py[0])))
                region.outline.extend(zip(qx.tolist(), qy.tolist()))
                region.arc_centers.extend([None] * (end - k))
                return end
            flashes = o == 3
            n_lines, n_flashes = int(lines.sum()), int(flashes.sum())
            if not n_lines and not n_flashes:
                return end
            f, kk, idx = ctx[8], ctx[1], ctx[6]
            run = ctx[9]
            if run is None:
                run = ctx[9] = f._run(ctx[5])
            if n_lines:  # f.line for each
                pts = np.empty((n_lines, 2, 2))
                pts[:, 0, 0], pts[:, 0, 1] = kk * px[lines], kk * py[lines]
                pts[:, 1, 0], pts[:, 1, 1] = kk * qx[lines], kk * qy[lines]
                f._flush_xy()
                f.draw_chunks.append(pts.reshape(-1, 2))
                f.n_points += 2 * n_lines
                f.draw_n += [2] * n_lines
                f.draw_ap += [idx] * n_lines
                f.draw_run += [run] * n_lines
                f.draw_line += line[k:end][lines].tolist()
            if n_flashes:  # f.flash for each
                f.flash_xy += np.column_stack([kk * qx[flashes], kk * qy[flashes]]).ravel().tolist()
                f.flash_ap += [idx] * n_flashes
                f.flash_run += [run] * n_flashes
                f.flash_line += line[k:end][flashes].tolist()
            return end

        def parse(self, data, filename=None):
            if not self.fast:
                return super().parse(data, filename=filename)
            # GerberParser.parse with the fast path in front of its regexes (same statements,
            # same order, same line numbers and messages)
            filename = self.filename = filename or "<unknown>"
            regex_cache = [(re.compile(exp), getattr(self, f"_parse_{name}"))
                           for name, exp in self.STATEMENT_REGEXES.items()]
            fast_coord = self._fast_coord
            fast_context = self._fast_context
            fast_full = _FAST_COORD.match
            self._ctx = None
            lineno = self.lineno = 1

            def statement(cmd):
                m = fast_full(cmd)
                if m is not None:
                    ctx = self._ctx
                    if ctx is None:
                        ctx = self._ctx = fast_context() or False
                    if ctx and fast_coord(*m.groups(), ctx):
                        return
                for le_regex, fun in regex_cache:
                    if match := le_regex.match(cmd):
                        try:
                            fun(match)
                        except Exception as e:
                            where = f'{filename}:{self.lineno} "{self._shorten_line()}"'
                            raise SyntaxError(f"{where}: {e}") from e
                        break
                else:
                    msg = f'Unknown statement found: "{self._shorten_line()}", ignoring.'
                    self.warn(msg, UnknownStatementWarning)
                    self.target.comments.append(msg)
                self._ctx = None

            progress, step = getattr(self, "progress", None), 1 << 20
            tick = step if progress is not None else len(data) + 1
            for mt in _SCAN.finditer(data):
                if mt.start() >= tick:  # every megabyte
                    tick += step
                    progress.set(mt.start())
                if mt[1] is not None:  # a run of XnYnD0n
                    lineno = self.lineno = self._fast_run(mt[1], lineno, statement)
                    continue
                op = mt[4]
                if op is not None or mt[11] is not None:  # a fast statement
                    ctx = self._ctx
                    if ctx is None:
                        ctx = self._ctx = fast_context() or False
                    if ctx and (fast_coord(None, mt[2], mt[3], None, None, op, ctx) if op is not None
                                else fast_coord(*mt.group(6, 7, 8, 9, 10, 11), ctx)):
                        ws = mt[5] if op is not None else mt[12]
                        if ws:
                            lineno = self.lineno = lineno + (1 if ws == "\n" else ws.count("\n"))
                        continue
                raw = mt[0]
                cmd = raw.strip().strip("%").rstrip("*")
                if cmd:
                    c = _COMBINED_G.match(cmd)
                    while c:
                        self.line = c[1]
                        statement(c[1])
                        cmd = c[2]
                        c = _COMBINED_G.match(cmd)
                    self.line = cmd
                    statement(cmd)
                lineno = self.lineno = lineno + raw.count("\n")
            self.lineno = 0
            self.line = ""

            self.target.import_settings = self.file_settings
            self.target.unit = self.file_settings.unit
            self.target.file_attrs = self.file_attrs
            self.target.original_path = filename
            if not self.eof_found:
                self.warn("File is missing mandatory M02 EOF marker. File may be truncated.")

    return LineTrackingParser


def _shifted(obj, dx, dy):
    """A copy of a gerbonara object moved by (dx, dy) in its own units (regions' arc centres too)."""
    new = copy.copy(obj)
    if hasattr(obj, "outline"):
        new.outline = [(x + dx, y + dy) for x, y in obj.outline]
        new.arc_centers = [None if a is None else (a[0], (a[1][0] + dx, a[1][1] + dy))
                           if a[1][0] is not None else a for a in obj.arc_centers]
    else:
        new._offset(dx, dy)
    return new
