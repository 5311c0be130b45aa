"""The one geometry builder: what a parser found (``_Features``) to the polarity runs'
primitives, the pad area and the draws of a Layer."""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from ..layer import Draws
from .canvas import _Canvas, _grid_cell, _run_pads_union, _run_union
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


def _build(f: _Features) -> tuple[tuple, BaseGeometry, Draws, dict, BaseGeometry | None]:
    """(dark runs, pads, draws, unions, dark) of what a parser found: the polarity runs'
    primitives for ``Layer.dark_runs`` (in each run its flashes and regions, then its strokes),
    the pad area, the draws, the runs' unions made on the way (clear runs: they cut the pads;
    by index into the runs) and the dark area when it came for free (no strokes: it is the pad
    area), else None (``paint_runs`` makes it when it is asked for)."""
    f._count(0, None)
    n_runs = f.run + 1
    pad_parts: list[list] = [[] for _ in range(n_runs)]
    draw_parts: list[list] = [[] for _ in range(n_runs)]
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
            s_ap = d_ap[sel][~join]
            s_run = d_run[sel][~join]
            geoms = np.empty(len(lines), dtype=object)
            for a in np.unique(s_ap):
                m = s_ap == a
                r = ap_width[a] / 2
                geoms[m] = shapely.buffer(lines[m], r, quad_segs=circle_quad_segs(r, f.tol))
            for run in np.unique(s_run):
                draw_parts[run].extend(geoms[s_run == run])

        # other apertures: each segment swept by the aperture's convex outline (Minkowski sum)
        other = np.nonzero(~ap_round[d_ap[seg_draw]] & (ap_width[d_ap[seg_draw]] > 0))[0]
        if len(other):
            o_ap = d_ap[seg_draw[other]]
            o_run = d_run[seg_draw[other]]
            for a in np.unique(o_ap):
                hull = f.apertures[a].hull
                if hull is None:
                    continue
                m = other[o_ap == a]
                k = len(hull)
                s = draws.segments[m]
                cloud = np.concatenate([s[:, 0, None, :] + hull, s[:, 1, None, :] + hull], axis=1)
                mp = shapely.multipoints(cloud.reshape(-1, 2), indices=np.repeat(np.arange(len(m)), 2 * k))
                geoms = shapely.convex_hull(mp)
                runs_a = o_run[o_ap == a]
                for run in np.unique(runs_a):
                    draw_parts[run].extend(geoms[runs_a == run])

    # ---- flashes: one template per aperture, moved
    if f.flash_xy:
        xy = f.flash_points()
        f.check_range(xy, np.arange(len(xy)), f.flash_line)
        f_ap = np.asarray(f.flash_ap)
        f_run = np.asarray(f.flash_run)
        for a in np.unique(f_ap):
            tmpl = f.apertures[a].shape
            if tmpl.is_empty:
                continue
            m = f_ap == a
            geoms = _translated(tmpl, xy[m])
            runs_a = f_run[m]
            for run in np.unique(runs_a):
                pad_parts[run].extend(geoms[runs_a == run])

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
            for run in np.unique(r_run):
                pad_parts[run].extend(polys[r_run == run])

    # ---- polarity in file order: the pads now (printing needs them), the dark area when asked
    runs: list = []
    unions: dict = {}
    strokes = False
    run_geoms = []
    for run in range(n_runs):
        p, d = pad_parts[run], draw_parts[run]
        if not p and not d:
            continue
        geoms = np.empty(len(p) + len(d), dtype=object)
        geoms[:len(p)] = p
        geoms[len(p):] = d
        strokes = strokes or bool(d)
        run_geoms.append((run, geoms, len(p)))
    del pad_parts, draw_parts
    pads = _Canvas(_grid_cell([g for _, g, _ in run_geoms]))
    for run, geoms, n_pads in run_geoms:
        if f.run_dark[run]:
            pads.add(_run_pads_union(geoms, n_pads))
        else:
            whole = unions[len(runs)] = _run_union(geoms)
            if not whole.is_empty:
                pads.cut(whole)
        runs.append((bool(f.run_dark[run]), geoms))
    pad_area = pads.geometry()
    # without strokes both canvases would see the same unions in the same order
    return tuple(runs), pad_area, draws, unions, (None if strokes else pad_area)
