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
The rest goes through GEOS buffers as before. The coverage estimate paints the reader's polarity
runs (``Layer.dark_runs``), so the copper's union is never made for it.
"""

from __future__ import annotations

import functools
import time

import numpy as np
import shapely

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
        return _norm(p - s0 - t * e)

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
    z = _cplx(xy)
    vb = np.cumsum(cnt) - cnt
    s = cnt - 1  # segments per line
    ok = (s >= 1) & (s <= LOOP_MAX_SEGMENTS)
    # segments: vertex j to j + 1 of one line
    seg = np.ones(len(z), dtype=bool)
    seg[(vb + cnt - 1)[cnt > 0]] = False
    si = np.flatnonzero(seg)
    so = idx[si]
    e = z[si + 1] - z[si]
    L = _norm(e)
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
        bis = bis / _norm(bis)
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
# and memory growing much faster than its vertices (3e4 vertices: 52 s and 2.9 GB).
ERODE_BIG_VERTICES = 2000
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
    pieces, owner = [], []
    for r in rings:
        k = len(r) - 1  # segments of the closed ring
        if k < 1:
            continue
        starts = np.arange(0, k, ERODE_CHUNK)
        for j, s0 in enumerate(starts):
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


TAU = 2.0 * np.pi

# Points are handled as complex numbers (x + iy) in the closed forms below: a (n, 2) float array
# viewed as complex gathers and scatters rows several times faster than fancy-indexing rows, and
# a rotation is one multiplication. np.hypot and np.abs(complex) are slow here: _norm is sqrt.


def _cplx(xy: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(xy, dtype=float).view(np.complex128).reshape(-1)


def _xy(z: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(z, dtype=np.complex128).view(float).reshape(-1, 2)


def _norm(z: np.ndarray) -> np.ndarray:
    return np.sqrt(z.real * z.real + z.imag * z.imag)


def outline_table(polys: np.ndarray):
    """Distinct exterior vertices of the hole-free polygons (closing vertex dropped, file order):
    (complex vertices, owner, start, count) with count 0 for polygons with holes."""
    k = len(polys)
    simple = np.flatnonzero(shapely.get_num_interior_rings(polys) == 0)
    xy, idx = shapely.get_coordinates(polys[simple], return_index=True)
    cnt = np.bincount(idx, minlength=len(simple))
    keep = np.ones(len(xy), dtype=bool)
    keep[(np.cumsum(cnt) - 1)[cnt > 0]] = False
    m = np.zeros(k, dtype=np.int64)
    m[simple] = np.maximum(cnt - 1, 0)
    return _cplx(xy)[keep], np.repeat(np.arange(k), m), np.cumsum(m) - m, m


def _group_reduce(ufunc, x: np.ndarray, beg: np.ndarray, m: np.ndarray, empty=0.0) -> np.ndarray:
    """ufunc.reduceat over groups (start, count), ``empty`` for groups of none."""
    out = np.full(len(m), empty, dtype=x.dtype if x.dtype.kind == "c" else float)
    has = m > 0
    if has.any():
        out[has] = ufunc.reduceat(x, beg[has])
    return out


def _neighbours(beg: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of the next and the previous vertex of every vertex, cyclically within its outline."""
    n = int(m.sum())
    nx, pv = np.arange(1, n + 1), np.arange(-1, n - 1)
    has = m > 0
    nx[(beg + m - 1)[has]] = beg[has]
    pv[beg[has]] = (beg + m - 1)[has]
    return nx, pv


def _pairs(owner: np.ndarray, n_groups: int) -> tuple[np.ndarray, np.ndarray]:
    """All ordered pairs (i, j), i != j, of items with one owner."""
    cnt = np.bincount(owner, minlength=n_groups)
    order = np.argsort(owner, kind="stable")
    first = np.cumsum(cnt) - cnt
    rep = cnt[owner]
    i = np.repeat(np.arange(len(owner)), rep)
    j = order[first[owner][i] + np.arange(len(i)) - np.repeat(np.cumsum(rep) - rep, rep)]
    keep = i != j
    return i[keep], j[keep]


