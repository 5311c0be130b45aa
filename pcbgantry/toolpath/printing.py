"""Pen printing of a copper layer: trace centrelines (more passes where a trace is wider than the
pen) and pad/pour fills (outline plus inward offsets, a hatch in the middle of large areas).

Every stroke keeps the pen's edge inside the copper: a trace of width w gets concentric loops of
its own buffer at distances from (w - pen)/2 down to pen/2 from the centreline (w > pen), or its
centreline (w == pen); a pad gets rings at depth pen/2, pen/2 + step, ... Features narrower than
the pen cannot be printed without spill and are left out and counted.
"""

from __future__ import annotations

import functools
import time

import numpy as np
import shapely

from ..parallel import geos_map
from .paths import Path, Toolpaths, as_lines, paths_from_lines, rings_of, source_name, total_length, where

QUAD_SEGS = 8  # arc flattening of offsets: 8 per quarter circle, as shapely's default
# Offset arcs are denser than a pen needs: dropping vertices within 1 um of the stroke halves the
# vertex count (less to plan and to measure) and moves the pen by no more than that.
SIMPLIFY_MM = 1e-3


def _thin(lines: np.ndarray) -> np.ndarray:
    return geos_map(shapely.simplify, lines, SIMPLIFY_MM, preserve_topology=False)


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


def merge_chains(lines: np.ndarray, widths: np.ndarray, first: np.ndarray):
    """Join chains of one width that meet end to end (degree-2 nodes), as shapely.line_merge does.

    Returns merged lines, their widths and, for the source, the first segment of a chain that
    starts or ends where the merged line starts (-1 when none does).
    """
    if len(lines) == 0:
        return lines, widths, first
    heads = shapely.get_coordinates(shapely.get_point(lines, 0)).tolist()
    tails = shapely.get_coordinates(shapely.get_point(lines, -1)).tolist()
    key_seg: dict[tuple, int] = {}
    for h, t, f in zip(heads, tails, first.tolist()):
        key_seg.setdefault(tuple(h), f)
        key_seg.setdefault(tuple(t), f)
    out_l, out_w, out_f = [], [], []
    for w in np.unique(widths):
        merged = shapely.get_parts(shapely.line_merge(shapely.multilinestrings(lines[widths == w])))
        mh = shapely.get_coordinates(shapely.get_point(merged, 0)).tolist()
        out_l.append(merged)
        out_w.append(np.full(len(merged), w))
        out_f.append(np.array([key_seg.get(tuple(h), -1) for h in mh], dtype=np.int64))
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


