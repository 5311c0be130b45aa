"""preview.png: the board (copper as placed on the machine) with the planned paths over it.

Working moves are drawn solid and coloured by planned speed when the job is timed; travel is
dashed grey; drill hits are circles.

The moves are rasterised here with numpy into an RGBA image on the pixel grid of the axes, drawn
1:1: at 120 dpi most moves of a large board are shorter than a pixel, and stroking millions of
vector segments with Agg cost seconds. A line is cut into pieces half a pixel long, each adding a
radial kernel to the 3x3 pixels about it, chosen so that summed along a straight line it gives
the pixel's overlap with the line's width (antialiased like Agg; lines side by side add up to
covered pixels, as Agg's union of a path does). Speed classes are painted over each other in
speed order, as the vector drawing did. Copper comes from the layer's primitives (so the dark
area's union is not needed): filled by Agg as one path when it has few points, else rasterised
into the same image by scanline coverage (exact across a row, five rows per pixel, nonzero
rule). Matplotlib draws the axes frame, title, drill circles and text; the ticks, grid and
colorbar are made from a few plain artists placed as matplotlib's axis and colorbar place them
(their Tick objects and layout were most of the cost of a small preview).
``preview_figure(data, raster=False)`` draws moves and copper as vector paths (the old way, kept
to compare against).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..movetable import CUT, DRILL, PRINT, TRAVEL

SPEED_CLASSES = 12
DPI = 120  # outputs.figure_png's; the raster is made for it (another dpi rescales it)
FIGSIZE = (9.0, 7.0)
COPPER_COLOURS = {"copper_top": "#d9a441", "copper_bottom": "#6fa8dc", "other": "#c9b37e"}
COPPER_ALPHA = 0.45
TRAVEL_COLOUR, TRAVEL_LW, TRAVEL_DASH = "0.55", 0.5, (3.0, 3.0)  # pt; dash in line widths, as matplotlib
WORK_LW = 0.9  # pt
UNTIMED_WORK_COLOUR = "#7a1f1f"
SLOT = (0.08, 0.07, 0.98, 0.95)  # figure fractions left, bottom, right, top of the plot's slot
COLORBAR_SLOT_RIGHT = 0.8  # where the slot ends when there is a colorbar (matplotlib's fraction=0.15, pad=0.05)
COLORBAR_BOX = (0.845, 0.158, 0.0275, 0.704)  # left, bottom, width, height (shrink=0.8, aspect=20)
STEP_PX = 0.5  # piece length along a work line (coverage within 8 % of exact, 2 % rms)
TRAVEL_STEP_PX = 0.35  # thinner line: shorter pieces for the same smoothness
COPPER_ROWS = 5  # scanlines per pixel row
COPPER_VECTOR_MAX = 200_000  # points of copper drawn as a path rather than rasterised
COPPER_TOL_PX = 0.3  # such a path keeps a point per this much of its outline
_Q = 32  # sub-pixel positions of a piece in the kernel tables
_CHUNK = 1 << 15  # pieces splatted at a time


# ---------------------------------------------------------------- data


@dataclass
class PreviewData:
    """What preview.png shows, as plain values (small enough to send to another process).

    ``copper`` holds ``(role, geometry, placement)`` (or ``(role, placed geometry)``, or
    ``(role, Rings)``): a shapely geometry or a 1-D array of them (primitives whose union is the
    dark area), placed when drawn. ``start``/``end`` are move ends in machine mm (x and y are
    drawn, as float32). Pickled, the copper goes as Rings and the moves as float32 x, y: the
    drawing starts from exactly those either way, so it is the same picture.
    """

    copper: list
    start: np.ndarray  # (N, 2) or (N, 3) move starts, machine mm
    end: np.ndarray
    kind: np.ndarray  # (N,) move kinds
    speed: np.ndarray | None  # (N,) planned peak speed (mm/s) where the job is timed
    title: str

    def __getstate__(self):
        st = dict(self.__dict__)
        st["copper"] = [(c[0], copper_rings(*c[1:])) for c in self.copper]
        st["start"], st["end"] = _xy32(self.start), _xy32(self.end)
        st["kind"] = np.asarray(self.kind, dtype=np.int8)
        if self.speed is not None:
            st["speed"] = np.asarray(self.speed, dtype=np.float32)
        return st

    def __setstate__(self, st):
        self.__dict__.update(st)


def _xy32(a) -> np.ndarray:
    """x, y of move ends as float32 (what is drawn: 1e-4 px at a metre)."""
    a = np.asarray(a)
    if a.ndim != 2:
        return np.zeros((0, 2), np.float32)
    if a.dtype == np.float32 and a.shape[1] == 2 and a.flags.c_contiguous:
        return a
    out = np.empty((len(a), 2), np.float32)
    out[:, 0] = a[:, 0]
    out[:, 1] = a[:, 1]
    return out


def preview_data(job) -> PreviewData:
    """The preview of a Job: copper with the job's placement, moves, planned speeds. Nothing is
    computed here (it runs before the drawing is handed to another process): a layer's copper is
    its primitives (``Layer.dark_runs``) when no run is clear, else its dark area."""
    from ..board.layer import Layer

    copper = []
    for lj in job.layers:
        src = lj.source
        if not isinstance(src, Layer) or src.kind != "gerber" or src.role == "outline":
            continue
        if not src.has_clear:
            parts = [np.asarray(g, dtype=object).reshape(-1) for _, g in src.dark_runs]
            geoms = np.concatenate(parts) if len(parts) > 1 else parts[0] if parts else ()
            if not len(geoms):
                continue
        else:
            geoms = src.dark
            if geoms.is_empty:
                continue
        copper.append((src.role, geoms, lj.placement))
    mv, plan = job.moves, job.plan
    speed = np.asarray(plan.v_peak) if plan is not None and len(plan.v_peak) == len(mv) else None
    title = f"{len(mv)} moves"
    if plan is not None:
        title += f", cycle time {plan.cycle_time:.2f} s ({job.options.profile})"
    return PreviewData(copper, np.asarray(mv.start), np.asarray(mv.end), np.asarray(mv.kind), speed, title)


@dataclass
class Rings:
    """Polygon rings as one coordinate array: ``xy`` (M, 2) file mm, closed rings one after
    another, ring i being ``xy[start[i]:start[i+1]]``; ``sign`` (R,) +1/-1 so that each ring's
    winding times its sign is +1 inside a polygon and -1 inside a hole (whatever orientation the
    geometry came in), so the nonzero rule fills the union of overlapping primitives. On the
    machine x is ``mirror * x + offset[0]``, y is ``y + offset[1]`` (a ``Placement``)."""

    xy: np.ndarray
    start: np.ndarray
    sign: np.ndarray
    mirror: float = 1.0
    offset: tuple = (0.0, 0.0)

    @property
    def is_empty(self) -> bool:
        return len(self.xy) == 0

    def placed_xy(self) -> np.ndarray:
        xy = self.xy.copy()
        xy[:, 0] = self.mirror * xy[:, 0] + self.offset[0]
        xy[:, 1] += self.offset[1]
        return xy


def _polygons(geom) -> np.ndarray:
    """The polygons of a geometry or an array of them (collections taken apart; only the
    multi-part ones, as taking a polygon apart copies it)."""
    import shapely

    g = np.asarray(geom, dtype=object).reshape(-1)
    for _ in range(4):
        tid = shapely.get_type_id(g)
        multi = tid >= 4
        if not multi.any():
            break
        g = np.concatenate([g[~multi], shapely.get_parts(g[multi])])
    return g[shapely.get_type_id(g) == 3]


def copper_rings(geom, placement=None) -> Rings:
    """The Rings of a geometry or an array of them (polygonal parts; ``placement`` a
    ``Placement`` or None)."""
    if isinstance(geom, Rings):
        return geom
    import shapely

    g = _polygons(geom)
    holed = shapely.get_num_interior_rings(g) > 0
    if holed.any():
        # only polygons with holes are split into rings (a copy each); the rest are one ring
        rings, poly = shapely.get_rings(g[holed], return_index=True)
        parts = [g[~holed], rings]
        exterior = np.r_[np.ones(int((~holed).sum()), dtype=bool), True, poly[1:] != poly[:-1]]
    else:
        parts, exterior = [g], np.ones(len(g), dtype=bool)
    xy = np.concatenate([shapely.get_coordinates(p) for p in parts])
    counts = np.concatenate([shapely.get_num_coordinates(p) for p in parts]).astype(np.int64)
    if not counts.all():  # empty rings: no points, no edges
        exterior, counts = exterior[counts > 0], counts[counts > 0]
    start = np.r_[0, np.cumsum(counts)]
    sign = np.ones(len(counts), np.int8)
    if len(xy) > 1:
        # twice each ring's signed area (shoelace over consecutive points; a ring repeats its
        # first point last), the pair across each boundary left out; about the first point for
        # precision (column by column: numpy reduces and broadcasts (M, 2) arrays slowly)
        x = xy[:, 0] - xy[0, 0]
        y = xy[:, 1] - xy[0, 1]
        cross = x[:-1] * y[1:]
        cross -= x[1:] * y[:-1]
        cross[start[1:-1] - 1] = 0.0
        area2 = np.add.reduceat(np.r_[cross, 0.0], start[:-1])
        sign = np.where((area2 > 0) == exterior, 1, -1).astype(np.int8)
    mirror, offset = 1.0, (0.0, 0.0)
    if placement is not None:
        mirror = -1.0 if placement.mirror_x else 1.0
        offset = (float(placement.offset_mm[0]), float(placement.offset_mm[1]))
    return Rings(xy, start, sign, mirror, offset)


# ---------------------------------------------------------------- raster


class Grid:
    """Machine mm to the pixels of the axes: column u = (x - x0) k, row v = (y1 - y) k; pixel
    (i, j) covers u in [i, i+1), v in [j, j+1) (rows from the top)."""

    def __init__(self, x0, y1, k, w, h):
        self.x0, self.y1, self.k, self.w, self.h = float(x0), float(y1), float(k), int(w), int(h)

    def uv32(self, xy):
        """u, v of float32 points, in float32 (the same numbers whether or not they were sent)."""
        f = np.float32
        u = xy[:, 0] - f(self.x0)
        u *= f(self.k)
        v = f(self.y1) - xy[:, 1]
        v *= f(self.k)
        return u, v


def fill_coverage(rings: Rings, grid: Grid, rows: int = COPPER_ROWS) -> np.ndarray:
    """(h * w,) float32 fraction of each pixel inside the rings (nonzero rule with ``sign``),
    rows from the top.

    Each edge is cut at the centres of ``rows`` scanlines per pixel row; a crossing at column u
    adds its winding to every pixel right of u, split by area in the pixel it falls in, so a
    running sum along the scanline is the exact covered fraction across it."""
    h, w = grid.h, grid.w
    out = np.zeros(h * w, np.float32)
    if rings.is_empty or h == 0 or w == 0:
        return out
    k = grid.k
    m = len(rings.xy)
    # float32 from here (1e-4 px at a metre): half the memory traffic of float64
    u = np.empty(m, np.float32)
    np.multiply(rings.xy[:, 0], rings.mirror * k, out=u, casting="same_kind")
    u += np.float32((rings.offset[0] - grid.x0) * k)
    v = np.empty(m, np.float32)
    np.multiply(rings.xy[:, 1], -k, out=v, casting="same_kind")
    v += np.float32((grid.y1 - rings.offset[1]) * k)
    kv = np.ceil(v * np.float32(rows) - np.float32(0.5))  # scanlines above each point (centres at (r + 1/2) / rows)
    np.clip(kv, 0, h * rows, out=kv)  # rows outside the image count as its edge: no crossings there
    kv = kv.astype(np.int32)
    n = kv[1:] - kv[:-1]
    np.abs(n, out=n)  # crossings of edge a -> a + 1
    n[rings.start[1:-1] - 1] = 0  # not from one ring's last point to the next ring's first
    a = np.flatnonzero(n)
    n = n[a]
    lo = np.minimum(kv[:-1], kv[1:])[a]
    b = a + 1
    ua, va = u[a], v[a]
    dv = v[b] - va
    # winding: +1 where a ring of positive sign goes down the image (v up is y down), flipped
    # again by a mirror
    if (rings.sign == rings.sign[0]).all():  # as the rings of one kind of primitive come
        sgn = np.float32(rings.sign[0] * rings.mirror)
    else:
        sgn = (np.repeat(rings.sign, np.diff(rings.start))[a] * rings.mirror).astype(np.float32)
    wind = np.where(dv > 0, sgn, -sgn).astype(np.float32, copy=False)
    slope = (u[b] - ua) / dv
    # one crossing per (edge, scanline)
    # the edge of each crossing by a running sum of marks (cheaper than np.repeat), its scanline
    # the edge's first plus its place among the edge's crossings
    off = np.cumsum(n) - n
    total = int(off[-1] + n[-1])
    e = np.zeros(total, np.int32)
    e[off[1:]] = 1
    np.cumsum(e, out=e)
    r = (lo - off)[e]
    r += np.arange(total, dtype=np.int32)
    uc = r.astype(np.float32)  # (int32 with a float32 would be float64)
    uc += 0.5
    uc *= 1.0 / rows
    uc -= va[e]
    uc *= slope[e]
    uc += ua[e]
    np.clip(uc, 0.0, w, out=uc)  # left of the image: all of the row; right: none of it
    colf = np.floor(uc)
    f = uc - colf  # float32 (uc - an int32 would be float64, and add.at slow on mixed types)
    we = wind[e]
    stride = w + 2
    idx = r.astype(np.intp)
    idx *= stride
    idx += colf.astype(np.int32)
    acc = np.zeros(h * rows * stride, np.float32)
    np.add.at(acc, idx, we * (1.0 - f))
    np.add.at(acc, idx + 1, we * f)
    cov = np.cumsum(acc.reshape(h * rows, stride)[:, :w], axis=1)
    np.clip(cov, 0.0, 1.0, out=cov)
    cov = cov.reshape(h, rows, w)
    o = out.reshape(h, w)
    np.copyto(o, cov[:, 0])
    for j in range(1, rows):  # (a sum over a middle axis of 5 is slower than 4 adds)
        o += cov[:, j]
    out *= np.float32(1.0 / rows)
    return out


def _abel_kernel(r, half_width: float):
    """The radial kernel whose integral along a straight line at distance d from its centre is
    A(d) = |[d - hw, d + hw] n [-1/2, 1/2]|, a pixel's overlap with a line of width 2 hw whose
    centreline passes d from the pixel's centre (inverse Abel transform: A falls with slope -1
    from |hw - 1/2| to hw + 1/2, so g(r) = (acosh(hi / r) - acosh(max(r, lo) / r)) / pi)."""
    r = np.maximum(r, 1e-9)
    hi, lo = half_width + 0.5, abs(half_width - 0.5)
    g = np.arccosh(np.maximum(hi / r, 1.0)) - np.arccosh(np.maximum(np.maximum(r, lo) / r, 1.0))
    return np.where(r < hi, g, 0.0) / np.pi


_TABLES: dict = {}


def _table(half_width: float, step: float) -> np.ndarray:
    """(9, Q*Q) float32: what a piece of line ``step`` long adds to the 3x3 pixels about it
    (offsets row-major, -1..1), for each of Q*Q positions of the piece in its pixel (the kernel
    reaches hw + 1/2 < 1.5 px, so 3x3 holds it)."""
    key = (half_width, step)
    t = _TABLES.get(key)
    if t is None:
        c = (np.arange(_Q) + 0.5) / _Q
        fu, fv = np.meshgrid(c, c)  # [qv, qu]
        t = np.empty((9, _Q * _Q), np.float32)
        for k, (dj, di) in enumerate((dj, di) for dj in (-1, 0, 1) for di in (-1, 0, 1)):
            t[k] = step * _abel_kernel(np.hypot(di + 0.5 - fu, dj + 0.5 - fv), half_width).ravel()
        _TABLES[key] = t
    return t


def joins(st: np.ndarray, en: np.ndarray) -> np.ndarray:
    """(N - 1,) bool: move i + 1 starts where move i ended (float32 (N, 2) x, y: a point's two
    floats compared as one 64-bit word)."""
    if len(st) < 2:
        return np.zeros(0, dtype=bool)
    return st[1:].view(np.int64)[:, 0] == en[:-1].view(np.int64)[:, 0]


def line_pieces(su, sv, eu, ev, step: float, drawn=None, dash=None, joined=None):
    """Centres of pieces ``step`` long along the segments (pixel coordinates, float32), and the
    segment of each. The pieces tile the segments as one path (centres at (m + 1/2) step of its
    arc length, so a segment shorter than a piece gets one only now and then, and no run is
    thinned or thickened where segments join); a run whose pieces all fell elsewhere (shorter
    than a piece) gets one at its start. ``drawn`` (mask) leaves other segments out; ``dash``
    (on, off) keeps the pieces in the "on" part of the pattern; ``joined`` (N - 1 bools, else
    from the coordinates) says where a segment continues the one before."""
    n = len(su)
    if n == 0:
        return np.zeros(0, np.float32), np.zeros(0, np.float32), np.zeros(0, np.intp)
    du = eu - su
    dv = ev - sv
    L = du * du
    L += dv * dv
    np.sqrt(L, out=L)
    if drawn is not None:
        L *= drawn
    S = np.cumsum(L, dtype=np.float64)  # arc length at each segment's end
    mk = S * (1.0 / step)
    mk += 0.5
    mki = mk.astype(np.int32)  # pieces centred at or before it (floor of a positive number)
    del mk
    total = int(mki[-1])
    cnt = np.empty(n, np.int32)
    cnt[0] = mki[0]
    np.subtract(mki[1:], mki[:-1], out=cnt[1:])
    # the segment of each piece (pieces are numbered along the path): k, its place among the
    # segments with pieces, is a running sum of marks at their first pieces
    has = np.flatnonzero(cnt > 0)
    k = np.zeros(total, np.intp)
    if len(has):
        k[(mki[has[1:]] - cnt[has[1:]]).astype(np.intp)] = 1
        np.cumsum(k, out=k)
    seg = has[k]
    arc = np.arange(total, dtype=np.float64)
    arc += 0.5
    arc *= step
    # a piece at arc length a of segment i is at start_i + (a - S0_i) dir_i: per segment, the
    # point at arc 0 and the direction (float64: the arc is up to ~1e6 px), then one
    # multiply-add per piece
    hl = L[has].astype(np.float64)
    dir_u, dir_v = du[has] / hl, dv[has] / hl
    s0 = S[has] - hl
    base_u = su[has] - s0 * dir_u
    base_v = sv[has] - s0 * dir_v
    pu = (base_u[k] + arc * dir_u[k]).astype(np.float32)
    pv = (base_v[k] + arc * dir_v[k]).astype(np.float32)
    if dash is not None:
        on = np.mod(arc, dash[0] + dash[1]) < dash[0]
        pu, pv, seg = pu[on], pv[on], seg[on]
    # runs with no piece: a run starts where a drawn segment does not continue the one before
    if joined is None:
        joined = (su[1:] == eu[:-1]) & (sv[1:] == ev[:-1])
    if drawn is not None:
        cont = drawn[:-1] & joined
        cont &= drawn[1:]
    else:
        cont = joined
    brk = np.empty(n, dtype=bool)
    brk[0] = True if drawn is None else drawn[0]
    np.logical_not(cont, out=brk[1:])
    if drawn is not None:
        brk[1:] &= drawn[1:]
    first = np.flatnonzero(brk)
    if len(first):
        last = np.r_[first[1:], n] - 1  # a run ends at most where the next begins
        before = np.where(first > 0, mki[np.maximum(first - 1, 0)], 0)
        length = S[last] - (S[first] - L[first])
        bare = first[(mki[last] == before) & (length > 0)]
        if len(bare):
            # (appended; the pieces are long, their order does not matter)
            pu, pv, seg = np.concatenate([pu, su[bare]]), np.concatenate([pv, sv[bare]]), np.concatenate([seg, bare])
    return pu, pv, seg


def splat(buf: np.ndarray, layer, u, v, half_width: float, step: float, grid: Grid) -> None:
    """Add the coverage of line pieces centred at (u, v) into ``buf`` ((layers, h + 2, w + 2)
    float32, a pixel of margin), on ``layer`` (one, or one per piece)."""
    w2, h2 = grid.w + 2, grid.h + 2
    ok = (u > -1.0) & (u < grid.w + 1.0) & (v > -1.0) & (v < grid.h + 1.0)
    if not ok.all():
        u, v = u[ok], v[ok]
        if not np.isscalar(layer):
            layer = layer[ok]
    if not len(u):
        return
    uu, vv = u + 1.0, v + 1.0  # into the padded image
    iu, iv = uu.astype(np.int32), vv.astype(np.int32)
    code = ((vv - iv) * _Q).astype(np.int32)
    code *= _Q
    code += ((uu - iu) * _Q).astype(np.int32)
    np.clip(code, 0, _Q * _Q - 1, out=code)
    base = (iv + np.asarray(layer, dtype=np.int32) * h2).astype(np.intp)
    base *= w2
    base += iu
    flat = buf.reshape(-1)
    tab = _table(half_width, step)
    offsets = [dj * w2 + di for dj in (-1, 0, 1) for di in (-1, 0, 1)]
    # the nine neighbours of a chunk of pieces at a time: pieces come along the paths, so a
    # chunk's pixels stay in the cache (the buffer, a plane per speed class, does not)
    idx = np.empty(min(len(base), _CHUNK), np.intp)
    val = np.empty(len(idx), np.float32)
    for i in range(0, len(base), _CHUNK):
        bi, ci = base[i:i + _CHUNK], code[i:i + _CHUNK]
        m = len(bi)
        for j in range(9):
            np.add(bi, offsets[j], out=idx[:m])
            np.take(tab[j], ci, out=val[:m])
            np.add.at(flat, idx[:m], val[:m])


def composite(layers: list, p: int) -> np.ndarray:
    """(P, 4) uint8 straight RGBA of ``layers`` painted bottom to top, each ``(alpha, rgb)``:
    alpha a (P,) float32 array (clipped to [0, 1] here, in place), rgb 3 floats. Painting "over"
    layer by layer in premultiplied colour; a layer is painted where it is not zero only (a
    slow speed class covers a small part of the board), densely when it covers much of it."""
    out = np.zeros((4, p), np.float32)
    for a, rgb in layers:
        c = np.append(np.asarray(rgb, np.float32), np.float32(1.0))[:, None]
        count = np.count_nonzero(a)  # (much cheaper than finding them)
        if count > p // 4:
            np.minimum(a, 1.0, out=a)
            keep = np.subtract(1.0, a, dtype=np.float32)
            for ch in range(4):  # (channel by channel: no (4, P) temporaries)
                o = out[ch]
                o *= keep
                if c[ch, 0]:
                    o += c[ch, 0] * a
        elif count:
            nz = np.flatnonzero(a)
            al = np.minimum(a[nz], 1.0)
            o = out[:, nz]
            o *= 1.0 - al
            o += c * al
            out[:, nz] = o
    opacity = out[3]
    scale = np.divide(255.0, opacity, out=np.zeros_like(opacity), where=opacity > 1e-6)
    img = np.empty((p, 4), np.uint8)
    for ch in range(3):
        x = out[ch]
        x *= scale
        x += 0.5
        np.clip(x, 0, 255, out=x)
        img[:, ch] = x
    opacity *= 255.0
    opacity += 0.5
    img[:, 3] = opacity
    return img


def _rgb(colour) -> np.ndarray:
    from matplotlib.colors import to_rgb

    return np.array(to_rgb(colour), dtype=np.float32)


@dataclass
class Lines:
    """What the raster draws of the moves: travel (mask) dashed, and the work moves (mask) in
    ``colours`` by ``layer`` (index into colours, per move)."""

    travel: np.ndarray
    work: np.ndarray
    layer: np.ndarray | None
    colours: list


def raster_image(copper: list, st: np.ndarray, en: np.ndarray, grid: Grid, lines: Lines) -> np.ndarray:
    """(h, w, 4) uint8 RGBA (straight alpha, first row at the top) of ``copper`` ((role, Rings)),
    the travel and the work moves (in that order, bottom to top; work classes in order);
    ``st``, ``en`` the moves' float32 x, y."""
    h, w = grid.h, grid.w
    h2, w2 = h + 2, w + 2  # the line planes have a pixel of margin; so has the composite
    n_work = len(lines.colours)
    layers = []
    for role, rings in copper:
        cov = np.zeros((h2, w2), np.float32)
        cov[1:-1, 1:-1] = fill_coverage(rings, grid).reshape(h, w)
        cov *= np.float32(COPPER_ALPHA)
        layers.append((cov.reshape(-1), _rgb(COPPER_COLOURS.get(role, COPPER_COLOURS["other"]))))
    px_per_pt = DPI / 72.0
    buf = np.zeros((1 + n_work, h2, w2), np.float32)
    if lines.travel.any():
        t = np.flatnonzero(lines.travel)
        su, sv = grid.uv32(st[t])
        eu, ev = grid.uv32(en[t])
        dash = tuple(d * TRAVEL_LW * px_per_pt for d in TRAVEL_DASH)
        pu, pv, _ = line_pieces(su, sv, eu, ev, TRAVEL_STEP_PX, dash=dash, joined=joins(st[t], en[t]))
        splat(buf, 0, pu, pv, TRAVEL_LW * px_per_pt / 2, TRAVEL_STEP_PX, grid)
    if n_work:
        # every move at once (the others count as no length): no per-class copies of the moves
        su, sv = grid.uv32(st)
        eu, ev = grid.uv32(en)
        pu, pv, seg = line_pieces(su, sv, eu, ev, STEP_PX, drawn=lines.work, joined=joins(st, en))
        layer = 1 + (lines.layer[seg] if lines.layer is not None else 0)
        splat(buf, layer, pu, pv, WORK_LW * px_per_pt / 2, STEP_PX, grid)
    planes = buf.reshape(1 + n_work, -1)
    layers.append((planes[0], _rgb(TRAVEL_COLOUR)))
    layers += [(planes[1 + i], _rgb(c)) for i, c in enumerate(lines.colours)]
    return composite(layers, h2 * w2).reshape(h2, w2, 4)[1:-1, 1:-1]