def _roots(n: np.ndarray, half: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """exp(i (k + 0.5 if half) 2 pi / n), k < n, for each distinct n: (table, offset of each
    item's n in it)."""
    un, inv = np.unique(n, return_inverse=True)
    off = np.cumsum(un) - un
    k = np.arange(int(un.sum())) - np.repeat(off, un)
    a = (k + (0.5 if half else 0.0)) * TAU / np.repeat(un, un)
    return np.cos(a) + 1j * np.sin(a), off[inv]


def _regular(z, owner, beg, m, rtol: float = 1e-6):
    """Regular n-gons (n >= 8) of an outline table: (ok, centre, circumradius): all vertices at
    one distance from their mean and all edges of one length, within ``rtol``."""
    nx, _ = _neighbours(beg, m)
    mm = np.maximum(m, 1)
    c = _group_reduce(np.add, z, beg, m) / mm
    r = _norm(z - c[owner])
    rmean = _group_reduce(np.add, r, beg, m) / mm
    dev = _group_reduce(np.maximum, np.abs(r - rmean[owner]), beg, m)
    e = _norm(z[nx] - z)
    emean = _group_reduce(np.add, e, beg, m) / mm
    edev = _group_reduce(np.maximum, np.abs(e - emean[owner]), beg, m)
    tol = rtol * np.maximum(rmean, 1e-3)
    return (m >= 8) & (dev <= tol) & (edev <= tol), c, rmean


def ngon_unions(z, owner, beg, m, rtol: float = 1e-6, nmin: int = 8, nmax: int = 1024):
    """Which hole-free polygons (an outline table) are unions of regular n-gons (``nmin`` <= n <=
    ``nmax``: overlapping round flashes), recovered from their outlines. Vectorised.

    A union of convex polygons has their vertices as its convex vertices and their crossings as
    its reflex ones, so: the outline must be runs of two or more convex vertices that turn by
    2 pi / n (n an integer) and lie on one circle (the run's n-gon, from its first edge), joined
    by single reflex vertices each on an edge of the n-gon either side, and of every n-gon the
    vertices on the outline must lie in no other n-gon of the polygon, the others in one: then
    the outline is that of the n-gons' union, so (no holes) the union is the polygon.

    Returns (ok per polygon, n-gons as (owner, centre, circumradius, n, vertices: n per n-gon,
    counter-clockwise), all complex).
    """
    P = len(m)
    ok = np.zeros(P, dtype=bool)
    none = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=complex), np.zeros(0), np.zeros(0, dtype=np.int64),
            np.zeros(0, dtype=complex))
    if len(z) == 0:
        return ok, none
    nx, pv = _neighbours(beg, m)
    # counter-clockwise order (shoelace), so that convex vertices turn left
    area2 = _group_reduce(np.add, (np.conj(z) * z[nx]).imag, beg, m)
    cw = area2[owner] < 0
    if cw.any():
        j = np.arange(len(z))
        z = z[np.where(cw, 2 * beg[owner] + m[owner] - 1 - j, j)]
    e1 = z[nx] - z
    e0 = e1[pv]
    l1 = _norm(e1)
    turn = np.angle(np.conj(e0) * e1)
    fits = turn > TAU / (nmax + 0.5)
    nn = np.zeros(len(z), dtype=np.int64)
    nn[fits] = np.rint(TAU / turn[fits])
    # a convex vertex of a union of convex polygons is a vertex of one of them, and the edge
    # to the next convex vertex is that polygon's whole edge: runs of n-gon vertices
    arc = fits & (nn >= nmin) & (np.abs(turn * nn - TAU) <= rtol)
    link = arc & arc[nx] & (nn == nn[nx])
    start = arc & ~link[pv]
    end = arc & ~link
    ss, se = np.flatnonzero(start), np.flatnonzero(end)
    if len(ss) == 0:
        return ok, none
    ro = owner[ss]
    rc = np.bincount(ro, minlength=P)
    rb = np.cumsum(rc) - rc
    # a run may wrap round the outline's first vertex: then it ends at the polygon's first end
    wrap = (se[rb[ro]] < ss[rb[ro]]).astype(np.int64)
    i = np.arange(len(ss)) - rb[ro]
    run_end = se[rb[ro] + (i + wrap) % rc[ro]]
    L = (run_end - ss) % m[ro] + 1  # vertices in the run
    rn = nn[ss]
    ok = (rc > 0) & (m >= 3)
    bad = np.zeros(P, dtype=bool)
    bad[ro[(L < 2) | (L > rn)]] = True  # one vertex does not fix an n-gon
    lo = ss
    sid = np.repeat(np.arange(len(ss)), L)
    t = np.arange(len(sid)) - np.repeat(np.cumsum(L) - L, L)
    b0 = beg[ro][sid]
    pos = b0 + (lo[sid] - b0 + t) % m[ro][sid]
    cover = np.bincount(pos, minlength=len(z))
    # every other outline vertex a reflex one between two runs
    inpoly = ok[owner]
    gap = (cover == 0) & inpoly
    bad[owner[(cover > 1) & inpoly]] = True
    bad[owner[gap & ((turn >= 0) | (cover[pv] != 1) | (cover[nx] != 1))]] = True
    # each run's n-gon from its first edge (a whole edge): centre an apothem inside its middle
    rR = l1[ss] / (2 * np.sin(np.pi / np.maximum(rn, 3)))
    u = e1[ss] / l1[ss]
    rcen = z[ss] + e1[ss] / 2 + 1j * u * rR * np.cos(np.pi / np.maximum(rn, 3))
    cs = (z[lo] - rcen) / rR
    rtl = rtol * np.maximum(rR, 1e-3)
    # all of a run's vertices on its n-gon's circle
    off = np.abs(_norm(z[pos] - rcen[sid]) - rR[sid]) > rtl[sid]
    bad[ro[sid[off]]] = True
    # runs of one n-gon seen in several arcs: same n, centre and radius, vertices aligned
    a, b = _pairs(ro, P)
    same = (rn[a] == rn[b]) & (_norm(rcen[a] - rcen[b]) <= rtl[a]) & (np.abs(rR[a] - rR[b]) <= rtl[a])
    a, b = a[same], b[same]
    k = np.angle(cs[b] * np.conj(cs[a])) * rn[a] / TAU
    al = np.abs(k - np.rint(k)) * TAU / rn[a] * rR[a] <= rtl[a]
    parent = np.arange(len(ss))
    np.minimum.at(parent, a[al], b[al])
    root = parent == np.arange(len(ss))
    gid = (np.cumsum(root) - 1)[parent]
    ng = np.flatnonzero(root)
    # each run's vertex 0 in the numbering of its n-gon (from the root run's span start)
    dp = np.rint(np.angle(cs * np.conj(cs[parent])) * rn / TAU).astype(np.int64) % rn
    G = len(ng)
    g_own, g_c, g_R, g_n, g_cs = ro[ng], rcen[ng], rR[ng], rn[ng], cs[ng]
    gbeg = np.cumsum(g_n) - g_n
    gi = np.repeat(np.arange(G), g_n)
    tab, toff = _roots(g_n)
    gk = np.arange(len(gi)) - gbeg[gi]
    gv = g_c[gi] + tab[toff[gi] + gk] * (g_cs * g_R)[gi]
    kv = (t + dp[sid]) % rn[sid]
    vis = np.zeros(len(gv), dtype=bool)
    vis[gbeg[gid[sid]] + kv] = True
    # each vertex of n-gon g against every other n-gon h of its polygon: inside h?
    pg, ph = _pairs(g_own, P)
    inside = np.zeros(len(gv), dtype=bool)
    strictly = np.zeros(len(gv), dtype=bool)
    if len(pg):
        cnt = g_n[pg]
        rep = np.repeat(np.arange(len(pg)), cnt)
        vi = gbeg[pg][rep] + np.arange(len(rep)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        h = ph[rep]
        q = (gv[vi] - g_c[h]) * np.conj(g_cs[h])  # in h's frame: its vertex 0 on the +x axis
        s = np.floor(np.angle(q) * g_n[h] / TAU).astype(np.int64) % g_n[h]
        htab, hoff = _roots(g_n, half=True)
        proj = (q * np.conj(htab[hoff[h] + s])).real  # along the normal of the edge q faces
        apo = (g_R * np.cos(np.pi / g_n))[h]
        htol = rtol * np.maximum(g_R, 1e-3)[h]
        inside = np.bincount(vi, weights=proj <= apo + htol, minlength=len(gv)) > 0
        strictly = np.bincount(vi, weights=proj < apo - htol, minlength=len(gv)) > 0
    wrong = (vis & strictly) | (~vis & ~inside)
    bad[g_own[gi[wrong]]] = True
    # the reflex vertex between two spans lies on the edge leaving the span before it and on
    # the edge entering the span after it
    gp = np.flatnonzero(gap & ~bad[owner])
    if len(gp):
        sp = np.zeros(len(z), dtype=np.int64)
        sp[pos] = sid
        kk = np.zeros(len(z), dtype=np.int64)
        kk[pos] = kv
        for nb, dk in ((pv[gp], 1), (nx[gp], -1)):
            g = gid[sp[nb]]
            p0 = gv[gbeg[g] + kk[nb]]
            ed = gv[gbeg[g] + (kk[nb] + dk) % g_n[g]] - p0
            w = (z[gp] - p0) * np.conj(ed)
            el2 = (ed * np.conj(ed)).real
            off = np.abs(w.imag) / np.sqrt(el2) > rtol * np.maximum(g_R[g], 1e-3)
            bad[owner[gp[off | (w.real <= 0) | (w.real >= el2)]]] = True
    ok &= ~bad
    keep = ok[g_own]
    return ok, (g_own[keep], g_c[keep], g_R[keep], g_n[keep], gv[np.repeat(keep, g_n)])


def regular_polygons(polys: np.ndarray, rtol: float = 1e-6):
    """Which polygons are regular n-gons without holes (n >= 8: flattened round pads), with their
    centre (k, 2), circumradius and n. Vectorised over all polygons."""
    z, owner, beg, m = outline_table(polys)
    ok, c, R = _regular(z, owner, beg, m, rtol)
    return ok, _xy(c), R, m


def _sub_table(z, beg, m, sel):
    """The outline table of polygons ``sel`` only."""
    ms = m[sel]
    bs = np.cumsum(ms) - ms
    o = np.repeat(np.arange(len(sel)), ms)
    return z[beg[sel][o] + np.arange(len(o)) - bs[o]], o, bs, ms


def _ngon_levels(R, n, pen: float, step: float):
    """Apothem and number of rings (0 when the pen does not fit) of regular n-gons."""
    a = R * np.cos(np.pi / np.maximum(n, 3))
    room = a - pen / 2
    nlev = np.where(room > 1e-9, np.floor((room - 1e-9) / np.maximum(step, 1e-12)).astype(np.int64) + 1, 0)
    return a, nlev


def _round_paths(z, vbeg, c, R, n, pen: float, step: float, outer_tol: float, inner_tol: float):
    """The closed-form fill of regular n-gons (complex vertices z[vbeg[i]:vbeg[i] + n[i]], centre
    c, each needing at least one ring): per n-gon its rings, outermost first, each entered at the
    n-gon's vertex 0 (a radial step in from the ring outside it), then its centre. Returns
    (coordinates (rows, 2), path starts), path i being rows starts[i]:starts[i + 1]."""
    if len(n) == 0:
        return np.zeros((0, 2)), np.zeros(1, dtype=np.int64)
    a, nl = _ngon_levels(R, n, pen, step)
    # rings: n-gon p, level k = 0..nl-1, at apothem a - pen/2 - k step; then the centre
    rp = np.repeat(np.arange(len(n)), nl)
    rk = np.arange(len(rp)) - np.repeat(np.cumsum(nl) - nl, nl)
    scale = (a[rp] - pen / 2 - rk * step) / a[rp]
    rho = R[rp] * scale  # ring circumradius
    nsr = n[rp]
    tol = np.where(rk == 0, outer_tol, inner_tol)
    # keep every m-th vertex where that moves the ring by at most tol (largest fitting divisor)
    m = np.ones(len(rp), dtype=np.int64)
    for cand in (2, 3, 4, 6, 8, 12, 16):
        fits = (nsr % cand == 0) & (nsr >= 6 * cand) & (rho * (1 - np.cos(np.pi * cand / nsr)) <= tol)
        m[fits] = cand
    nv = nsr // m + 1  # with the closing vertex
    per = np.bincount(rp, weights=nv, minlength=len(n)).astype(np.int64) + 1  # rows per path
    starts = np.r_[0, np.cumsum(per)]
    rows = np.empty((int(starts[-1]), 2))  # owned here: paths slice it (slices of views cost more)
    out = rows.view(np.complex128).reshape(-1)
    ring_first = np.cumsum(nv) - nv  # of each ring, counting ring rows only
    rstart = starts[rp] + ring_first - ring_first[(np.cumsum(nl) - nl)[rp]]
    rr = np.repeat(np.arange(len(rp)), nv)
    j = np.arange(len(rr)) - ring_first[rr]
    p = rp[rr]
    cp = c[p]
    out[rstart[rr] + j] = cp + (z[vbeg[p] + (j * m[rr]) % nsr[rr]] - cp) * scale[rr]
    out[starts[1:] - 1] = c
    return rows, starts


def round_fills(polys: np.ndarray, pen: float, step: float, max_rings: int, outer_tol: float,
                inner_tol: float):
    """fill_rings for regular n-gon pads, in closed form and already chained into one path each.

    A regular n-gon eroded by d is the same n-gon with its apothem less d, so every ring is the
    pad's outline scaled about its centre. A pad's path is its outer ring, a radial step in to the
    next ring and so on, ending at the centre (which covers what the last ring leaves: less than
    the pen's radius). The pad is convex, so every step stays where the pen's centre may go.
    Inner rings keep every m-th vertex while that moves the pen by at most ``inner_tol``.
    Returns (coordinates per pad path, which pads are handled here: those that need fewer than
    ``max_rings`` rings; the others keep their hatched core and go through fill_rings).
    """
    z, owner, beg, m = outline_table(polys)
    ok, c, R = _regular(z, owner, beg, m)
    _, nlev = _ngon_levels(R, m, pen, step)
    sel = np.flatnonzero(ok & (nlev > 0) & (nlev < max_rings))
    out, starts = _round_paths(z, beg[sel], c[sel], R[sel], m[sel], pen, step, outer_tol, inner_tol)
    s = starts.tolist()
    return [out[b:e] for b, e in zip(s[:-1], s[1:])], sel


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

    def __init__(self):
        self.rows, self.counts, self._length = [], [], 0.0

    def add_rows(self, rows: np.ndarray, starts: np.ndarray) -> None:
        if len(starts) > 1:
            self.rows.append(rows[: starts[-1]])
            self.counts.append(np.diff(starts))
            self._length += _rows_length(rows, starts)

    def add_paths(self, paths: list[Path]) -> None:
        if paths:
            self.rows.append(np.concatenate([p.coords for p in paths]))
            self.counts.append(np.fromiter((len(p.coords) for p in paths), dtype=np.int64, count=len(paths)))
            self._length += total_length(paths)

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
                coverage: str | bool = "raster", defer_coverage: bool = False) -> Toolpaths:
    """Pen strokes that print ``layer``'s copper: traces followed, pads and pours filled.

    ``overlap`` is the fraction of the pen width that neighbouring passes share (the step between
    passes is pen * (1 - overlap)); pads get up to ``max_rings`` concentric rings and a hatch
    inside the last one. ``coverage`` measures coverage and spill (a union of all strokes) into
    the stats: "raster" (fast estimate), "exact" (shapely union, slow) or False; with
    ``defer_coverage`` it is left to the returned ``Toolpaths.measure``, for the caller to run.
    """
    pen = float(pen_width_mm)
    if pen <= 0:
        raise ValueError("pen width must be positive")
    step = pen * (1.0 - overlap)
    name = source_name(layer)
    t0 = time.perf_counter()
    timing = {}
    paths: list[Path] = []
    ink = _Blocks()  # the paths' points again, block by block (for the length and the estimate)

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
    reg, c, R = _regular(z, owner, beg, m)
    _, nlev = _ngon_levels(R, m, pen, step)
    fast = np.flatnonzero(reg & (nlev > 0) & (nlev < max_rings))
    rows, starts = _round_paths(z, beg[fast], c[fast], R[fast], m[fast], pen, step, SIMPLIFY_MM, inner_tol)
    paths += _row_paths(rows, starts, f"{name} pad fill")
    ink.add_rows(rows, starts)
    # unions of round flashes: every flash filled as a round pad (the overlaps twice), where every
    # flash fits the pen and needs fewer than max_rings rings
    cand = np.flatnonzero(~reg & (m >= 3))
    ok = np.zeros(n_pads, dtype=bool)
    ok_c, (g_own, g_c, g_R, g_n, g_z) = ngon_unions(*_sub_table(z, beg, m, cand))
    ok[cand] = ok_c
    g_own = cand[g_own]
    _, g_lev = _ngon_levels(g_R, g_n, pen, step)
    unfit = np.bincount(g_own, weights=(g_lev == 0) | (g_lev >= max_rings), minlength=n_pads) > 0
    ok &= ~unfit
    use = ok[g_own]
    g_beg = (np.cumsum(g_n) - g_n)[use]
    rows, starts = _round_paths(g_z, g_beg, g_c[use], g_R[use], g_n[use], pen, step, SIMPLIFY_MM, inner_tol)
    paths += _row_paths(rows, starts, f"{name} pad fill")
    ink.add_rows(rows, starts)
    fast = np.r_[fast, np.flatnonzero(ok)]
    rest = np.ones(n_pads, dtype=bool)
    rest[fast] = False
    rest = np.flatnonzero(rest)
    rings, rown, cores, safe, depth = fill_rings(pads[rest], pen, step, max_rings, detail=True)
    filled = np.zeros(n_pads, dtype=bool)
    filled[fast] = True
    filled[rest[rown]] = True
    narrow_pads = ~filled
    if len(rings):
        shapely.prepare(safe)
        thin = shapely.simplify(rings, np.where(depth > pen / 2 + 1e-9, inner_tol, SIMPLIFY_MM),
                        preserve_topology=False)
        coords, closed = chain_rings(thin, rown, safe, depth, pen)
        new = [Path(c, "print", f"{name} pad fill", f) for c, f in zip(coords, closed)]
        ink.add_paths(new)
        paths += new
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
        measure = functools.partial(_measure_print, d, narrow, pads[narrow_pads], layer.pads, copper, ink.flat(),
                                    pen, coverage)

    timing["total_s"] = time.perf_counter() - t0
    if coverage and not defer_coverage:
        stats.update(measure())
        timing["total_s"] = time.perf_counter() - t0
    stats["timing"] = {k: round(v, 4) for k, v in timing.items()}
    return Toolpaths(paths, stats, measure if defer_coverage else None)


