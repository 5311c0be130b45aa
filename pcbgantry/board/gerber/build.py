"""The one geometry builder: what a parser found (``_Features``) to the polarity runs'
primitives, the pad area and the draws of a Layer."""

from __future__ import annotations

import functools

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from ..layer import Draws
from ..primitives import Primitives, spatial_order, take
from ..canvas import _Canvas, _grid_cell, _run_union
from .features import _Features
from .shapes import _polygonal, circle_quad_segs


def _translated(template: BaseGeometry, xy: np.ndarray) -> np.ndarray:
    """Copies of ``template`` moved to each row of ``xy``, in one shapely.transform call (a
    polygon's straight from its coordinates: half the time of cloning and moving)."""
    n = len(xy)
    if template.geom_type == "Polygon" and n:
        rings = [np.asarray(template.exterior.coords)] + [np.asarray(r.coords) for r in template.interiors]
        k = np.array([len(r) for r in rings])
        ring = np.concatenate(rings)
        coords = (ring[None, :, :] + xy[:, None, :]).reshape(-1, 2)  # the same sums transform makes
        ring_offsets = np.concatenate([[0], np.cumsum(np.tile(k, n))])
        poly_offsets = np.arange(n + 1) * len(k)
        return shapely.from_ragged_array(shapely.GeometryType.POLYGON, coords, (ring_offsets, poly_offsets))
    geoms = np.empty(n, dtype=object)
    geoms[:] = [template] * n
    counts = shapely.get_num_coordinates(geoms)
    offsets = np.repeat(xy, counts, axis=0)
    return shapely.transform(geoms, lambda c: c + offsets)


def _groups(*keys: np.ndarray):
    """(key values, indices) of the items grouped by equal ``keys`` (arrays of one length), in
    order of the keys; the indices of a group in file order. One sort, not a pass per group
    (a file may switch polarity a hundred thousand times)."""
    if not len(keys[0]):
        return
    order = np.lexsort(keys[::-1])
    k = np.stack([np.asarray(a)[order] for a in keys])
    cut = np.flatnonzero((k[:, 1:] != k[:, :-1]).any(axis=0)) + 1
    for idx in np.split(order, cut):
        yield tuple(int(np.asarray(a)[idx[0]]) for a in keys), idx


# A run's share of an aperture's objects below this is made with the other small shares in one
# call and handed out made (a file may switch polarity at every pad: tens of thousands of runs of
# one or two objects); a bigger share is kept as a recipe, made when it is painted.
SMALL_PIECE = 256


def _hand_out(groups, make, box_of, order_of, add) -> None:
    """Give each run its share of some objects: ``groups`` [(run, indices)], ``make(indices)``
    the objects' primitives, ``box_of(indices)`` their box, ``order_of(indices)`` their painting
    order, ``add(run, make, n, box, order)`` what takes a share (``Primitives.add_pads`` or
    ``add_strokes`` of the run)."""
    small = [(run, idx) for run, idx in groups if len(idx) < SMALL_PIECE]
    if small:
        made = make(np.concatenate([idx for _, idx in small]))
        b = shapely.bounds(made)
        starts = np.cumsum([0] + [len(idx) for _, idx in small])
        lo = np.minimum.reduceat(b[:, :2], starts[:-1], axis=0)
        hi = np.maximum.reduceat(b[:, 2:], starts[:-1], axis=0)
        for k, (run, idx) in enumerate(small):
            add(run, functools.partial(take, made[starts[k]:starts[k + 1]]), len(idx), np.r_[lo[k], hi[k]], None)
    for run, idx in groups:
        if len(idx) >= SMALL_PIECE:
            add(run, functools.partial(_subset, make, idx), len(idx), box_of(idx), order_of(idx))


# The recipes of a run's primitives (``Primitives``): module functions, so a Layer pickles.
def _subset(make, idx: np.ndarray, i: np.ndarray) -> np.ndarray:
    return make(idx[i])


def _buffered(lines: np.ndarray, r: np.ndarray, quad_segs: np.ndarray, i: np.ndarray) -> np.ndarray:
    """Strokes ``lines[i]`` of round apertures, radius ``r[i]``, in their order (one buffer call
    per arc setting)."""
    out = np.empty(len(i), dtype=object)
    q = quad_segs[i]
    for k in np.unique(q).tolist():
        m = q == k
        out[m] = shapely.buffer(lines[i[m]], r[i[m]], quad_segs=k)
    return out