_PIXELS_CLASS = None


def _pixels(img, bbox, zorder: float):
    """An artist drawing the RGBA ``img`` (first row at the top) 1:1 onto the screen's pixels of
    ``bbox`` (display coordinates, e.g. an axes' box; an AxesImage would resample it, which
    costs about as much as making it). At another dpi than the raster's it is scaled to the box
    by nearest pixel."""
    global _PIXELS_CLASS
    if _PIXELS_CLASS is None:
        from matplotlib.artist import Artist

        class Pixels(Artist):
            def __init__(self, img, bbox):
                super().__init__()
                self.img, self.box = img, bbox
                self.set_in_layout(False)

            def draw(self, renderer):
                if not self.get_visible():
                    return
                bb = self.box
                x0, y0 = int(round(bb.x0)), int(round(bb.y0))
                w, h = int(round(bb.x1)) - x0, int(round(bb.y1)) - y0
                im = self.img
                if (h, w) != im.shape[:2] and h > 0 and w > 0:
                    rows = np.minimum(((np.arange(h) + 0.5) * im.shape[0] / h).astype(np.intp), im.shape[0] - 1)
                    cols = np.minimum(((np.arange(w) + 0.5) * im.shape[1] / w).astype(np.intp), im.shape[1] - 1)
                    im = im[rows][:, cols]
                gc = renderer.new_gc()
                gc.set_clip_rectangle(bb)
                renderer.draw_image(gc, x0, y0, np.ascontiguousarray(im[::-1]))  # Agg: first row at the bottom
                gc.restore()
                self.stale = False

        _PIXELS_CLASS = Pixels
    a = _PIXELS_CLASS(img, bbox)
    a.set_zorder(zorder)
    return a