def _measure_print(draws, narrow, narrow_pads, pads, dark, paths, pen, method) -> dict:
    t0 = time.perf_counter()
    excluded = narrow_area(draws, narrow, narrow_pads, pads)
    out = measure_coverage(dark, paths, pen, excluded, method=method)
    out["coverage_s"] = round(time.perf_counter() - t0, 4)
    return out


def dark_runs(layer) -> tuple:
    """``layer.dark_runs``, or one dark run of ``layer.dark`` for a layer without them."""
    runs = getattr(layer, "dark_runs", None)
    if runs is None:
        return ((True, np.array([layer.dark], dtype=object)),)
    return runs


def _is_runs(dark) -> bool:
    return isinstance(dark, tuple)


def paint(runs) -> shapely.geometry.base.BaseGeometry:
    """The dark area of polarity runs ``(is_dark, geoms)``: each run's union added (dark) or cut
    (clear) in order."""
    out = shapely.Polygon()
    for is_dark, geoms in runs:
        g = shapely.union_all(np.asarray(geoms, dtype=object))
        out = out.union(g) if is_dark else out.difference(g)
    return out


def narrow_area(draws, narrow: np.ndarray, narrow_pads: np.ndarray, pads):
    """Copper of the left-out features that nothing printed overlaps (pads excluded)."""
    g = []
    if narrow.any():
        seg = draws.segments[narrow]
        lines = shapely.linestrings(seg.reshape(-1, 2), indices=np.repeat(np.arange(len(seg)), 2))
        g.append(shapely.buffer(lines, draws.widths[narrow] / 2, quad_segs=QUAD_SEGS))
    if len(narrow_pads):
        g.append(narrow_pads)
    if not g:
        return shapely.Polygon()
    u = shapely.union_all(np.concatenate(g))
    return u.difference(shapely.union_all(shapely.get_parts(pads)).difference(u)) if narrow.any() else u


