"""Closed forms for round pads: regular n-gons (flattened round flashes) and pads that are unions
of round flashes, found and filled in numpy without GEOS (GEOS costs some 50 us per buffer of a
pad).

A regular n-gon eroded by d is the same n-gon with its apothem less d, so every ring of its fill
is the pad's outline scaled about its centre (``round_paths``). A union of round flashes is
split back into its flashes (``ngon_unions``), each then filled as a round pad.
"""

from __future__ import annotations

import numpy as np
import shapely

TAU = 2.0 * np.pi

# Points are handled as complex numbers (x + iy) in the closed forms below: a (n, 2) float array
# viewed as complex gathers and scatters rows several times faster than fancy-indexing rows, and
# a rotation is one multiplication. np.hypot and np.abs(complex) are slow here: cnorm is sqrt.


def as_complex(xy: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(xy, dtype=float).view(np.complex128).reshape(-1)


def as_xy(z: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(z, dtype=np.complex128).view(float).reshape(-1, 2)


def cnorm(z: np.ndarray) -> np.ndarray:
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
    return as_complex(xy)[keep], np.repeat(np.arange(k), m), np.cumsum(m) - m, m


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


def regular_ngons(z, owner, beg, m, rtol: float = 1e-6):
    """Regular n-gons (n >= 8) of an outline table: (ok, centre, circumradius): all vertices at
    one distance from their mean and all edges of one length, within ``rtol``."""
    nx, _ = _neighbours(beg, m)
    mm = np.maximum(m, 1)
    c = _group_reduce(np.add, z, beg, m) / mm
    r = cnorm(z - c[owner])
    rmean = _group_reduce(np.add, r, beg, m) / mm
    dev = _group_reduce(np.maximum, np.abs(r - rmean[owner]), beg, m)
    e = cnorm(z[nx] - z)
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
    l1 = cnorm(e1)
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
    off = np.abs(cnorm(z[pos] - rcen[sid]) - rR[sid]) > rtl[sid]
    bad[ro[sid[off]]] = True
    # runs of one n-gon seen in several arcs: same n, centre and radius, vertices aligned
    a, b = _pairs(ro, P)
    same = (rn[a] == rn[b]) & (cnorm(rcen[a] - rcen[b]) <= rtl[a]) & (np.abs(rR[a] - rR[b]) <= rtl[a])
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
    ok, c, R = regular_ngons(z, owner, beg, m, rtol)
    return ok, as_xy(c), R, m


def sub_table(z, beg, m, sel):
    """The outline table of polygons ``sel`` only."""
    ms = m[sel]
    bs = np.cumsum(ms) - ms
    o = np.repeat(np.arange(len(sel)), ms)
    return z[beg[sel][o] + np.arange(len(o)) - bs[o]], o, bs, ms


def ngon_levels(R, n, pen: float, step: float):
    """Apothem and number of rings (0 when the pen does not fit) of regular n-gons."""
    a = R * np.cos(np.pi / np.maximum(n, 3))
    room = a - pen / 2
    nlev = np.where(room > 1e-9, np.floor((room - 1e-9) / np.maximum(step, 1e-12)).astype(np.int64) + 1, 0)
    return a, nlev


def round_paths(z, vbeg, c, R, n, pen: float, step: float, outer_tol: float, inner_tol: float):
    """The closed-form fill of regular n-gons (complex vertices z[vbeg[i]:vbeg[i] + n[i]], centre
    c, each needing at least one ring): per n-gon its rings, outermost first, each entered at the
    n-gon's vertex 0 (a radial step in from the ring outside it), then its centre. Returns
    (coordinates (rows, 2), path starts), path i being rows starts[i]:starts[i + 1]."""
    if len(n) == 0:
        return np.zeros((0, 2)), np.zeros(1, dtype=np.int64)
    a, nl = ngon_levels(R, n, pen, step)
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