def _text_size(renderer, text: str, prop):
    """(width, height, descent) px of ``text`` as the Text drawn with ``renderer`` lays it out,
    through matplotlib's per-renderer metrics cache (so the drawing finds it there)."""
    from matplotlib import text as mtext

    cached = getattr(mtext, "_get_text_metrics_with_cache", None)
    if cached is not None:
        return cached(renderer, text, prop, False, renderer.dpi)
    return renderer.get_text_width_height_descent(text, prop, ismath=False)


def _colorbar(fig, cmap, top: float, label: str) -> None:
    """A vertical colorbar of ``cmap`` from 0 to ``top`` at COLORBAR_BOX, drawn as matplotlib's
    (256 colour steps, black outline, ticks out on the right where its locator and formatter put
    them, the label beyond the tick labels) from a handful of figure-level artists: a colorbar
    axes with its ticks costs about as much to set up and draw as the main axes."""
    import matplotlib as mpl
    from matplotlib.font_manager import FontProperties
    from matplotlib.lines import Line2D
    from matplotlib.patches import Rectangle
    from matplotlib.ticker import MaxNLocator, ScalarFormatter
    from matplotlib.transforms import Bbox, ScaledTranslation, TransformedBbox

    rc = mpl.rcParams
    l, b, w, h = COLORBAR_BOX
    n = cmap.N
    colours = (cmap(np.arange(n)) * 255 + 0.5).astype(np.uint8)
    hpx = max(1, int(round(h * FIGSIZE[1] * DPI)))
    level = np.minimum(((hpx - np.arange(hpx) - 0.5) * n / hpx).astype(np.intp), n - 1)  # top row: top colour
    img = np.ascontiguousarray(np.broadcast_to(colours[level][:, None, :], (hpx, max(1, int(round(w * FIGSIZE[0] * DPI))), 4)))
    fig.add_artist(_pixels(img, TransformedBbox(Bbox.from_bounds(l, b, w, h), fig.transFigure), 1))
    fig.add_artist(Rectangle((l, b), w, h, transform=fig.transFigure, fill=False, lw=rc["axes.linewidth"],
                             ec=rc["axes.edgecolor"], zorder=2))
    # ticks as the colorbar's AutoLocator puts them: at most 9 bins, 2 label heights apart
    length_pt = h * FIGSIZE[1] * 72
    size = FontProperties(size=rc["ytick.labelsize"]).get_size_in_points()
    nbins = max(min(int(np.floor(length_pt / (2 * size))), 9), 1)
    locs = MaxNLocator(nbins=nbins, steps=[1, 2, 2.5, 5, 10]).tick_values(0.0, top)
    locs = locs[(locs >= -1e-10 * top) & (locs <= top * (1 + 1e-10))]
    fmt = ScalarFormatter()
    fmt.create_dummy_axis()
    fmt.axis.set_view_interval(0.0, top)
    fmt.axis.set_data_interval(0.0, top)
    texts = fmt.format_ticks(locs)
    ys = b + h * locs / top
    fig.add_artist(Line2D(np.full(len(ys), l + w), ys, transform=fig.transFigure, ls="none",
                          marker=mpl.markers.TICKRIGHT, ms=rc["ytick.major.size"], mew=rc["ytick.major.width"],
                          color=rc["ytick.color"], zorder=2.5))
    gap = (rc["ytick.major.size"] + rc["ytick.major.pad"]) / 72
    shift = fig.transFigure + ScaledTranslation(gap, 0, fig.dpi_scale_trans)
    prop = FontProperties(size=rc["ytick.labelsize"])
    renderer = fig.canvas.get_renderer()  # the one savefig draws with (text metrics are cached)
    width = 0.0
    for y, t in zip(ys, texts):
        fig.text(l + w, y, t, transform=shift, ha="left", va="center_baseline", fontproperties=prop,
                 color=rc["ytick.labelcolor"] if rc["ytick.labelcolor"] != "inherit" else rc["ytick.color"])
        width = max(width, _text_size(renderer, t, prop)[0])
    off = gap + width / fig.dpi + rc["axes.labelpad"] / 72
    fig.text(l + w, b + h / 2, label, rotation=90, rotation_mode="anchor", ha="center", va="top",
             transform=fig.transFigure + ScaledTranslation(off, 0, fig.dpi_scale_trans),
             fontsize=rc["axes.labelsize"])
    if fmt.get_offset():
        fig.text(l + w, b + h, fmt.get_offset(), ha="left", va="bottom", transform=fig.transFigure,
                 fontproperties=prop)


