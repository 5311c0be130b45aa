"""Pen printing of a copper layer: trace centrelines (more passes where a trace is wider than the
pen) and pad/pour fills (outline plus inward offsets, a hatch in the middle of large areas).

Every stroke keeps the pen's edge inside the copper: a trace of width w gets concentric loops of
its own buffer at distances from (w - pen)/2 down to pen/2 from the centreline (w > pen), or its
centreline (w == pen); a pad gets rings at depth pen/2, pen/2 + step, ... Features narrower than
the pen cannot be printed without spill and are left out and counted.

Closed forms in numpy stand in for GEOS where the geometry allows (GEOS costs some 50 us per
buffer of a pad): round pads (regular n-gons: scaled copies), pads that are unions of round
flashes (each flash filled as a round pad, the overlaps twice), and trace loops whose buffer
outline is the offset sides joined by arcs (short chains without sharp turns or near passes).
The rest goes through GEOS buffers as before. Coverage and spill are measured in ``coverage``
(its estimate paints the reader's polarity runs, ``Layer.dark_runs``: the copper's union is
never made for it).
"""

from __future__ import annotations

import functools
import time

import numpy as np
import shapely

from ..motion.moves import check_moves
from .coverage import dark_runs, measure_print
from .ngon import as_complex, cnorm, ngon_levels, ngon_unions, outline_table, regular_ngons, round_paths, sub_table
from .paths import Path, Toolpaths, as_lines, paths_from_lines, source_name, total_length

QUAD_SEGS = 8  # arc flattening of offsets: 8 per quarter circle, as shapely's default
# Offset arcs are denser than a pen needs: dropping vertices within 1 um of the stroke halves the
# vertex count (less to plan and to measure) and moves the pen by no more than that.
SIMPLIFY_MM = 1e-3


def _thin(lines: np.ndarray) -> np.ndarray:
    return shapely.simplify(lines, SIMPLIFY_MM, preserve_topology=False)