def _polygons(geoms: np.ndarray, owner: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The non-empty polygon parts of ``geoms`` and the owner of each."""
    parts, pi = shapely.get_parts(geoms, return_index=True)
    keep = (shapely.get_type_id(parts) == 3) & ~shapely.is_empty(parts)
    return parts[keep], owner[pi[keep]]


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

    safe = geos_map(shapely.buffer, polys, -pen / 2, quad_segs=QUAD_SEGS)
    cur, own = _polygons(safe, np.arange(len(polys)))
    for k in range(max_rings):
        if len(cur) == 0:
            break
        add(cur, own, pen / 2 + k * step)
        if k == max_rings - 1:
            break  # what is left is hatched
        nxt = geos_map(shapely.buffer, cur, -step, quad_segs=QUAD_SEGS)
        ended = shapely.is_empty(nxt)
        if ended.any():
            sl, so = _polygons(geos_map(shapely.buffer, cur[ended], -pen / 2, quad_segs=QUAD_SEGS), own[ended])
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


def regular_polygons(polys: np.ndarray, rtol: float = 1e-6):
    """Which polygons are regular n-gons without holes (n >= 8: flattened round pads), with their
    centre (k, 2), circumradius and n. Vectorised over all polygons."""
    k = len(polys)
    ok = np.zeros(k, dtype=bool)
    centre, radius, nside = np.zeros((k, 2)), np.zeros(k), np.zeros(k, dtype=np.int64)
    if k == 0:
        return ok, centre, radius, nside
    ext = shapely.get_exterior_ring(polys)
    xy, idx = shapely.get_coordinates(ext, return_index=True)
    cnt = np.bincount(idx, minlength=k)
    end = np.cumsum(cnt)
    beg = end - cnt
    last = np.zeros(len(xy), dtype=bool)
    last[end[cnt > 0] - 1] = True
    v, vi = xy[~last], idx[~last]  # distinct vertices (the closing one dropped)
    nd = np.bincount(vi, minlength=k)
    has = nd > 0
    c = np.zeros((k, 2))
    c[has] = np.add.reduceat(v, np.r_[0, np.cumsum(nd)[:-1]][has]) / nd[has, None]
    r = np.hypot(*(v - c[vi]).T)
    rmean = np.zeros(k)
    rmean[has] = np.add.reduceat(r, np.r_[0, np.cumsum(nd)[:-1]][has]) / nd[has]
    dev = np.zeros(k)
    np.maximum.at(dev, vi, np.abs(r - rmean[vi]))
    e = np.hypot(*np.diff(xy, axis=0).T)
    same = idx[1:] == idx[:-1]
    e, ei = e[same], idx[1:][same]
    emean = np.bincount(ei, weights=e, minlength=k) / np.maximum(nd, 1)
    edev = np.zeros(k)
    np.maximum.at(edev, ei, np.abs(e - emean[ei]))
    tol = rtol * np.maximum(rmean, 1e-3)
    ok = (shapely.get_num_interior_rings(polys) == 0) & (nd >= 8) & (dev <= tol) & (edev <= tol)
    return ok, c, rmean, nd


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
    ok, c, R, n = regular_polygons(polys)
    a = R * np.cos(np.pi / np.maximum(n, 3))  # apothem
    room = a - pen / 2
    nlev = np.where(room > 1e-9, np.floor((room - 1e-9) / step).astype(np.int64) + 1, 0)
    sel = np.flatnonzero(ok & (nlev > 0) & (nlev < max_rings))
    if len(sel) == 0:
        return [], sel
    ext = shapely.get_exterior_ring(polys[sel])
    xy, idx = shapely.get_coordinates(ext, return_index=True)
    cnt = np.bincount(idx, minlength=len(sel))
    vbeg = np.r_[0, np.cumsum(cnt)[:-1]]  # each pad's vertex 0 in xy
    nl, ns, cs, Rs, As = nlev[sel], n[sel], c[sel], R[sel], a[sel]
    # rings: pad p, level k = 0..nl-1, at apothem As - pen/2 - k step; then the centre
    rp = np.repeat(np.arange(len(sel)), nl)
    rk = np.arange(len(rp)) - np.repeat(np.cumsum(nl) - nl, nl)
    scale = (As[rp] - pen / 2 - rk * step) / As[rp]
    rho = Rs[rp] * scale  # ring circumradius
    nsr = ns[rp]
    tol = np.where(rk == 0, outer_tol, inner_tol)
    m = np.ones(len(rp), dtype=np.int64)
    for cand in (2, 3, 4, 6, 8, 12, 16):
        fits = (nsr % cand == 0) & (nsr // cand >= 6) & (rho * (1 - np.cos(np.pi * cand / nsr)) <= tol)
        m = np.where(fits, cand, m)
    nv = nsr // m + 1  # with the closing vertex
    # per path: its rings then the centre point
    per_pad = np.bincount(rp, weights=nv, minlength=len(sel)).astype(np.int64) + 1
    total = int(per_pad.sum())
    out = np.empty((total, 2))
    pstart = np.r_[0, np.cumsum(per_pad)[:-1]]
    # ring vertex rows
    rstart = pstart[rp] + (np.cumsum(nv) - nv) - (np.cumsum(nv) - nv)[np.r_[0, np.cumsum(nl)[:-1]]][rp]
    rr = np.repeat(np.arange(len(rp)), nv)
    j = np.arange(len(rr)) - np.repeat(np.cumsum(nv) - nv, nv)
    vj = (j * m[rr]) % nsr[rr]
    p = rp[rr]
    src = xy[vbeg[p] + vj]
    out[rstart[rr] + j] = cs[p] + (src - cs[p]) * scale[rr, None]
    out[pstart + per_pad - 1] = cs
    ends = (pstart + per_pad).tolist()
    return [out[b:e] for b, e in zip(pstart.tolist(), ends)], sel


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
    for r in range(1, int(rank.max()) + 1 if len(rank) else 0):
        s = np.flatnonzero(rank == r)
        rs = keep[s]
        ms = m[rs]
        g = np.repeat(np.arange(len(s)), ms)
        k = np.arange(len(g)) - np.repeat(np.cumsum(ms) - ms, ms)
        pts = xy[beg[rs][g] + k]
        d = np.hypot(*(pts - here[s - 1][g]).T)
        gb = np.r_[0, np.cumsum(ms)[:-1]]
        hit = np.flatnonzero(d == np.minimum.reduceat(d, gb)[g])
        first = hit[np.r_[True, g[hit][1:] != g[hit][:-1]]]
        rot[s] = k[first]
        here[s] = pts[first]
        short = d[first] <= np.maximum(depth[rs], depth[keep[s - 1]]) - pen / 2 - 1e-9
        join[s[short]] = True
        t = s[~short]
        if len(t):
            seg = shapely.linestrings(np.stack([here[t - 1], here[t]], 1).reshape(-1, 2),
                                      indices=np.repeat(np.arange(len(t)), 2))
            join[t] = geos_map(shapely.covered_by, seg, safe[o[t]])
    # every ring rotated to its entry vertex and closed, joined rings run on in one path
    ln = m[keep] + 1
    rr = np.repeat(np.arange(len(keep)), ln)
    k = np.arange(len(rr)) - np.repeat(np.cumsum(ln) - ln, ln)
    big = xy[beg[keep][rr] + (k + rot[rr]) % m[keep][rr]]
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
    centre = d0 == 0
    if centre.any():
        trace_lines.append(chains[centre])
        trace_src.append(np.flatnonzero(centre))
    for k in range(int(n_lev.max()) if len(n_lev) else 0):
        sel = np.flatnonzero(~centre & (n_lev > k))
        if len(sel) == 0:
            break
        loops = geos_map(shapely.buffer, chains[sel], d0[sel] - k * spacing[sel], quad_segs=QUAD_SEGS)
        parts, pi = shapely.get_parts(loops, return_index=True)
        r, ri = shapely.get_rings(parts, return_index=True)
        trace_lines.append(r)
        trace_src.append(sel[pi[ri]])
    if trace_lines:
        tl = np.concatenate(trace_lines)
        ts = np.concatenate(trace_src)
        labels = [where(name, int(src_line[i])) + f" trace {cw[i]:.3f} mm" for i in range(len(cw))]
        paths += paths_from_lines(_thin(tl), "print", [labels[i] for i in ts])
    n_trace_paths = len(paths)
    timing["traces_s"] = time.perf_counter() - t0 - timing["chain_s"]

    # --- pads and pours -----------------------------------------------------------------------
    t1 = time.perf_counter()
    pads = shapely.get_parts(np.asarray([layer.pads], dtype=object))
    pads = pads[(shapely.get_type_id(pads) == 3) & ~shapely.is_empty(pads)]
    n_pads = len(pads)
    inner_tol = max(SIMPLIFY_MM, INNER_TOL_FRACTION * (pen - step))
    round_paths, fast = round_fills(pads, pen, step, max_rings, SIMPLIFY_MM, inner_tol)
    paths += [Path(c, "print", "pad fill", False) for c in round_paths]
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
        thin = geos_map(shapely.simplify, rings, np.where(depth > pen / 2 + 1e-9, inner_tol, SIMPLIFY_MM),
                        preserve_topology=False)
        coords, closed = chain_rings(thin, rown, safe, depth, pen)
        paths += [Path(c, "print", "pad fill", f) for c, f in zip(coords, closed)]
    hl, _ = hatch(cores, step)
    paths += paths_from_lines(hl, "print", "pour hatch", closed=False)
    timing["pads_s"] = time.perf_counter() - t1

    # clear draws can cut through dark copper: keep strokes where the pen fits in what is left
    if n_draws and (~dark).any() and paths:
        safe = shapely.buffer(layer.dark, -pen / 2 * (1 - 1e-6), quad_segs=QUAD_SEGS)
        geoms = as_lines(paths)
        clipped = shapely.intersection(geoms, safe)
        parts, pi = shapely.get_parts(clipped, return_index=True)
        parts = shapely.line_merge(parts)
        parts, pj = shapely.get_parts(parts, return_index=True)
        srcs = [paths[i].source for i in pi[pj]]
        ok = shapely.length(parts) > 0
        paths = paths_from_lines(parts[ok], "print", [s for s, o in zip(srcs, ok) if o])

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
        "print_length_mm": total_length(paths),
    }

    # a plain function and its arguments, so it can be pickled to a worker process
    measure = functools.partial(_measure_print, d, narrow, pads[narrow_pads], layer.pads, layer.dark, paths,
                                pen, coverage)

    timing["total_s"] = time.perf_counter() - t0
    if coverage and not defer_coverage:
        stats.update(measure())
        timing["total_s"] = time.perf_counter() - t0
    stats["timing"] = {k: round(v, 4) for k, v in timing.items()}
    return Toolpaths(paths, stats, measure if coverage and defer_coverage else None)


def _measure_print(draws, narrow, narrow_pads, pads, dark, paths, pen, method) -> dict:
    t0 = time.perf_counter()
    excluded = narrow_area(draws, narrow, narrow_pads, pads)
    out = measure_coverage(dark, paths, pen, excluded, method=method)
    out["coverage_s"] = round(time.perf_counter() - t0, 4)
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


def ink_area(paths: list[Path], pen: float, grid_size: float | None = 1e-4):
    """The area the pen marks: every stroke buffered by half the pen width, unioned (exact, slow).

    ``grid_size`` snaps the union to a 0.1 um grid, which keeps GEOS robust on the many nearly
    coincident edges of neighbouring passes.
    """
    if not paths:
        return shapely.Polygon()
    ink = shapely.buffer(as_lines(paths), pen / 2, quad_segs=QUAD_SEGS)
    bad = ~shapely.is_valid(ink)
    ink[bad] = shapely.make_valid(ink[bad])
    return shapely.union_all(ink, grid_size=grid_size)


def measure_coverage(dark, paths: list[Path], pen: float, excluded=None, method: str = "raster",
                     max_pixels: float = 3e6) -> dict:
    """Coverage of the copper (less ``excluded``) by the ink, and spill of ink outside the copper.

    ``method="exact"`` unions the buffered strokes with shapely (seconds on a large board);
    ``"raster"`` renders copper and strokes (round caps and joins, antialiased) with Agg at a
    pixel of max(pen/8, what keeps the image under ``max_pixels``) and compares coverage per
    pixel: within about 0.1 percent of exact on coverage, while its spill has a floor of edge
    noise (about 0.03 percent of the copper area on a KiCad board at a 0.03 mm pixel).
    """
    if excluded is not None and excluded.is_empty:
        excluded = None
    if method == "exact":
        ink = ink_area(paths, pen)
        copper = dark if excluded is None else dark.difference(excluded)
        copper_mm2 = float(copper.area)
        covered = float(ink.intersection(copper, grid_size=1e-4).area)
        spill = float(ink.difference(dark, grid_size=1e-4).area)
        out = {"ink_mm2": float(ink.area)}
    elif method == "raster":
        covered, spill, copper_mm2, out = _raster_coverage(dark, paths, pen, excluded, max_pixels)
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


def _mpl_polygons(g):
    from matplotlib.path import Path as MPath

    rings = rings_of([shapely.orient_polygons(g)])
    xy, idx = shapely.get_coordinates(rings, return_index=True)
    codes = np.full(len(xy), MPath.LINETO, dtype=np.uint8)
    codes[np.r_[0, np.flatnonzero(np.diff(idx)) + 1]] = MPath.MOVETO
    return MPath(xy, codes)


def _raster_coverage(dark, paths, pen, excluded, max_pixels):
    from matplotlib.backends.backend_agg import RendererAgg
    from matplotlib.path import Path as MPath
    from matplotlib.transforms import Affine2D

    if dark.is_empty:
        return 0.0, 0.0, 0.0, {}
    x0, y0, x1, y1 = dark.bounds
    if paths:
        xy = np.concatenate([p.coords for p in paths])
        x0, y0 = min(x0, xy[:, 0].min()), min(y0, xy[:, 1].min())
        x1, y1 = max(x1, xy[:, 0].max()), max(y1, xy[:, 1].max())
    x0, y0, x1, y1 = x0 - pen, y0 - pen, x1 + pen, y1 + pen
    res = max(pen / 8, float(np.sqrt((x1 - x0) * (y1 - y0) / max_pixels)))
    w, h = int(np.ceil((x1 - x0) / res)), int(np.ceil((y1 - y0) / res))
    to_px = Affine2D().translate(-x0, -y0).scale(1 / res)

    def render(path, width=None):
        r = RendererAgg(w, h, 72)  # at 72 dpi a line width in points is in pixels
        gc = r.new_gc()
        gc.set_antialiased(True)
        if width is None:
            gc.set_linewidth(0)
            r.draw_path(gc, path, to_px, (0, 0, 0, 1))
        else:
            gc.set_linewidth(width)
            gc.set_capstyle("round")
            gc.set_joinstyle("round")
            r.draw_path(gc, path, to_px, None)
        return np.asarray(r.buffer_rgba())[:, :, 3]

    cu = render(_mpl_polygons(dark)).astype(np.int16)
    copper = cu if excluded is None else (cu - render(_mpl_polygons(excluded))).clip(min=0)
    ink = np.zeros_like(cu)
    if paths:
        n = np.array([len(p.coords) for p in paths])
        xy = np.concatenate([p.coords if len(p.coords) > 1 else np.repeat(p.coords, 2, 0) for p in paths])
        n = np.maximum(n, 2)
        codes = np.full(len(xy), MPath.LINETO, dtype=np.uint8)
        codes[np.r_[0, np.cumsum(n)[:-1]]] = MPath.MOVETO
        ink = render(MPath(xy, codes), pen / res).astype(np.int16)
    px = res * res / 255.0
    covered = float(np.minimum(ink, copper).sum(dtype=np.int64) * px)
    spill = float((ink - cu).clip(min=0).sum(dtype=np.int64) * px)
    return covered, spill, float(copper.sum(dtype=np.int64) * px), {"raster_mm": res, "ink_mm2": float(ink.sum(dtype=np.int64) * px)}