def _auto_ticks(lo: float, hi: float, length_px: float, size_pt: float, per_label: float):
    """(locations, their labels, which are within the view, the offset text): what an axis with
    matplotlib's AutoLocator and ScalarFormatter puts on [lo, hi] drawn ``length_px`` long (at
    most 9 bins, a label taking ``per_label`` times its font size; the formatter sees all the
    locator's locations, as the axis's does)."""
    from matplotlib.ticker import MaxNLocator, ScalarFormatter

    nbins = max(min(int(np.floor(length_px / DPI * 72 / (size_pt * per_label))), 9), 1)
    locs = MaxNLocator(nbins=nbins, steps=[1, 2, 2.5, 5, 10]).tick_values(lo, hi)
    fmt = ScalarFormatter()
    fmt.create_dummy_axis()
    fmt.axis.set_view_interval(lo, hi)
    fmt.axis.set_data_interval(lo, hi)
    texts = fmt.format_ticks(locs)
    tol = (hi - lo) * 1e-10  # Axis draws the ticks within the view, so
    return locs, texts, (locs >= lo - tol) & (locs <= hi + tol), fmt.get_offset()


def _axes_ticks(fig, ax, xl, yl, box) -> None:
    """The main axes' ticks, tick labels, grid and axis label positions as matplotlib's axes
    draws them (AutoLocator, ScalarFormatter, ticks out, labels a pad beyond the tick labels),
    from one tick line, one grid line and a text per label per axis: making the Tick objects
    and laying out their boxes each draw is most of the cost of a small preview."""
    import matplotlib as mpl
    from matplotlib.font_manager import FontProperties
    from matplotlib.lines import Line2D

    rc = mpl.rcParams
    renderer = fig.canvas.get_renderer()  # the one savefig draws with (text metrics are cached)
    _, _, w, h = box
    px = DPI / 72.0
    ax.set_xticks([])
    ax.set_yticks([])
    far = {}
    for name, lim, length, per in (("x", xl, w, 3.0), ("y", yl, h, 2.0)):
        prop = FontProperties(size=rc[f"{name}tick.labelsize"])
        locs, texts, shown, offset = _auto_ticks(lim[0], lim[1], length, prop.get_size_in_points(), per)
        locs, texts = locs[shown], [t for t, s in zip(texts, shown) if s]
        pad = rc[f"{name}tick.major.size"] + rc[f"{name}tick.major.pad"]  # ticks out
        colour = rc[f"{name}tick.color"]
        label_colour = rc[f"{name}tick.labelcolor"]
        label_colour = colour if label_colour == "inherit" else label_colour
        if name == "x":
            trans, va, ha = ax.get_xaxis_text1_transform(pad)
            tick = dict(xdata=locs, ydata=np.zeros(len(locs)), transform=ax.get_xaxis_transform("tick1"),
                        marker=mpl.markers.TICKDOWN)
            grid = (np.repeat(locs, 3), np.tile([0.0, 1.0, np.nan], len(locs)), ax.get_xaxis_transform("grid"))
        else:
            trans, va, ha = ax.get_yaxis_text1_transform(pad)
            tick = dict(xdata=np.zeros(len(locs)), ydata=locs, transform=ax.get_yaxis_transform("tick1"),
                        marker=mpl.markers.TICKLEFT)
            grid = (np.tile([0.0, 1.0, np.nan], len(locs)), np.repeat(locs, 3), ax.get_yaxis_transform("grid"))
        marks = Line2D(ls="none", ms=rc[f"{name}tick.major.size"], mew=rc[f"{name}tick.major.width"],
                       color=colour, zorder=0.5, **tick)
        ax.add_artist(marks)
        marks.set_clip_on(False)
        gx, gy, gt = grid
        ax.add_artist(Line2D(gx, gy, transform=gt, color=rc["grid.color"], ls=rc["grid.linestyle"], lw=0.3,
                             alpha=0.5, zorder=0.5))
        # the labels' boxes as the axis measures them (the metrics stay cached for the drawing)
        spine = ax.spines["bottom" if name == "x" else "left"].get_window_extent(renderer)
        edge = spine.y0 if name == "x" else spine.x0
        for loc, t in zip(locs, texts):
            xy = (loc, 0.0) if name == "x" else (0.0, loc)
            ext = ax.text(*xy, t, transform=trans, va=va, ha=ha, fontproperties=prop,
                          color=label_colour).get_window_extent(renderer)
            edge = min(edge, ext.y0 if name == "x" else ext.x0)
        far[name] = edge
        if offset:
            at = (1.0, 0.0) if name == "x" else (0.0, 1.0)
            ax.text(*at, offset, transform=ax.transAxes, fontproperties=prop, color=label_colour,
                    va="top" if name == "x" else "bottom", ha="right" if name == "x" else "left")
    # the axis labels a label pad beyond the tick labels and the spine (Axis's own placement,
    # fixed here rather than measured again at each draw)
    lab = rc["axes.labelpad"] * px
    bb = ax.bbox
    ax.xaxis.set_label_coords(0.5, (far["x"] - lab - bb.y0) / bb.height)
    ax.yaxis.set_label_coords((far["y"] - lab - bb.x0) / bb.width, 0.5)