def _as_flat(paths) -> tuple[np.ndarray, np.ndarray]:
    """(points, rows per path) of a list of paths, or the pair itself."""
    if isinstance(paths, tuple):
        return paths
    if not paths:
        return np.zeros((0, 2)), np.zeros(0, dtype=np.int64)
    return (np.concatenate([p.coords for p in paths]),
            np.fromiter((len(p.coords) for p in paths), dtype=np.int64, count=len(paths)))


def ink_area(paths, pen: float, grid_size: float | None = 1e-4):
    """The area the pen marks: every stroke buffered by half the pen width, unioned (exact, slow).

    ``grid_size`` snaps the union to a 0.1 um grid, which keeps GEOS robust on the many nearly
    coincident edges of neighbouring passes.
    """
    xy, n = _as_flat(paths)
    if len(n) == 0:
        return shapely.Polygon()
    one = n == 1  # a single point as a line of no length
    if one.any():
        st = np.cumsum(n) - n
        xy = np.insert(xy, st[one] + 1, xy[st[one]], axis=0)
        n = np.maximum(n, 2)
    ink = shapely.buffer(shapely.linestrings(xy, indices=np.repeat(np.arange(len(n)), n)), pen / 2,
                         quad_segs=QUAD_SEGS)
    bad = ~shapely.is_valid(ink)
    ink[bad] = shapely.make_valid(ink[bad])
    return shapely.union_all(ink, grid_size=grid_size)