def chain_draws(segments: np.ndarray, widths: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Chain consecutive segments that share end points and width into polylines.

    Returns (linestrings, chain width, index of each chain's first segment). Vectorised: a chain
    breaks wherever a segment does not start where the previous one ended.
    """
    n = len(widths)
    if n == 0:
        return np.zeros(0, dtype=object), np.zeros(0), np.zeros(0, dtype=np.int64)
    start, end = segments[:, 0], segments[:, 1]
    brk = np.ones(n, dtype=bool)
    brk[1:] = np.any(start[1:] != end[:-1], axis=1) | (widths[1:] != widths[:-1])
    chain = np.cumsum(brk) - 1
    n_chains = int(chain[-1]) + 1
    first = np.flatnonzero(brk)
    last = np.r_[first[1:] - 1, n - 1]
    # each chain contributes its segments' starts plus its last end point
    pts = np.empty((n + n_chains, 2))
    idx = np.empty(n + n_chains, dtype=np.int64)
    pos = np.arange(n) + chain
    pts[pos], idx[pos] = start, chain
    pos_end = last + np.arange(n_chains) + 1
    pts[pos_end], idx[pos_end] = end[last], np.arange(n_chains)
    return shapely.linestrings(pts, indices=idx), widths[first], first


def _end_points(lines: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First and last point of each line, as complex numbers (one GEOS call)."""
    xy, idx = shapely.get_coordinates(lines, return_index=True)
    cnt = np.bincount(idx, minlength=len(lines))
    z = xy[:, 0] + 1j * xy[:, 1]
    last = np.cumsum(cnt) - 1
    return z[last - cnt + 1], z[last]


def merge_chains(lines: np.ndarray, widths: np.ndarray, first: np.ndarray):
    """Join chains of one width that meet end to end (degree-2 nodes), as shapely.line_merge does.

    Returns merged lines, their widths and, for the source, the first segment of a chain that
    starts or ends where the merged line starts (-1 when none does). A width whose chains meet
    nowhere two by two keeps its chains as they are (line_merge would only reorder them).
    """
    if len(lines) == 0:
        return lines, widths, first
    heads, tails = _end_points(lines)
    # endpoint -> `first` of the earliest chain ending there (heads and tails interleaved)
    keys = np.empty(2 * len(lines), dtype=complex)
    keys[0::2], keys[1::2] = heads, tails
    ukeys, at = np.unique(keys, return_index=True)
    kval = np.repeat(first, 2)[at]

    def source(points):
        i = np.searchsorted(ukeys, points).clip(max=len(ukeys) - 1)
        return np.where(ukeys[i] == points, kval[i], -1).astype(np.int64)

    # per width: is there a node where exactly two ends of different chains meet?
    n = len(lines)
    ends = np.r_[heads, tails]
    ew = np.r_[widths, widths]
    chain = np.r_[np.arange(n), np.arange(n)]
    order = np.lexsort((ends.imag, ends.real, ew))
    e, w_, c = ends[order], ew[order], chain[order]
    same = (e[1:] == e[:-1]) & (w_[1:] == w_[:-1])
    grp = np.cumsum(np.r_[True, ~same]) - 1
    deg = np.bincount(grp)
    two = (deg[grp[1:]] == 2) & same & (c[1:] != c[:-1])
    merging = np.unique(w_[1:][two])
    out_l, out_w, out_f = [], [], []
    for w in np.unique(widths):
        sel = np.flatnonzero(widths == w)
        if w in merging:
            merged = shapely.get_parts(shapely.line_merge(shapely.multilinestrings(lines[sel])))
            mh = _end_points(merged)[0]
        else:
            merged, mh = lines[sel], heads[sel]
        out_l.append(merged)
        out_w.append(np.full(len(merged), w))
        out_f.append(source(mh))
    return np.concatenate(out_l), np.concatenate(out_w), np.concatenate(out_f)


def trace_levels(widths: np.ndarray, pen: float, step: float):
    """Offset distances from the centreline of each trace's passes, outermost first.

    Returns (d0, n_levels, spacing): pass k runs at d0 - k*spacing; d0 == 0 means the centreline.
    The outermost pass keeps the pen's edge on the trace edge; the innermost runs at pen/2 (its
    loop covers the centreline) unless one loop already does.
    """
    d0 = np.maximum((widths - pen) / 2, 0.0)
    d0[d0 < 1e-6] = 0.0
    gap = np.maximum(d0 - pen / 2, 0.0)
    m = np.ceil(gap / step - 1e-9).astype(np.int64)
    spacing = np.divide(gap, m, out=np.zeros_like(gap), where=m > 0)
    return d0, m + 1, spacing


def _seg_dist(a, b, c, d):
    """Distance between segments a-b and c-d (complex end points), 0 where they cross."""
    def to_seg(p, s0, s1):
        e = s1 - s0
        ee = (e * np.conj(e)).real
        t = np.where(ee > 0, ((p - s0) * np.conj(e)).real / np.where(ee > 0, ee, 1.0), 0.0).clip(0.0, 1.0)
        return cnorm(p - s0 - t * e)

    def side(p, s0, s1):
        return ((p - s0) * np.conj(s1 - s0)).imag

    cross = (np.sign(side(c, a, b)) * np.sign(side(d, a, b)) < 0) & (np.sign(side(a, c, d)) * np.sign(side(b, c, d)) < 0)
    out = np.minimum(np.minimum(to_seg(a, c, d), to_seg(b, c, d)), np.minimum(to_seg(c, a, b), to_seg(d, a, b)))
    return np.where(cross, 0.0, out)


LOOP_MAX_SEGMENTS = 64  # longer chains are offset by GEOS (the closed form checks segment pairs)


def trace_loops(lines: np.ndarray, dist: np.ndarray, tol: float):
    """Outlines of ``lines`` buffered by ``dist`` (round caps and joins), in closed form where
    that is the buffer's outline: a line of one segment, or every segment longer than 2 dist, every turn at most 90
    degrees, segments that do not share a vertex more than 2 dist apart (then the segments'
    stadiums meet only at shared vertices, the outline is the offset sides joined by arcs on
    the outside of each turn and by the sides' intersection inside it). Arcs are chords of the
    circle (inside it, so the pen keeps to the copper) at most ``tol`` from it.

    Returns (which lines, coordinates (rows, 2) of their closed outlines counter-clockwise,
    path starts); the others are left to GEOS.
    """
    k = len(lines)
    ok = np.zeros(k, dtype=bool)
    empty = (ok, np.zeros((0, 2)), np.zeros(1, dtype=np.int64))
    if k == 0:
        return empty
    xy, idx = shapely.get_coordinates(lines, return_index=True)
    cnt = np.bincount(idx, minlength=k)
    z = as_complex(xy)
    vb = np.cumsum(cnt) - cnt
    s = cnt - 1  # segments per line
    ok = (s >= 1) & (s <= LOOP_MAX_SEGMENTS)
    # segments: vertex j to j + 1 of one line
    seg = np.ones(len(z), dtype=bool)
    seg[(vb + cnt - 1)[cnt > 0]] = False
    si = np.flatnonzero(seg)
    so = idx[si]
    e = z[si + 1] - z[si]
    L = cnorm(e)
    dd = dist[so]
    # a segment with a neighbour must be longer than 2 dist; a lone one only not empty
    bad = ~(L > 0) | ((s[so] >= 2) & ~(L > 2 * dd * (1 + 1e-9)))
    t = np.where(L > 0, e / np.where(L > 0, L, 1.0), 1.0)
    # turns between consecutive segments of a line
    inner = np.flatnonzero(so[1:] == so[:-1])
    phi = np.angle(t[inner + 1] * np.conj(t[inner]))
    bad_turn = np.abs(phi) > np.pi / 2 + 1e-12
    ok &= np.bincount(so, weights=bad, minlength=k) == 0
    ok &= np.bincount(so[inner], weights=bad_turn, minlength=k) == 0
    # segments two or more apart along a line
    sb = np.cumsum(s) - s  # first segment of each line in si order
    many = np.flatnonzero(ok & (s >= 3))
    if len(many):
        rows_ = s[many] - 2  # pair rows i = 0..s-3 of each line, row i: j = i + 2..s-1
        rl = np.repeat(many, rows_)
        ri = np.arange(len(rl)) - np.repeat(np.cumsum(rows_) - rows_, rows_)
        cj = s[rl] - 2 - ri
        pl = np.repeat(rl, cj)
        i = np.repeat(ri, cj)
        j = i + 2 + np.arange(len(pl)) - np.repeat(np.cumsum(cj) - cj, cj)
        a, b = sb[pl] + i, sb[pl] + j
        near = _seg_dist(z[si[a]], z[si[a] + 1], z[si[b]], z[si[b] + 1]) <= 2 * dist[pl] * (1 + 1e-9)
        ok &= np.bincount(pl, weights=near, minlength=k) == 0
    lines_ok = np.flatnonzero(ok)
    if len(lines_ok) == 0:
        return empty
    # elements of each outline, in order: start point, right-side joins, end cap, left-side
    # joins (back), start cap; each an arc c + r u0 exp(i theta j / n), j = 0..n (n = 0: a point)
    so_ok = ok[so]
    S = s[lines_ok]
    E = 2 * S + 1
    eb = np.cumsum(E) - E
    ne = int(E.sum())
    ec = np.zeros(ne, dtype=complex)
    er = np.zeros(ne)
    eu = np.zeros(ne, dtype=complex)
    eth = np.zeros(ne)
    line_pos = np.full(k, -1)
    line_pos[lines_ok] = np.arange(len(lines_ok))
    d_ok = dist[lines_ok]
    first_seg, last_seg = sb[lines_ok], sb[lines_ok] + S - 1
    n0, nl = 1j * t[first_seg], 1j * t[last_seg]
    p0, pl_ = z[vb[lines_ok]], z[vb[lines_ok] + S]
    ec[eb], er[eb], eu[eb] = p0, d_ok, -n0  # start point (right side)
    ec[eb + S], er[eb + S], eu[eb + S], eth[eb + S] = pl_, d_ok, -nl, np.pi  # end cap
    ec[eb + 2 * S], er[eb + 2 * S], eu[eb + 2 * S], eth[eb + 2 * S] = p0, d_ok, n0, np.pi  # start cap
    jin = inner[so_ok[inner]]  # turns of handled lines: vertex between segment jin and jin + 1
    if len(jin):
        ph = np.angle(t[jin + 1] * np.conj(t[jin]))
        lo = line_pos[so[jin]]
        iv = jin + 1 - sb[so[jin]]  # vertex index along its line (1..S-1)
        pv_ = z[si[jin] + 1]
        na, nb = 1j * t[jin], 1j * t[jin + 1]
        dv = dist[so[jin]]
        bis = na + nb
        bis = bis / cnorm(bis)
        mr = dv / np.cos(ph / 2)
        left = ph > 0
        # right side (the outside of a left turn): an arc from -na to -nb, else the mitre point
        r_at = eb[lo] + iv
        ec[r_at] = pv_
        er[r_at] = np.where(left, dv, mr)
        eu[r_at] = np.where(left, -na, -bis)
        eth[r_at] = np.where(left, ph, 0.0)
        # left side, walked back (the outside of a right turn): an arc from nb to na
        l_at = eb[lo] + 2 * S[lo] - iv
        ec[l_at] = pv_
        er[l_at] = np.where(left, mr, dv)
        eu[l_at] = np.where(left, bis, nb)
        eth[l_at] = np.where(left, 0.0, -ph)
    # an arc shorter than tol is its middle point (as simplifying GEOS's outline would leave it)
    tiny = (eth > 0) & (er * eth <= tol)
    eu[tiny] *= np.exp(0.5j * eth[tiny])
    eth[tiny] = 0.0
    # chords of at most tol from the circle
    step = 2 * np.arccos(np.clip(1 - tol / np.maximum(er, 1e-12), -1.0, 1.0))
    nch = np.where(eth > 0, np.ceil(eth / np.maximum(step, 1e-9) - 1e-9), 0).astype(np.int64)
    npts = nch + 1
    npts[eb + 2 * S] -= 1  # the start cap ends where the outline began: closed below
    pe = np.repeat(np.arange(ne), npts)
    jj = np.arange(len(pe)) - np.repeat(np.cumsum(npts) - npts, npts)
    ang = np.where(nch[pe] > 0, eth[pe] * jj / np.maximum(nch[pe], 1), 0.0)
    pts = ec[pe] + er[pe] * eu[pe] * (np.cos(ang) + 1j * np.sin(ang))
    # per line: its points, then the first again (the start cap ends there)
    per = np.add.reduceat(npts, eb)
    out = np.empty((len(pts) + len(lines_ok), 2))  # owned here: paths slice it
    rows = out.view(np.complex128).reshape(-1)
    starts = np.r_[0, np.cumsum(per + 1)]
    pl_of = np.repeat(np.arange(len(lines_ok)), per)
    rows[np.arange(len(pts)) + pl_of] = pts
    rows[starts[1:] - 1] = rows[starts[:-1]]
    return ok, out, starts


def _polygons(geoms: np.ndarray, owner: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The non-empty polygon parts of ``geoms`` and the owner of each."""
    parts, pi = shapely.get_parts(geoms, return_index=True)
    keep = (shapely.get_type_id(parts) == 3) & ~shapely.is_empty(parts)
    return parts[keep], owner[pi[keep]]


# A polygon with more vertices than this is eroded through its outline's band (``_erode_one``):
# GEOS's inward buffer of one dense outline (a pour of 1e5 vertices with fine detail) takes time
# and memory growing much faster than its vertices (3e4 vertices: 52 s and 2.9 GB). Below it
# GEOS is faster: a ripple of 1e4 vertices 0.58 s (band 0.64 s), 2e4 2.85 s (band 2.26 s); chibi's
# pour of 3,136 vertices 5 ms (band 47 ms, ten times per fill: 0.4 s of chibi's plan).
ERODE_BIG_VERTICES = 15_000
# vertices of one piece of outline buffered on its own
ERODE_CHUNK = 32


def _erode_one(poly, d: float, quad_segs: int):
    """``poly`` (a polygon) eroded by ``d`` > 0, as the polygon less the band of width ``d``
    about its outline (the points within ``d`` of it): the band is the union of short pieces
    of the outline (ERODE_CHUNK vertices) each buffered on its own. GEOS buffers one dense
    outline with all its self-intersections at once; each piece here has few, and the union
    of the pieces merges them into a band of few vertices, so time and memory stay about
    linear in the vertices. (The same area as GEOS's erosion up to the arcs' flattening.)"""
    rings = [np.asarray(poly.exterior.coords)] + [np.asarray(r.coords) for r in poly.interiors]
    pieces = []
    for r in rings:
        k = len(r) - 1  # segments of the closed ring
        if k < 1:
            continue
        for s0 in range(0, k, ERODE_CHUNK):
            pieces.append(r[s0:min(s0 + ERODE_CHUNK, k) + 1])
    if not pieces:
        return shapely.Polygon()
    counts = np.array([len(p) for p in pieces])
    lines = shapely.linestrings(np.concatenate(pieces), indices=np.repeat(np.arange(len(pieces)), counts))
    band = shapely.union_all(shapely.buffer(lines, d, quad_segs=quad_segs))
    out = shapely.difference(poly, band)
    if out.geom_type not in ("Polygon", "MultiPolygon"):
        parts = [g for g in shapely.get_parts(out) if g.geom_type == "Polygon" and not g.is_empty]
        out = shapely.multipolygons(np.asarray(parts, dtype=object)) if parts else shapely.Polygon()
    return out


def erode(geoms, d: float, quad_segs: int = QUAD_SEGS):
    """``shapely.buffer(geoms, -d, quad_segs=quad_segs)`` (``d`` > 0), but polygons of more than
    ERODE_BIG_VERTICES vertices eroded through their outline's band (``_erode_one``), in time and memory
    about linear in their vertices. A multipolygon is eroded part by part (a disc inside it is inside
    one part). Small polygons go to one vectorised buffer call, as before."""
    single = not isinstance(geoms, np.ndarray)
    arr = np.asarray([geoms] if single else geoms, dtype=object).reshape(-1)
    out = np.empty(len(arr), dtype=object)
    big = shapely.get_num_coordinates(arr) > ERODE_BIG_VERTICES
    if (~big).any():
        out[~big] = shapely.buffer(arr[~big], -d, quad_segs=quad_segs)
    for i in np.flatnonzero(big):
        parts = shapely.get_parts(arr[i])
        polys = [p for p in parts if p.geom_type == "Polygon"]
        if len(polys) != len(parts):  # not polygons: GEOS as before
            out[i] = shapely.buffer(arr[i], -d, quad_segs=quad_segs)
            continue
        er = [_erode_one(p, d, quad_segs) if shapely.get_num_coordinates(p) > ERODE_BIG_VERTICES
              else shapely.buffer(p, -d, quad_segs=quad_segs) for p in polys]
        er = [g for e in er for g in shapely.get_parts(e) if not g.is_empty]
        out[i] = (shapely.Polygon() if not er else er[0] if len(er) == 1
                  else shapely.multipolygons(np.asarray(er, dtype=object)))
    return out[0] if single else out


# Pads filled at once by the general (erosion) fill: its rings and their coordinates are held for
# a chunk at a time, so a board of a hundred thousand pads fills in bounded memory.
FILL_CHUNK_PADS = 5_000


def fill_rings(polys: np.ndarray, pen: float, step: float, max_rings: int, detail: bool = False):
    """Concentric fill of pads and pours: rings at depth pen/2, pen/2 + step, ...

    Returns (rings, owner polygon of each ring, cores left after ``max_rings`` levels). Erosion is
    incremental (each level erodes the previous one by ``step``), vectorised over all polygons.
    Where a polygon runs out before the next level, the sliver deeper than pen/2 inside the last
    ring gets its own ring (it is narrower than the pen, so its outline covers it). With
    ``detail`` also the polygons eroded by pen/2 (where the pen's centre may go), one per polygon,
    and each ring's depth (its erosion from the polygon's outline).
    """
    rings, owners, depths = [], [], []

    def add(g, o, depth):
        r, ri = shapely.get_rings(g, return_index=True)
        rings.append(r)
        owners.append(o[ri])
        depths.append(np.full(len(r), depth))

    safe = erode(polys, pen / 2)
    cur, own = _polygons(safe, np.arange(len(polys)))
    for k in range(max_rings):
        if len(cur) == 0:
            break
        add(cur, own, pen / 2 + k * step)
        if k == max_rings - 1:
            break  # what is left is hatched
        nxt = erode(cur, step)
        ended = shapely.is_empty(nxt)
        if ended.any():
            sl, so = _polygons(erode(cur[ended], pen / 2), own[ended])
            if len(sl):
                add(sl, so, pen + k * step)
        cur, own = _polygons(nxt[~ended], own[~ended])
    if not rings:
        rings, owners, depths = [np.zeros(0, dtype=object)], [np.zeros(0, dtype=np.int64)], [np.zeros(0)]
    out = (np.concatenate(rings), np.concatenate(owners), cur)
    return out + (safe, np.concatenate(depths)) if detail else out


# Inner rings of a fill may cut their arcs coarser than the outer one: the pen's edge moves inwards
# by at most this much, well inside the overlap with the ring outside it (pen - step).
INNER_TOL_FRACTION = 0.25  # of the overlap between neighbouring passes


def _rows_length(rows: np.ndarray, starts: np.ndarray) -> float:
    """Total length of the paths rows[starts[i]:starts[i + 1]]."""
    if len(rows) < 2:
        return 0.0
    d = np.diff(rows, axis=0)
    d = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])
    d[starts[1:-1] - 1] = 0.0  # from one path's end to the next one's start
    return float(d.sum())


class _Blocks:
    """Paths' points kept as the blocks they were made in (a big array of rows and the rows per
    path, or a list of paths): their length and one (points, rows per path) for the coverage
    estimate without concatenating tens of thousands of small arrays."""

    def __init__(self, max_moves: int | None = None, path: str = ""):
        self.rows, self.counts, self._length = [], [], 0.0
        self.n_moves, self.max_moves, self.path = 0, max_moves, path

    def _count(self) -> None:
        # the paths' moves as the job counts them: a path's points, and its travel, plunge and
        # retract (each path's points but one are moves)
        self.n_moves += len(self.rows[-1]) + 2 * len(self.counts[-1])
        if self.max_moves is not None:
            check_moves(self.n_moves, self.path, self.max_moves)

    def add_rows(self, rows: np.ndarray, starts: np.ndarray) -> None:
        if len(starts) > 1:
            self.rows.append(rows[: starts[-1]])
            self.counts.append(np.diff(starts))
            self._length += _rows_length(rows, starts)
            self._count()

    def add_paths(self, paths: list[Path]) -> None:
        if paths:
            self.rows.append(np.concatenate([p.coords for p in paths]))
            self.counts.append(np.fromiter((len(p.coords) for p in paths), dtype=np.int64, count=len(paths)))
            self._length += total_length(paths)
            self._count()

    def length(self) -> float:
        return self._length

    def flat(self) -> tuple[np.ndarray, np.ndarray]:
        if not self.rows:
            return np.zeros((0, 2)), np.zeros(0, dtype=np.int64)
        return np.concatenate(self.rows), np.concatenate(self.counts)


def _row_paths(rows: np.ndarray, starts: np.ndarray, source: str, closed: bool = False) -> list[Path]:
    """Paths of rows[starts[i]:starts[i + 1]]."""
    s = starts.tolist()
    return [Path(rows[a:b], "print", source, closed) for a, b in zip(s[:-1], s[1:])]


def chain_rings(rings: np.ndarray, owner: np.ndarray, safe: np.ndarray, depth: np.ndarray, pen: float):
    """Join each polygon's concentric rings into as few paths as the copper allows.

    ``rings`` come level by level (outermost first); ``owner`` indexes ``safe``, the polygon
    eroded by pen/2. A polygon's rings are taken in that order: each is entered at its vertex
    nearest to where the previous one was entered (and closed, so it is left there too), joined
    by a straight pen-down step when that step stays inside ``safe`` (so it prints nothing outside
    the copper), else a new path begins. A step that ends at depth ``depth`` (a ring's erosion
    from the polygon's outline) and is no longer than depth - pen/2 needs no test: it lies in the
    disc of that radius round its end, which is inside ``safe``. Returns (coordinates per path,
    closed flag per path).
    """
    xy, idx = shapely.get_coordinates(rings, return_index=True)
    cnt = np.bincount(idx, minlength=len(rings))
    beg = np.r_[0, np.cumsum(cnt)[:-1]]
    closed = (cnt > 2) & np.all(xy[beg] == xy[(beg + cnt - 1).clip(min=0)], axis=1)
    m = np.where(closed, cnt - 1, cnt)  # distinct vertices
    keep = np.flatnonzero(m >= 2)
    if len(keep) == 0:
        return [], []
    keep = keep[np.argsort(owner[keep], kind="stable")]  # by owner, level order kept
    o = owner[keep]
    newg = np.r_[True, o[1:] != o[:-1]]
    gstart = np.flatnonzero(newg)
    rank = np.arange(len(keep)) - np.repeat(gstart, np.diff(np.r_[gstart, len(keep)]))
    rot = np.zeros(len(keep), dtype=np.int64)
    join = np.zeros(len(keep), dtype=bool)
    here = xy[beg[keep]]  # entry point of each ring, filled rank by rank
    test = []  # rings whose step in needs a covered_by test
    for r in range(1, int(rank.max()) + 1 if len(rank) else 0):
        s = np.flatnonzero(rank == r)
        rs = keep[s]
        ms = m[rs]
        g = np.repeat(np.arange(len(s)), ms)
        k = np.arange(len(g)) - np.repeat(np.cumsum(ms) - ms, ms)
        pts = np.take(xy, beg[rs][g] + k, axis=0)
        dv = pts - here[s - 1][g]
        d = np.sqrt(dv[:, 0] * dv[:, 0] + dv[:, 1] * dv[:, 1])
        gb = np.r_[0, np.cumsum(ms)[:-1]]
        hit = np.flatnonzero(d == np.minimum.reduceat(d, gb)[g])
        first = hit[np.r_[True, g[hit][1:] != g[hit][:-1]]]
        rot[s] = k[first]
        here[s] = pts[first]
        short = d[first] <= np.maximum(depth[rs], depth[keep[s - 1]]) - pen / 2 - 1e-9
        join[s[short]] = True
        test.append(s[~short])
    # the longer steps tested at once (the entry points do not depend on the joins)
    t = np.concatenate(test) if test else np.zeros(0, dtype=np.int64)
    if len(t):
        seg = shapely.linestrings(np.stack([here[t - 1], here[t]], 1).reshape(-1, 2),
                                  indices=np.repeat(np.arange(len(t)), 2))
        join[t] = shapely.covered_by(seg, safe[o[t]])
    # every ring rotated to its entry vertex and closed, joined rings run on in one path
    ln = m[keep] + 1
    rr = np.repeat(np.arange(len(keep)), ln)
    k = np.arange(len(rr)) - np.repeat(np.cumsum(ln) - ln, ln)
    big = np.take(xy, beg[keep][rr] + (k + rot[rr]) % m[keep][rr], axis=0)
    pstart = np.flatnonzero(~join)  # rings that begin a path
    cut = np.r_[np.cumsum(ln) - ln, len(big)][np.r_[pstart, len(keep)]].tolist()
    nring = np.diff(np.r_[pstart, len(keep)])
    return [big[a:b] for a, b in zip(cut[:-1], cut[1:])], (nring == 1).tolist()


def hatch(cores: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal hatch lines at spacing <= step, clipped to each core (vectorised per core).

    The core's outline is already drawn, so every point of the core is within step/2 of a hatch
    line or of that outline.
    """
    if len(cores) == 0:
        return np.zeros(0, dtype=object), np.zeros(0, dtype=np.int64)
    b = shapely.bounds(cores)
    h = b[:, 3] - b[:, 1]
    n = np.maximum(np.ceil(h / step).astype(np.int64), 1)
    owner = np.repeat(np.arange(len(cores)), n)
    i = np.arange(len(owner)) - np.repeat(np.cumsum(n) - n, n)
    y = b[owner, 1] + (i + 0.5) * (h / n)[owner]
    x0, x1 = b[owner, 0] - 1.0, b[owner, 2] + 1.0
    seg = np.stack([np.c_[x0, y], np.c_[x1, y]], axis=1).reshape(-1, 2)
    lines = shapely.linestrings(seg, indices=np.repeat(np.arange(len(owner)), 2))
    mls = shapely.multilinestrings(lines, indices=owner)
    clipped = shapely.intersection(mls, cores)
    parts, pi = shapely.get_parts(clipped, return_index=True)
    ok = (shapely.get_type_id(parts) == 1) & (shapely.length(parts) > 1e-9)
    return parts[ok], pi[ok]


def print_paths(layer, pen_width_mm: float = 0.2, *, overlap: float = 0.1, max_rings: int = 6,
                coverage: str | bool = "raster", defer_coverage: bool = False,
                max_moves: int | None = None) -> Toolpaths:
    """Pen strokes that print ``layer``'s copper: traces followed, pads and pours filled.

    ``overlap`` is the fraction of the pen width that neighbouring passes share (the step between
    passes is pen * (1 - overlap)); pads get up to ``max_rings`` concentric rings and a hatch
    inside the last one. ``coverage`` measures coverage and spill (a union of all strokes) into
    the stats: "raster" (fast estimate), "exact" (shapely union, slow) or False; with
    ``defer_coverage`` it is left to the returned ``Toolpaths.measure``, for the caller to run.
    With ``max_moves``, paths of more moves than that (as the job counts them) are an InputError
    as soon as they are made (``motion.moves.check_moves``), before the rest of the fill.
    """
    pen = float(pen_width_mm)
    if pen <= 0:
        raise ValueError("pen width must be positive")
    step = pen * (1.0 - overlap)
    name = source_name(layer)
    t0 = time.perf_counter()
    timing = {}
    paths: list[Path] = []
    ink = _Blocks(max_moves, layer.path)  # the paths' points again, block by block (length, estimate, count)

    # --- traces -------------------------------------------------------------------------------
    d = layer.draws
    n_draws = len(d)
    dark = d.dark.astype(bool) if n_draws else np.zeros(0, dtype=bool)
    wide = dark & (d.widths >= pen - 1e-9)
    narrow = dark & ~wide
    lines_of = d.lines if len(d.lines) == n_draws else np.zeros(n_draws, dtype=np.int64)
    kept = np.flatnonzero(wide)
    chains, cw, cfirst = chain_draws(d.segments[kept], d.widths[kept])
    chains, cw, cfirst = merge_chains(chains, cw, cfirst)
    src_line = np.where(cfirst >= 0, lines_of[kept][cfirst.clip(min=0)] if len(kept) else 0, 0)
    d0, n_lev, spacing = trace_levels(cw, pen, step)
    timing["chain_s"] = time.perf_counter() - t0

    trace_lines, trace_src = [], []
    loops_cf = []  # (rows, starts, chain of each) of the loops in closed form
    centre = d0 == 0
    if centre.any():
        trace_lines.append(chains[centre])
        trace_src.append(np.flatnonzero(centre))
    for k in range(int(n_lev.max()) if len(n_lev) else 0):
        sel = np.flatnonzero(~centre & (n_lev > k))
        if len(sel) == 0:
            break
        dk = d0[sel] - k * spacing[sel]
        done, rows, starts = trace_loops(chains[sel], dk, SIMPLIFY_MM)
        if done.any():
            loops_cf.append((rows, starts, sel[done]))
        sel, dk = sel[~done], dk[~done]
        if len(sel) == 0:
            continue
        loops = shapely.buffer(chains[sel], dk, quad_segs=QUAD_SEGS)
        parts, pi = shapely.get_parts(loops, return_index=True)
        r, ri = shapely.get_rings(parts, return_index=True)
        trace_lines.append(r)
        trace_src.append(sel[pi[ri]])
    if trace_lines or loops_cf:
        # one label per chain (as where() writes them), the width text once per width
        wtext = {w: f" trace {w:.3f} mm" for w in np.unique(cw).tolist()}
        labels = [(f"{name}:{ln}" if ln else name) + wtext[w] for ln, w in zip(src_line.astype(np.int64).tolist(),
                                                                               cw.tolist())]
        if trace_lines:
            tl = np.concatenate(trace_lines)
            ts = np.concatenate(trace_src)
            new = paths_from_lines(_thin(tl), "print", [labels[i] for i in ts.tolist()])
            ink.add_paths(new)
            paths += new
        for rows, starts, src in loops_cf:
            st = starts.tolist()
            paths += [Path(rows[a:b], "print", labels[i], True) for a, b, i in zip(st[:-1], st[1:], src.tolist())]
            ink.add_rows(rows, starts)
    n_trace_paths = len(paths)
    timing["traces_s"] = time.perf_counter() - t0 - timing["chain_s"]

    # --- pads and pours -----------------------------------------------------------------------
    t1 = time.perf_counter()
    pads = shapely.get_parts(np.asarray([layer.pads], dtype=object))
    pads = pads[(shapely.get_type_id(pads) == 3) & ~shapely.is_empty(pads)]
    n_pads = len(pads)
    inner_tol = max(SIMPLIFY_MM, INNER_TOL_FRACTION * (pen - step))
    z, owner, beg, m = outline_table(pads)
    reg, c, R = regular_ngons(z, owner, beg, m)
    _, nlev = ngon_levels(R, m, pen, step)
    fast = np.flatnonzero(reg & (nlev > 0) & (nlev < max_rings))
    rows, starts = round_paths(z, beg[fast], c[fast], R[fast], m[fast], pen, step, SIMPLIFY_MM, inner_tol)
    paths += _row_paths(rows, starts, f"{name} pad fill")
    ink.add_rows(rows, starts)
    # unions of round flashes: every flash filled as a round pad (the overlaps twice), where every
    # flash fits the pen and needs fewer than max_rings rings
    cand = np.flatnonzero(~reg & (m >= 3))
    ok = np.zeros(n_pads, dtype=bool)
    found = []
    for k in range(0, max(len(cand), 1), FILL_CHUNK_PADS):  # (its temporaries: a chunk's vertices)
        cc = cand[k:k + FILL_CHUNK_PADS]
        ok_c, (g_own, *ngons) = ngon_unions(*sub_table(z, beg, m, cc))
        ok[cc] = ok_c
        found.append((cc[g_own], *ngons))
    g_own, g_c, g_R, g_n, g_z = (np.concatenate(col) for col in zip(*found))
    _, g_lev = ngon_levels(g_R, g_n, pen, step)
    unfit = np.bincount(g_own, weights=(g_lev == 0) | (g_lev >= max_rings), minlength=n_pads) > 0
    ok &= ~unfit
    use = ok[g_own]
    g_beg = (np.cumsum(g_n) - g_n)[use]
    rows, starts = round_paths(g_z, g_beg, g_c[use], g_R[use], g_n[use], pen, step, SIMPLIFY_MM, inner_tol)
    paths += _row_paths(rows, starts, f"{name} pad fill")
    ink.add_rows(rows, starts)
    fast = np.r_[fast, np.flatnonzero(ok)]
    rest = np.ones(n_pads, dtype=bool)
    rest[fast] = False
    rest = np.flatnonzero(rest)
    filled = np.zeros(n_pads, dtype=bool)
    filled[fast] = True
    all_cores = []
    for k in range(0, len(rest), FILL_CHUNK_PADS):  # (memory: the rings of a chunk, not of all)
        chunk = rest[k:k + FILL_CHUNK_PADS]
        rings, rown, cores, safe, depth = fill_rings(pads[chunk], pen, step, max_rings, detail=True)
        filled[chunk[rown]] = True
        all_cores.append(cores)
        if len(rings):
            shapely.prepare(safe)
            thin = shapely.simplify(rings, np.where(depth > pen / 2 + 1e-9, inner_tol, SIMPLIFY_MM),
                                    preserve_topology=False)
            coords, closed = chain_rings(thin, rown, safe, depth, pen)
            new = [Path(c, "print", f"{name} pad fill", f) for c, f in zip(coords, closed)]
            ink.add_paths(new)
            paths += new
    narrow_pads = ~filled
    cores = np.concatenate(all_cores) if all_cores else np.zeros(0, dtype=object)
    hl, _ = hatch(cores, step)
    new = paths_from_lines(hl, "print", f"{name} pour hatch", closed=False)
    ink.add_paths(new)
    paths += new
    timing["pads_s"] = time.perf_counter() - t1

    # clear draws can cut through dark copper: keep strokes where the pen fits in what is left
    if n_draws and (~dark).any() and paths:
        safe = erode(layer.dark, pen / 2 * (1 - 1e-6))
        geoms = as_lines(paths)
        clipped = shapely.intersection(geoms, safe)
        parts, pi = shapely.get_parts(clipped, return_index=True)
        parts = shapely.line_merge(parts)
        parts, pj = shapely.get_parts(parts, return_index=True)
        srcs = [paths[i].source for i in pi[pj]]
        ok = shapely.length(parts) > 0
        paths = paths_from_lines(parts[ok], "print", [s for s, o in zip(srcs, ok) if o])
        ink = _Blocks()
        ink.add_paths(paths)

    stats = {
        "pen_width_mm": pen,
        "step_mm": step,
        "n_paths": len(paths),
        "n_trace_paths": n_trace_paths,
        "n_fill_paths": len(paths) - n_trace_paths,
        "n_traces": int(len(chains)),
        "n_pads": int(n_pads),
        "n_hatched": int(len(cores)),
        "n_narrow_traces": int(narrow.sum()),
        "n_narrow_pads": int(narrow_pads.sum()),
        "n_narrow_skipped": int(narrow.sum() + narrow_pads.sum()),
        "print_length_mm": ink.length(),  # summed per block of paths, as total_length(paths)
    }

    # a plain function and its arguments, so it can be pickled to a worker process; the copper
    # as the reader's polarity runs (the raster estimate paints them: the union, seconds on a
    # large board, is made only for the exact method), the strokes as (points, points per path)
    measure = None
    if coverage:
        copper = layer.dark if coverage == "exact" else dark_runs(layer)
        measure = functools.partial(measure_print, d, narrow, pads[narrow_pads], layer.pads, copper, ink.flat(),
                                    pen, coverage)

    timing["total_s"] = time.perf_counter() - t0
    if coverage and not defer_coverage:
        stats.update(measure())
        timing["total_s"] = time.perf_counter() - t0
    stats["timing"] = {k: round(v, 4) for k, v in timing.items()}
    return Toolpaths(paths, stats, measure if defer_coverage else None)