# ---------------------------------------------------------------- vector (kept to compare)


def _polyline(start, end):
    """x and y of segments as one NaN-separated polyline (one matplotlib line for them all):
    a segment that starts where the one before it ended continues its run, so a path of many
    moves is one run of points, not three points (two ends and a NaN) per move."""
    n = len(start)
    if n == 0:
        return np.zeros(0), np.zeros(0)
    brk = np.ones(n, dtype=bool)  # segment i starts a new run
    brk[1:] = np.any(start[1:, :2] != end[:-1, :2], axis=1)
    counts = 1 + 2 * brk.astype(np.int64)  # its end; where it breaks also a NaN and its start
    counts[0] -= 1  # no NaN before the first run
    last = np.cumsum(counts) - 1  # where each segment's end goes
    xy = np.full((int(last[-1]) + 1, 2), np.nan)
    xy[last] = end[:, :2]
    b = np.flatnonzero(brk)
    xy[last[b] - 1] = start[b, :2]
    return xy[:, 0], xy[:, 1]


def _compound_path(rings: Rings, tol: float = 0.0):
    """Every ring in one matplotlib path (placed), each turned so that it winds +1 inside a
    polygon and -1 inside a hole: Agg's nonzero fill then paints the union of overlapping
    primitives. With ``tol`` (mm) a ring keeps one point per ``tol`` of its length (and its
    first and last): the outline moves by at most tol / 2, and Agg has fewer edges to fill
    (flattened arcs are a tenth of a pixel a chord at the preview's scale)."""
    from matplotlib.path import Path as MplPath

    if rings.is_empty:
        return None
    xy, start = rings.placed_xy(), rings.start
    if tol > 0 and len(xy) > 2:
        d = np.hypot(xy[1:, 0] - xy[:-1, 0], xy[1:, 1] - xy[:-1, 1])
        bucket = np.floor(np.r_[0.0, np.cumsum(d)] / tol)
        keep = np.ones(len(xy), dtype=bool)
        keep[1:] = bucket[1:] != bucket[:-1]
        keep[start[:-1]] = True
        keep[start[1:] - 1] = True
        if not keep.all():
            idx = np.flatnonzero(keep)
            xy = xy[idx]
            start = np.searchsorted(idx, start)
    counts = np.diff(start)
    ring = np.repeat(np.arange(len(counts)), counts)
    # the rings to reverse: those against the others' sense (all holes one way, shells the other)
    flip = (rings.sign < 0)[ring] if (rings.sign < 0).sum() * 2 < len(rings.sign) else (rings.sign > 0)[ring]
    if flip.any():
        i = np.arange(len(xy))
        xy = xy[np.where(flip, start[ring] + start[ring + 1] - 1 - i, i)]
    codes = np.full(len(xy), MplPath.LINETO, dtype=MplPath.code_type)
    codes[start[:-1]] = MplPath.MOVETO
    codes[start[1:] - 1] = MplPath.CLOSEPOLY
    return MplPath(xy, codes)