def _flashed(template: BaseGeometry, xy: np.ndarray, i: np.ndarray) -> np.ndarray:
    """Flashes of ``template`` at ``xy[i]``."""
    return _translated(template, xy[i])


def _swept(seg: np.ndarray, hull: np.ndarray, i: np.ndarray) -> np.ndarray:
    """Segments ``seg[i]`` ((k, 2, 2)) swept by the convex outline ``hull`` (h, 2): the convex
    hull of the outline at both ends."""
    seg = seg[i]
    k = len(hull)
    cloud = np.concatenate([seg[:, 0, None, :] + hull, seg[:, 1, None, :] + hull], axis=1)
    mp = shapely.multipoints(cloud.reshape(-1, 2), indices=np.repeat(np.arange(len(seg)), 2 * k))
    return shapely.convex_hull(mp)


def _build(f: _Features) -> tuple[tuple, BaseGeometry, Draws, dict, BaseGeometry | None]:
    """(dark runs, pads, draws, unions, dark) of what a parser found: the polarity runs'
    primitives for ``Layer.dark_runs`` (in each run its flashes and regions, then its strokes),
    the pad area, the draws, the runs' unions made on the way (clear runs: they cut the pads;
    by index into the runs) and the dark area when it came for free (no strokes: it is the pad
    area), else None (``paint_runs`` makes it when it is asked for)."""
    f._count(0, None)
    n_runs = f.run + 1
    prims = [Primitives() for _ in range(n_runs)]
    ap_width = np.array([a.width for a in f.apertures] or [0.0])
    ap_round = np.array([a.round for a in f.apertures] or [True])

    # ---- draws: centreline segments, and strokes (chains of draws) for the geometry
    draws = Draws()
    if f.draw_n:
        counts = np.asarray(f.draw_n, dtype=np.int64)
        pts = f.draw_points()
        d_ap = np.asarray(f.draw_ap)
        d_run = np.asarray(f.draw_run)
        d_line = np.asarray(f.draw_line, dtype=np.int64)
        n_draw = len(counts)
        ends = np.cumsum(counts) - 1
        starts = ends - counts + 1
        draw_of_pt = np.repeat(np.arange(n_draw), counts)
        f.check_range(pts, draw_of_pt, f.draw_line)
        is_seg = draw_of_pt[:-1] == draw_of_pt[1:]
        i = np.nonzero(is_seg)[0]
        seg_draw = draw_of_pt[i]
        draws = Draws(
            segments=np.stack([pts[i], pts[i + 1]], axis=1),
            widths=ap_width[d_ap[seg_draw]],
            dark=np.asarray(f.run_dark)[d_run[seg_draw]],
            lines=d_line[seg_draw],
        )

        # round apertures: chain draws that continue each other into one linestring
        sel = np.nonzero(ap_round[d_ap] & (ap_width[d_ap] > 0))[0]
        if len(sel):
            first, last = pts[starts[sel]], pts[ends[sel]]
            join = np.zeros(len(sel), dtype=bool)
            join[1:] = ((d_ap[sel][1:] == d_ap[sel][:-1]) & (d_run[sel][1:] == d_run[sel][:-1])
                        & (first[1:] == last[:-1]).all(axis=1))
            stroke_of_draw = np.full(n_draw, -1)
            stroke_of_draw[sel] = np.cumsum(~join) - 1
            keep = stroke_of_draw[draw_of_pt] >= 0
            keep[starts[sel[join]]] = False
            lines = shapely.linestrings(pts[keep], indices=stroke_of_draw[draw_of_pt[keep]])
            s_first = pts[starts[sel[~join]]]
            s_ap = d_ap[sel][~join]
            s_r = ap_width[s_ap] / 2
            s_q = np.array([circle_quad_segs(r, f.tol) for r in s_r.tolist()], dtype=np.int64)
            _hand_out([(run, idx) for (run,), idx in _groups(d_run[sel][~join])],
                      functools.partial(_buffered, lines, s_r, s_q),
                      lambda idx: shapely.total_bounds(lines[idx]) + s_r[idx].max() * np.array([-1, -1, 1, 1]),
                      lambda idx: spatial_order(s_first[idx]),
                      lambda run, *a: prims[run].add_strokes(*a, exact=False))

        # other apertures: each segment swept by the aperture's convex outline (Minkowski sum)
        other = np.nonzero(~ap_round[d_ap[seg_draw]] & (ap_width[d_ap[seg_draw]] > 0))[0]
        if len(other):
            o_run, o_ap = d_run[seg_draw[other]], d_ap[seg_draw[other]]
            for (a,), of_a in _groups(o_ap):
                hull = f.apertures[a].hull
                if hull is None:
                    continue
                seg = draws.segments[other[of_a]]

                def box(idx, seg=seg, hull=hull):
                    e = seg[idx].reshape(-1, 2)
                    return np.r_[e.min(axis=0) + hull.min(axis=0), e.max(axis=0) + hull.max(axis=0)]

                _hand_out([(run, idx) for (run,), idx in _groups(o_run[of_a])],
                          functools.partial(_swept, seg, hull), box,
                          lambda idx, seg=seg: spatial_order(seg[idx, 0]),
                          lambda run, *a: prims[run].add_strokes(*a))

    # ---- flashes: one template per aperture, moved
    if f.flash_xy:
        xy = f.flash_points()
        f.check_range(xy, np.arange(len(xy)), f.flash_line)
        f_run = np.asarray(f.flash_run)
        for (a,), of_a in _groups(np.asarray(f.flash_ap)):
            tmpl = f.apertures[a].shape
            if tmpl.is_empty:
                continue
            at = xy[of_a]
            tb = np.asarray(tmpl.bounds)
            _hand_out([(run, idx) for (run,), idx in _groups(f_run[of_a])],
                      functools.partial(_flashed, tmpl, at),
                      lambda idx, at=at, tb=tb: np.r_[at[idx].min(axis=0) + tb[:2], at[idx].max(axis=0) + tb[2:]],
                      lambda idx, at=at: spatial_order(at[idx]),
                      lambda run, *a: prims[run].add_pads(*a))

    # ---- regions
    if f.region_rings:
        rings = [r for r in f.region_rings if len(r) >= 3]
        r_run = np.asarray([run for r, run in zip(f.region_rings, f.region_run) if len(r) >= 3])
        if rings:
            counts = [len(r) for r in rings]
            lr = shapely.linearrings(np.concatenate(rings), indices=np.repeat(np.arange(len(rings)), counts))
            polys = shapely.polygons(lr)
            bad = ~shapely.is_valid(polys)
            if bad.any():
                # cut-ins and rounding make rings touch themselves; make_valid keeps the
                # even-odd reading of the outline (a cut-in hole stays a hole)
                polys[bad] = [_polygonal(g) for g in shapely.make_valid(polys[bad])]
            for (run,), idx in _groups(r_run):
                g = polys[idx]
                b = shapely.bounds(g)
                prims[run].add_pads(functools.partial(take, g), len(idx), shapely.total_bounds(g),
                                    spatial_order((b[:, :2] + b[:, 2:]) / 2))

    # ---- polarity in file order: the pads now (printing needs them), the dark area when asked;
    # each run a chunk of primitives at a time (made, unioned, painted, dropped)
    runs: list = []
    unions: dict = {}
    made = [(run, p) for run, p in enumerate(prims) if len(p)]
    strokes = any(p.has_strokes for _, p in made)
    pads = _Canvas(_grid_cell([p.bounds for _, p in made]))
    for run, p in made:
        if f.run_dark[run]:
            for chunk in p.chunks(pads_only=True):
                pads.add(_run_union(chunk))
        else:
            cuts = unions[len(runs)] = [_run_union(chunk) for chunk in p.chunks()]
            for whole in cuts:
                if not whole.is_empty:
                    pads.cut(whole)
        runs.append((bool(f.run_dark[run]), p))
    pad_area = pads.geometry()
    # without strokes both canvases would see the same unions in the same order
    return tuple(runs), pad_area, draws, unions, (None if strokes else pad_area)