def measure_coverage(dark, paths, pen: float, excluded=None, method: str = "raster",
                     max_pixels: float | None = None) -> dict:
    """Coverage of the copper (less ``excluded``) by the ink, and spill of ink outside the copper.

    ``dark`` is the copper: a geometry, or polarity runs ``(is_dark, geoms)`` as
    ``Layer.dark_runs`` holds them (painted in order; the raster method never unions them).
    ``paths``: a list of Path, or (points (n, 2), points per path).
    ``method="exact"`` unions the buffered strokes with shapely (seconds on a large board);
    ``"raster"`` renders copper and strokes (round caps and joins, antialiased) with Agg at a
    pixel of max(pen/8, what keeps the image under ``max_pixels``) and compares coverage per
    pixel: within about 0.1 percent of exact on coverage (chibi, 0.026 mm pixel: 0.99742 against
    0.99752; the synthetic board of 20,000 traces, 0.082 mm: 0.99952 against 0.99946), while its
    spill has a floor of edge noise that grows with the pixel (0.004 percent of the copper area on
    chibi, 0.49 percent on the synthetic board, both about 0.001 percent exact; at 3e6 pixels,
    0.16 mm, the synthetic board read 1.55 percent). Overlapping primitives of the runs add up in
    antialiased edge pixels: copper +0.08 percent on chibi. 12e6 pixels cost about 180 MB.
    By default ``max_pixels`` grows with the strokes' vertices (5 pixels a vertex, from 3e6 to
    12e6), so the pixels cost about the same share of the estimate as the strokes: chibi's
    0.1 M vertices get 3e6 (0.05 mm: 0.99732, spill 0.015 percent), the synthetic board's
    2.4 M get 12e6.
    """
    if excluded is not None and excluded.is_empty:
        excluded = None
    if method == "exact":
        if _is_runs(dark):
            dark = paint(dark)
        ink = ink_area(paths, pen)
        copper = dark if excluded is None else dark.difference(excluded)
        copper_mm2 = float(copper.area)
        covered = float(ink.intersection(copper, grid_size=1e-4).area)
        spill = float(ink.difference(dark, grid_size=1e-4).area)
        out = {"ink_mm2": float(ink.area)}
    elif method == "raster":
        runs = dark if _is_runs(dark) else ((True, np.array([dark], dtype=object)),)
        covered, spill, copper_mm2, out = _raster_coverage(runs, paths, pen, excluded, max_pixels)
    else:
        raise ValueError(f"unknown coverage method {method!r}")
    out.update({
        "coverage_method": method,
        "copper_mm2": copper_mm2,
        "coverage": covered / copper_mm2 if copper_mm2 else 1.0,
        "spill_mm2": spill,
        "spill_fraction": spill / copper_mm2 if copper_mm2 else 0.0,
    })
    return out