def _copper_patch(ax, role: str, rings: Rings, tol: float = 0.0) -> None:
    from matplotlib.patches import PathPatch

    path = _compound_path(rings, tol)
    if path is not None:
        # add_artist, not add_patch: the limits are set, and add_patch's limit update walks
        # every vertex in Python
        ax.add_artist(PathPatch(path, facecolor=COPPER_COLOURS.get(role, COPPER_COLOURS["other"]),
                                edgecolor="none", alpha=COPPER_ALPHA, zorder=1))


def _draw_vector(ax, copper, st, en, lines: Lines) -> None:
    for role, rings in copper:
        _copper_patch(ax, role, rings)
    ax.plot(*_polyline(st[lines.travel], en[lines.travel]), color=TRAVEL_COLOUR, lw=TRAVEL_LW,
            ls=(0, TRAVEL_DASH), zorder=2)
    for i, c in enumerate(lines.colours):
        sel = lines.work & (lines.layer == i) if lines.layer is not None else lines.work
        ax.plot(*_polyline(st[sel], en[sel]), color=c, lw=WORK_LW, zorder=3)


# ---------------------------------------------------------------- figure


def speed_class(speed, top: float) -> np.ndarray:
    """int8 class of each speed: SPEED_CLASSES equal bins from 0 to ``top``, class
    floor(SPEED_CLASSES v / top), the top speed in the last."""
    cls = np.multiply(speed, SPEED_CLASSES / top, dtype=np.float32)
    np.floor(cls, out=cls)
    np.clip(cls, 0, SPEED_CLASSES - 1, out=cls)
    return cls.astype(np.int8)


def _bounds(data, st, en):
    """(lo, hi) x, y of the moves (float32 ``st``, ``en``), else of the copper, else the unit
    square."""
    if len(st):
        # by column: numpy's reduction of an (N, 2) array along N is 25 times slower
        lo = np.array([min(st[:, i].min(), en[:, i].min()) for i in (0, 1)], dtype=np.float64)
        hi = np.array([max(st[:, i].max(), en[:, i].max()) for i in (0, 1)], dtype=np.float64)
        return lo, hi
    pts = [copper_rings(*c[1:]).placed_xy() for c in data.copper]
    pts = [p for p in pts if len(p)]
    if pts:
        xy = np.concatenate(pts)
        return xy.min(axis=0), xy.max(axis=0)
    return np.zeros(2), np.ones(2)


def _view(data, st, en, colorbar: bool):
    """(x limits, y limits, axes box in pixels (left, bottom, w, h), pixels per mm): the
    moves' bounds with a 3 % margin at one scale in x and y, the box centred in its slot and on
    whole pixels so that the raster maps 1:1 onto the screen."""
    fw, fh = FIGSIZE[0] * DPI, FIGSIZE[1] * DPI
    lo, hi = _bounds(data, st, en)
    pad = 0.03 * max(hi[0] - lo[0], hi[1] - lo[1], 1.0)
    lo, hi = lo - pad, hi + pad
    l, b, r, t = SLOT
    if colorbar:
        r = COLORBAR_SLOT_RIGHT
    sl, sb, sw, sh = l * fw, b * fh, (r - l) * fw, (t - b) * fh
    k = min(sw / (hi[0] - lo[0]), sh / (hi[1] - lo[1]))
    w = max(1, int(np.floor((hi[0] - lo[0]) * k)))
    h = max(1, int(np.floor((hi[1] - lo[1]) * k)))
    left, bottom = int(round(sl + (sw - w) / 2)), int(round(sb + (sh - h) / 2))
    cx, cy = (lo + hi) / 2
    return (cx - w / k / 2, cx + w / k / 2), (cy - h / k / 2, cy + h / k / 2), (left, bottom, w, h), k