def _fill_path(geoms):
    """One matplotlib path of all rings of the polygons in ``geoms``, holes wound against their
    exteriors, so that Agg's nonzero fill paints the polygons' union (overlaps included) with the
    holes open. Only rings wound against the majority are reversed (GEOS writes exteriors
    clockwise), by their signed areas in numpy."""
    from matplotlib.path import Path as MPath

    g = np.asarray(geoms, dtype=object).ravel()
    if len(g) == 0:
        return None
    tid = shapely.get_type_id(g)
    if not np.all(tid == 3):
        g = shapely.get_parts(g)
        tid = shapely.get_type_id(g)
    g = g[(tid == 3) & ~shapely.is_empty(g)]
    if len(g) == 0:
        return None
    nint = shapely.get_num_interior_rings(g)
    if nint.any():
        rings, owner = shapely.get_rings(g, return_index=True)
        exterior = np.r_[True, owner[1:] != owner[:-1]]
        xy, idx = shapely.get_coordinates(rings, return_index=True)
    else:  # a polygon is its exterior ring
        xy, idx = shapely.get_coordinates(g, return_index=True)
        exterior = np.ones(len(g), dtype=bool)
    n = len(exterior)
    cnt = np.bincount(idx, minlength=n)
    beg = np.cumsum(cnt) - cnt
    x, y = xy[:, 0], xy[:, 1]
    cr = np.zeros(len(xy))
    cr[:-1] = x[:-1] * y[1:] - x[1:] * y[:-1]  # closed rings: the last vertex repeats the first
    cr[(beg + cnt - 1)[cnt > 0]] = 0.0
    ccw = np.bincount(idx, weights=cr, minlength=n) > 0
    want = ccw[exterior].sum() * 2 >= exterior.sum()  # the exteriors' majority winding
    flip = ccw != np.where(exterior, want, not want)
    if flip.any():
        j = np.arange(len(xy))
        rev = 2 * beg[idx] + cnt[idx] - 1 - j
        xy = np.take(xy, np.where(flip[idx], rev, j), axis=0)
    codes = np.full(len(xy), MPath.LINETO, dtype=np.uint8)
    codes[beg[cnt > 0]] = MPath.MOVETO
    return MPath(xy, codes)