def preview_figure(data, raster: bool = True):
    """The preview figure of ``data`` (a PreviewData, or a Job). ``raster=False`` draws the
    moves and copper as vector paths (slow on large jobs; kept to compare against)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib as mpl
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not isinstance(data, PreviewData):
        data = preview_data(data)
    kind = np.asarray(data.kind)
    work = (kind == PRINT) | (kind == CUT)
    timed = data.speed is not None and bool(work.any())
    st, en = _xy32(data.start), _xy32(data.end)
    xl, yl, (left, bottom, w, h), k = _view(data, st, en, timed)
    cmap = mpl.colormaps["viridis"]
    top = None
    if timed:
        # a class for every move (those not drawn need none, but picking the work moves out
        # costs more); drawn in speed order, fastest on top
        speed = np.asarray(data.speed, dtype=np.float32)  # as sent to another process
        top = max(float(np.max(speed, where=work, initial=0.0)), 1e-9)
        lines = Lines(kind == TRAVEL, work, speed_class(speed, top),
                      [cmap((c + 0.5) / SPEED_CLASSES)[:3] for c in range(SPEED_CLASSES)])
    else:
        lines = Lines(kind == TRAVEL, work, None, [UNTIMED_WORK_COLOUR] if work.any() else [])

    # no pyplot: its figure manager and rc handling cost time and nothing here needs them
    fw, fh = FIGSIZE[0] * DPI, FIGSIZE[1] * DPI
    fig = Figure(figsize=FIGSIZE, dpi=DPI)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((left / fw, bottom / fh, w / fw, h / fh))
    ax.set_xlim(*xl)
    ax.set_ylim(*yl)
    ax.set_axisbelow(True)  # the grid under the (partly transparent) copper and the moves
    copper = [(c[0], copper_rings(*c[1:])) for c in data.copper]
    if raster:
        # copper of few points is filled by Agg (exact, and faster than the raster's scanlines
        # up to some 1e5 points); the rest goes into the raster with the moves
        small = [c for c in copper if len(c[1].xy) <= COPPER_VECTOR_MAX]
        for role, rings in small:
            _copper_patch(ax, role, rings, COPPER_TOL_PX / k)
        big = [c for c in copper if len(c[1].xy) > COPPER_VECTOR_MAX]
        ax.add_artist(_pixels(raster_image(big, st, en, Grid(xl[0], yl[1], k, w, h), lines), ax.bbox, 2))
    else:
        _draw_vector(ax, copper, st, en, lines)
    drill = kind == DRILL
    if drill.any():
        ax.plot(st[drill, 0], st[drill, 1], "o", ms=3, mfc="none", mec="k", zorder=4)
    if timed:
        _colorbar(fig, cmap, top, "planned peak speed (mm/s)")
    _axes_ticks(fig, ax, xl, yl, (left, bottom, w, h))
    ax.set_xlabel("machine X (mm)")
    ax.set_ylabel("machine Y (mm)")
    ax.set_title(data.title, y=1.0)  # where it goes anyway; saying so spares the search for ticks above
    return fig