def _stroke_path(xy: np.ndarray, n: np.ndarray):
    """One matplotlib path of all toolpaths, their points ``xy`` with ``n`` per path (a single
    point as a segment 1e-9 mm long: Agg draws nothing for a segment of no length), and the
    bounds of their points."""
    from matplotlib.path import Path as MPath

    x, y = xy[:, 0], xy[:, 1]  # (reductions along axis 0 of an (n, 2) array are slow)
    bounds = (float(x.min()), float(y.min()), float(x.max()), float(y.max()))
    if (n == 1).any():
        one = np.flatnonzero(n == 1)
        starts = np.cumsum(n) - n
        xy = np.insert(xy, starts[one] + 1, xy[starts[one]] + [1e-9, 0.0], axis=0)
        n = np.maximum(n, 2)
    codes = np.full(len(xy), MPath.LINETO, dtype=np.uint8)
    codes[np.cumsum(n) - n] = MPath.MOVETO
    path = MPath(xy, codes)
    # matplotlib would merge vertices within 1/9 px of a line: on rings of a few pixels that
    # pulls the pen's edge inwards (synthetic board at 0.16 mm pixels: coverage 0.9915 against
    # 0.9995 exact; unsimplified 0.99999), and rendering them all costs little more
    path.should_simplify = False
    return path, bounds


def _mpl_polygons(g):
    return _fill_path([g])


def _raster_coverage(runs, paths, pen, excluded, max_pixels):
    from matplotlib.backends.backend_agg import RendererAgg
    from matplotlib.transforms import Affine2D

    dark_geoms = [np.asarray(g, dtype=object).ravel() for d, g in runs if d]
    if not dark_geoms:
        return 0.0, 0.0, 0.0, {}
    b = shapely.total_bounds(np.concatenate(dark_geoms))
    if np.isnan(b).any():
        return 0.0, 0.0, 0.0, {}
    x0, y0, x1, y1 = b.tolist()
    strokes = None
    xy, n = _as_flat(paths)
    if len(n):
        strokes, (px0, py0, px1, py1) = _stroke_path(xy, n)
        x0, y0, x1, y1 = min(x0, px0), min(y0, py0), max(x1, px1), max(y1, py1)
    x0, y0, x1, y1 = x0 - pen, y0 - pen, x1 + pen, y1 + pen
    if max_pixels is None:
        max_pixels = min(max(3e6, 5.0 * len(xy)), 12e6)
    res = max(pen / 8, float(np.sqrt((x1 - x0) * (y1 - y0) / max_pixels)))
    w, h = int(np.ceil((x1 - x0) / res)), int(np.ceil((y1 - y0) / res))

    # under 2 px the pen's joins are drawn mitred (cheaper; what round joins add is < 0.2 px2)
    join = "round" if pen / res >= 2 else "miter"

    def render(path, width=None, box=None):
        """Alpha (rows, cols) of ``path`` filled (or stroked ``width`` px wide) on the pixel box
        (col0, row0 from the bottom, cols, rows), by default the whole image."""
        c0, r0, cw, ch = box or (0, 0, w, h)
        r = RendererAgg(cw, ch, 72)  # at 72 dpi a line width in points is in pixels
        gc = r.new_gc()
        gc.set_antialiased(True)
        gc.set_snap(False)  # matplotlib would move the vertices of small rectilinear paths
        tr = Affine2D().translate(-x0, -y0).scale(1 / res).translate(-c0, -r0)
        if width is None:
            gc.set_linewidth(0)
            r.draw_path(gc, path, tr, (0, 0, 0, 1))
        else:
            gc.set_linewidth(width)
            gc.set_capstyle("round")
            gc.set_joinstyle(join)
            r.draw_path(gc, path, tr, None)
        return np.asarray(r.buffer_rgba())[:, :, 3]

    cu = np.zeros((h, w), dtype=np.uint8)
    if len(runs) == 1:
        p = _fill_path(runs[0][1])
        if p is not None:
            cu = render(p)
    else:
        # runs in file order, each on the pixels of its bounding box: a dark run raises the
        # alpha there to its own, a clear one lowers it to its complement
        cu = cu.copy()
        for is_dark, geoms in runs:
            p = _fill_path(geoms)
            if p is None:
                continue
            bx = shapely.total_bounds(np.asarray(geoms, dtype=object))
            c0 = max(int(np.floor((bx[0] - x0) / res)) - 1, 0)
            r0 = max(int(np.floor((bx[1] - y0) / res)) - 1, 0)
            c1 = min(int(np.ceil((bx[2] - x0) / res)) + 1, w)
            r1 = min(int(np.ceil((bx[3] - y0) / res)) + 1, h)
            if c1 <= c0 or r1 <= r0:
                continue
            a = render(p, box=(c0, r0, c1 - c0, r1 - r0))
            sub = cu[h - r1:h - r0, c0:c1]  # image rows run from the top
            if is_dark:
                np.maximum(sub, a, out=sub)
            else:
                np.minimum(sub, 255 - a, out=sub)
    copper = cu
    if excluded is not None:
        ex = _fill_path([excluded])
        if ex is not None:
            copper = cu - np.minimum(cu, render(ex))
    ink = render(strokes, pen / res) if strokes is not None else np.zeros_like(cu)
    px = res * res / 255.0
    covered = np.minimum(ink, copper).sum(dtype=np.int64)
    spill = (ink - np.minimum(ink, cu)).sum(dtype=np.int64)
    return (float(covered * px), float(spill * px), float(copper.sum(dtype=np.int64) * px),
            {"raster_mm": res, "ink_mm2": float(ink.sum(dtype=np.int64) * px)})
