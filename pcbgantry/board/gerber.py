"""Gerber (RS-274X) reader: a parser backend finds the graphics objects, one builder makes the Layer.

Two backends sit behind ``read_gerber``: gerbonara (default; fast and reads many CAD dialects) and
pygerber (its Parser2 command buffer; slower and stricter). Both feed the same ``_Features``
collector (everything in mm, arcs already flattened), so the geometry, the polarity rules and the
draw centrelines are built by one piece of code and the two backends cross-check each other.
With gerbonara, plain coordinate statements (D01/D02/D03 with X/Y/I/J) take a fast path in our
parser subclass that keeps gerbonara's state as gerbonara would and hands ``_Features`` numbers
instead of graphics objects; everything else is gerbonara's own code (tests compare the two).
Long runs of XnYnD0n statements are read a stretch at a time with numpy (``_fast_run``).

Geometry is built with shapely 2 array functions: strokes (chained draws of one aperture) are
buffered per aperture, flashes are copies of one template per aperture, and the primitives are
kept per polarity run (``Layer.dark_runs``). The pad area (flashes and regions; printing needs
it at once) is made here; the dark area (everything) only when it is asked for (``Layer.dark``,
``paint_runs``): it is most of a read's time and printing does not need it. Either way each run
of same-polarity objects is merged by one (disjoint-subset) union, a big run in two halves that
do not touch on two threads; a clear run is then subtracted from what was drawn before it (file
order). The image so far is kept as disjoint polygons with boxes (``_Canvas``), so each later
run only touches its neighbourhood and files that switch polarity thousands of times stay fast.
"""

from __future__ import annotations

import copy
import functools
import logging
import math
import re
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import shapely
import shapely.affinity
from shapely.geometry.base import BaseGeometry

from ..errors import InputError
from . import limits
from .detect import looks_like_gerber
from .layer import Draws, Layer
from .limits import MAX_COORD_MM

BACKENDS = ("gerbonara", "pygerber")

# One arc never needs more chords than this; beyond it the chord error grows (with a warning).
MAX_ARC_SEGMENTS = 10_000
# Upper bound on all flattened points of a layer, so a hostile file cannot exhaust memory.
MAX_POINTS = 20_000_000

_EMPTY = shapely.Polygon()
_INCH = 25.4


# --------------------------------------------------------------------------------------------
# small geometry helpers


def arc_segment_count(radius: float, sweep: float, tol: float) -> int:
    """Chords for an arc, GRBL's rule: floor(sweep r / 2 / sqrt(tol (2 r - tol))), at least one."""
    if radius <= tol / 2 or sweep <= 0.0:
        return 1
    return max(1, int(math.floor(0.5 * sweep * radius / math.sqrt(tol * (2.0 * radius - tol)))))


def flatten_arc(p1, p2, centre, clockwise: bool, tol: float):
    """Points (n+1, 2) along an arc, first and last exactly ``p1`` and ``p2``; and whether capped.

    Start and end at the same point mean a full circle (multi-quadrant mode; single-quadrant
    parsers drop such arcs before they get here). The radius is blended from the start radius to
    the end radius, since rounded file coordinates rarely put both ends on one circle.
    """
    x1, y1 = p1
    x2, y2 = p2
    cx, cy = centre
    r1 = math.hypot(x1 - cx, y1 - cy)
    r2 = math.hypot(x2 - cx, y2 - cy)
    a1 = math.atan2(y1 - cy, x1 - cx)
    a2 = math.atan2(y2 - cy, x2 - cx)
    tau = 2.0 * math.pi
    sweep = ((a1 - a2) if clockwise else (a2 - a1)) % tau
    r = max(r1, r2)
    if math.hypot(x2 - x1, y2 - y1) <= 1e-9 * max(1.0, r):
        sweep = tau
    n = arc_segment_count(r, sweep, tol)
    if sweep == tau:
        n = max(n, 3)  # a full circle needs a polygon, not a back-and-forth chord
    capped = n > MAX_ARC_SEGMENTS
    n = min(n, MAX_ARC_SEGMENTS)
    t = np.linspace(0.0, 1.0, n + 1)
    ang = a1 + (-sweep if clockwise else sweep) * t
    rad = r1 + (r2 - r1) * t
    pts = np.empty((n + 1, 2))
    pts[:, 0] = cx + rad * np.cos(ang)
    pts[:, 1] = cy + rad * np.sin(ang)
    pts[0] = (x1, y1)
    pts[-1] = (x2, y2)
    return pts, capped


def circle_quad_segs(radius: float, tol: float) -> int:
    """Segments per quarter circle so the polygon stays within ``tol`` of the circle (8..128)."""
    if radius <= tol:
        return 8
    half_step = math.acos(1.0 - tol / radius)
    return int(min(128, max(8, math.ceil((math.pi / 2) / (2.0 * half_step)))))


def _circle(d: float, tol: float, x: float = 0.0, y: float = 0.0) -> BaseGeometry:
    if d <= 0:
        return _EMPTY
    return shapely.Point(x, y).buffer(d / 2, quad_segs=circle_quad_segs(d / 2, tol))


def _rotate_pts(pts: np.ndarray, deg: float) -> np.ndarray:
    """Rotate (k, 2) points counter-clockwise about the origin (Gerber's rotation sense)."""
    if deg == 0:
        return pts
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return pts @ np.array([[c, s], [-s, c]])


def _rect(w: float, h: float, x: float = 0.0, y: float = 0.0, deg: float = 0.0) -> BaseGeometry:
    """A w x h rectangle centred on (x, y), then rotated about the origin by ``deg``."""
    if w <= 0 or h <= 0:
        return _EMPTY
    pts = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]]) + (x, y)
    return shapely.Polygon(_rotate_pts(pts, deg))


def _obround(w: float, h: float, tol: float) -> BaseGeometry:
    if w <= 0 or h <= 0:
        return _EMPTY
    r = min(w, h) / 2
    a = (w - h) / 2 if w > h else 0.0
    b = (h - w) / 2 if h > w else 0.0
    if a == 0 and b == 0:
        return _circle(w, tol)
    line = shapely.LineString([(-a, -b), (a, b)])
    return line.buffer(r, quad_segs=circle_quad_segs(r, tol))


def _regular_polygon(d: float, n: int, deg: float, x: float = 0.0, y: float = 0.0) -> BaseGeometry:
    """n-gon on a circle of diameter d about (x, y), first vertex at ``deg`` counter-clockwise."""
    n = int(round(n))
    if d <= 0 or n < 3:
        return _EMPTY
    a = np.radians(deg) + 2 * np.pi * np.arange(n) / n
    return shapely.Polygon(np.column_stack([x + d / 2 * np.cos(a), y + d / 2 * np.sin(a)]))


def _with_hole(shape: BaseGeometry, hole_d, tol: float) -> BaseGeometry:
    # A standard aperture's hole is transparent: it is cut from the flash only, not from the image.
    if hole_d and hole_d > 0:
        return shape.difference(_circle(hole_d, tol))
    return shape


def _polygonal(g: BaseGeometry) -> BaseGeometry:
    """Only the polygons of a geometry (make_valid may leave lines and points behind)."""
    if g.geom_type in ("Polygon", "MultiPolygon"):
        return g
    parts = [p for p in shapely.get_parts(g) if p.geom_type in ("Polygon", "MultiPolygon")]
    return shapely.union_all(parts) if parts else _EMPTY


@dataclass
class _Aperture:
    """An aperture resolved to geometry in mm at the origin."""

    shape: BaseGeometry  # flashed dark area (holes cut out)
    width: float  # stroke width: circle diameter; rectangle/obround smaller side; else hull's
    round: bool  # a stroke is the centreline buffered by width/2 (circles)
    hull: np.ndarray | None = None  # (k, 2) convex outline stroked by Minkowski sum otherwise

    @classmethod
    def from_shape(cls, shape: BaseGeometry, width: float | None = None) -> "_Aperture":
        shape = _polygonal(shape)
        hull = None
        if not shape.is_empty:
            h = shape.convex_hull
            if h.geom_type == "Polygon":
                hull = np.asarray(h.exterior.coords)[:-1]
        if width is None:
            if shape.is_empty:
                width = 0.0
            else:
                x0, y0, x1, y1 = shape.bounds
                width = min(x1 - x0, y1 - y0)
        return cls(shape, float(width), False, hull)

    @classmethod
    def circle(cls, d: float, hole_d, tol: float) -> "_Aperture":
        return cls(_with_hole(_circle(d, tol), hole_d, tol), float(max(d, 0.0)), True)


# --------------------------------------------------------------------------------------------
# what a parser found, in file order


class _Features:
    """Draws, flashes and regions in file order, in mm, with polarity runs.

    A *run* is a stretch of objects of one polarity; a new run starts at every polarity change.
    Inside a run order does not matter (a union), between runs it does (a clear run subtracts).
    """

    def __init__(self, path: str, tol: float):
        self.path = path
        self.tol = tol
        self.apertures: list[_Aperture] = []
        self._ap_index: dict = {}
        self._keep: list = []  # keeps keyed objects alive so id() keys stay unique
        self.run = -1
        self.run_dark: list[bool] = []
        # draws' points in file order: chunks of (k, 2) arrays, and straight draws' end points
        # gathered flat (x1, y1, x2, y2, ...) in _xy until an arc closes the chunk
        self.draw_chunks: list[np.ndarray] = []
        self._xy: list[float] = []
        self.draw_n: list[int] = []  # points per draw
        self.draw_ap: list[int] = []
        self.draw_run: list[int] = []
        self.draw_line: list[int] = []
        self.flash_xy: list[float] = []  # flat x, y, x, y, ...
        self.flash_ap: list[int] = []
        self.flash_run: list[int] = []
        self.flash_line: list[int] = []
        self.region_rings: list[np.ndarray] = []
        self.region_run: list[int] = []
        self.region_line: list[int] = []
        self.n_points = 0
        self.capped_arcs = 0
        self.counts = {"draws": 0, "flashes": 0, "regions": 0}  # D01 draws, D03 flashes, contours
        self.warnings: list[str] = []
        self.skipped: list[str] = []  # geometry skipped (lenient reads only), one per statement

    # apertures
    def aperture(self, key, obj, make: Callable[[], _Aperture], line: int | None = None) -> int:
        idx = self._ap_index.get(key)
        if idx is None:
            ap = make()
            self._check_size(ap.shape.bounds if not ap.shape.is_empty else (0, 0, 0, 0), line)
            idx = self._ap_index[key] = len(self.apertures)
            self.apertures.append(ap)
            self._keep.append(obj)
        return idx

    # checks
    def _check_size(self, values, line):
        for v in values:  # each one: NaN is out of range too
            limits.coord(v, "coordinate", self.path, line)

    def _count(self, n, line):
        self.n_points += n
        if self.n_points > MAX_POINTS:
            raise InputError(f"too many points after flattening arcs (more than {MAX_POINTS:,})",
                             self.path, line)

    def _check_region(self, n, line):
        if n > limits.MAX_REGION_VERTICES:
            raise InputError(f"region contour of {n:,} vertices (limit {limits.MAX_REGION_VERTICES:,}: "
                             "a pour this detailed is beyond what printing fills)", self.path, line)

    def check_range(self, xy: np.ndarray, owner: np.ndarray, lines) -> None:
        """All of ``xy`` (k, 2) within range, else InputError at the first bad object's line."""
        bad = np.nonzero(~(np.abs(xy) <= MAX_COORD_MM).all(axis=1))[0]  # NaN is out of range too
        if len(bad):
            k = owner[bad[0]]
            self._check_size(tuple(xy[bad[0]]), lines[k])

    def _run(self, dark: bool) -> int:
        if self.run < 0 or self.run_dark[self.run] != dark:
            self.run += 1
            self.run_dark.append(dark)
        return self.run

    def _flush_xy(self) -> None:
        if self._xy:
            self.draw_chunks.append(np.array(self._xy, dtype=float).reshape(-1, 2))
            self._xy = []

    def draw_points(self) -> np.ndarray:
        """All draws' points (n, 2) in file order (``draw_n`` of them per draw)."""
        self._flush_xy()
        if not self.draw_chunks:
            return np.zeros((0, 2))
        if len(self.draw_chunks) > 1:
            self.draw_chunks = [np.concatenate(self.draw_chunks)]
        return self.draw_chunks[0]

    def flash_points(self) -> np.ndarray:
        return np.array(self.flash_xy, dtype=float).reshape(-1, 2)

    # objects
    def line(self, x1, y1, x2, y2, ap: int, dark: bool, line: int):
        # coordinates of lines and flashes are range-checked in bulk by check_ranges()
        self.n_points += 2
        self._xy += (x1, y1, x2, y2)
        self.draw_n.append(2)
        self.draw_ap.append(ap)
        self.draw_run.append(self._run(dark))
        self.draw_line.append(line)

    def arc(self, p1, p2, centre, clockwise: bool, ap: int, dark: bool, line: int):
        self._check_size((*p1, *p2, *centre), line)
        pts, capped = flatten_arc(p1, p2, centre, clockwise, self.tol)
        self.capped_arcs += capped
        self._count(len(pts), line)
        self._flush_xy()
        self.draw_chunks.append(pts)
        self.draw_n.append(len(pts))
        self.draw_ap.append(ap)
        self.draw_run.append(self._run(dark))
        self.draw_line.append(line)

    def flash(self, x, y, ap: int, dark: bool, line: int):
        self.flash_xy += (x, y)
        self.flash_ap.append(ap)
        self.flash_run.append(self._run(dark))
        self.flash_line.append(line)

    def region_ring(self, ring: np.ndarray, dark: bool, line: int):
        """A contour of straight edges given as its outline points (k, 2), range-checked: the
        ring ``region`` makes of the same edges."""
        while len(ring) > 1 and (ring[-1] == ring[0]).all():
            ring = ring[:-1]
        self._check_region(len(ring), line)
        self._count(len(ring), line)
        self.region_rings.append(ring)
        self.region_run.append(self._run(dark))
        self.region_line.append(line)

    def region(self, segments, dark: bool, line: int):
        """``segments``: iterable of (p1, p2, None) for lines or (p1, p2, (clockwise, centre))."""
        pts = []
        for p1, p2, arc in segments:
            if arc is None:
                self._check_size((*p1, *p2), line)
                pts.append(np.array([p1], dtype=float))
            else:
                cw, c = arc
                self._check_size((*p1, *p2, *c), line)
                a, capped = flatten_arc(p1, p2, c, cw, self.tol)
                self.capped_arcs += capped
                pts.append(a[:-1])
        if not pts:
            return
        pts.append(np.array([p2], dtype=float))  # an unclosed contour keeps its last point
        ring = np.concatenate(pts)
        while len(ring) > 1 and (ring[-1] == ring[0]).all():
            ring = ring[:-1]  # the ring closes itself; a repeated start would be a 0-length edge
        self._check_region(len(ring), line)
        self._count(len(ring), line)
        self.region_rings.append(ring)
        self.region_run.append(self._run(dark))
        self.region_line.append(line)


# --------------------------------------------------------------------------------------------
# the one geometry builder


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


# GEOS's disjoint-subset union (shapely >= 2.1) first splits the inputs into groups that do not
# touch and unions each group alone: 1.6-3x faster than union_all on the corpus boards.
_union_all = getattr(shapely, "disjoint_subset_union_all", shapely.union_all)


def _union(parts) -> BaseGeometry:
    if not len(parts):
        return _EMPTY
    if len(parts) == 1:
        return parts[0]
    return _union_all(np.asarray(parts, dtype=object))


# A run of at least this many objects is unioned in two halves on two threads (below it the
# union takes a few tens of ms and the split would not pay)
SPLIT_UNION_MIN = 4000


def _components(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Connected components of the graph on 0..n-1 with edges (a[i], b[i]): a label per node,
    numbered in the order of each component's smallest node."""
    lab = np.arange(n)
    while True:
        la, lb = lab[a], lab[b]
        diff = la != lb
        if not diff.any():
            break
        a, b, la, lb = a[diff], b[diff], la[diff], lb[diff]
        np.minimum.at(lab, np.maximum(la, lb), np.minimum(la, lb))  # hook the larger root
        while True:  # point every node at its root (roots are the smallest nodes)
            nxt = lab[lab]
            if (nxt == lab).all():
                break
            lab = nxt
    return np.unique(lab, return_inverse=True)[1]


def _halves(geoms: np.ndarray) -> np.ndarray | None:
    """Split ``geoms`` into two sides with about the same number of vertices such that no
    geometry's box meets a box on the other side (so the sides' unions are disjoint and their
    parts together are the union of all); True marks side 0. None when no such split is even
    (a pour whose box covers the board puts everything in one group)."""
    tree = shapely.STRtree(geoms)
    i, j = tree.query(geoms)
    lab = _components(len(geoms), i, j)
    weight = np.bincount(lab, weights=shapely.get_num_coordinates(geoms))
    total = weight.sum()
    if weight.max() > 0.6 * total:
        return None
    # the heavy groups first, each to the lighter side; the rest in order of their first object
    # (a loop over Python floats: tens of thousands of groups on a big board)
    order = np.argsort(-weight, kind="stable")
    a0 = a1 = 0.0
    sides = []
    for w in weight[order].tolist():
        if a0 <= a1:
            sides.append(True)
            a0 += w
        else:
            sides.append(False)
            a1 += w
    side = np.empty(len(weight), dtype=bool)
    side[order] = sides
    return side[lab]


class _Parts:
    """Disjoint polygons (two halves' unions together) as an array, their multipolygon built
    only if it is needed (``_Canvas`` takes the parts as they are)."""

    def __init__(self, *geoms: BaseGeometry):
        parts = np.concatenate([shapely.get_parts(g) for g in geoms])
        self.parts = parts[(shapely.get_type_id(parts) == 3) & ~shapely.is_empty(parts)]

    @property
    def is_empty(self) -> bool:
        return len(self.parts) == 0

    @property
    def bounds(self) -> tuple:
        return tuple(shapely.total_bounds(self.parts))

    @functools.cached_property
    def geometry(self) -> BaseGeometry:
        if len(self.parts) == 0:
            return _EMPTY
        if len(self.parts) == 1:
            return self.parts[0]
        return shapely.multipolygons(self.parts)


def _geometry(g) -> BaseGeometry:
    return g.geometry if isinstance(g, _Parts) else g


def _run_union(geoms: np.ndarray) -> BaseGeometry | _Parts:
    """The union of one polarity run's primitives: a geometry, or ``_Parts`` where a big run was
    split into two halves that do not touch (``_halves``), each unioned on its own (the same
    polygons, in another order than one union of the run gives; two smaller unions are cheaper)."""
    # split whatever the number of cores, so the polygons' order does not depend on the machine
    if len(geoms) >= SPLIT_UNION_MIN:
        first = _halves(geoms)
        if first is not None:
            return _Parts(_union(geoms[first]), _union(geoms[~first]))
    return _union(geoms)


def _run_pads_union(geoms: np.ndarray, n_pads: int) -> BaseGeometry | _Parts:
    """The union of the first ``n_pads`` of a run's primitives (its flashes and regions). A big
    run is split as ``_run_union`` splits it (halves of all its primitives, so the pads' polygons
    come in the order they always came in)."""
    if n_pads == 0:
        return _EMPTY
    if len(geoms) >= SPLIT_UNION_MIN:
        first = _halves(geoms)
        if first is not None:
            pads, m = geoms[:n_pads], first[:n_pads]
            return _Parts(_union(pads[m]), _union(pads[~m]))
    return _union(geoms[:n_pads])


def paint_runs(runs, unions: dict | None = None) -> BaseGeometry:
    """The dark area of polarity runs ``(is_dark, geoms)`` in file order: each run's union added
    to (dark) or cut from (clear) the image so far. ``unions`` holds runs' unions already made
    (by index), so they are not made again. (What ``Layer.dark`` computes when first asked.)"""
    canvas = _Canvas(_grid_cell([np.asarray(geoms, dtype=object) for _, geoms in runs]))
    for k, (is_dark, geoms) in enumerate(runs):
        whole = unions.get(k) if unions else None
        if whole is None:
            whole = _run_union(np.asarray(geoms, dtype=object))
        if whole.is_empty:
            continue
        if is_dark:
            canvas.add(whole)
        else:
            canvas.cut(whole)
    return canvas.geometry()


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


class _Canvas:
    """The image so far as disjoint polygons with their bounding boxes.

    A run is merged with (dark) or cut from (clear) only the polygons whose boxes meet its box,
    so a file that switches polarity thousands of times (isolation cut pad by pad) costs the
    size of each neighbourhood, not of the whole board, per switch. The polygons are found
    through a uniform grid of ``cell`` mm (each polygon listed in the cells its box meets; one
    meeting more than ``GRID_MAX_CELLS`` cells is checked on every query instead), so a query
    costs its neighbourhood, not the number of polygons made so far; the box table grows by
    doubling. ``cell`` None: every query checks every box (a canvas of few runs).
    """

    GRID_MAX_CELLS = 64

    def __init__(self, cell: float | None = None):
        self.parts: list[BaseGeometry | None] = []
        self._boxes = np.zeros((16, 4))
        self._alive = np.zeros(16, dtype=bool)
        self.n = 0  # parts made so far (dead ones stay, as None, so their numbers stay valid)
        self.n_alive = 0
        self.cell = cell if cell is not None and math.isfinite(cell) and cell > 0 else None
        self.grid: dict[tuple[int, int], list[int]] = {}
        self.wide: list[int] = []  # parts listed in no cell (boxes over too many cells)
        self.tiled = False  # tiles share edges: then the parts need one union at the end
        self.whole: BaseGeometry | None = None  # a multipolygon of exactly the live parts, if known

    @property
    def boxes(self) -> np.ndarray:
        return self._boxes[:self.n]

    @property
    def alive(self) -> np.ndarray:
        return self._alive[:self.n]

    def _cells(self, x0, y0, x1, y1):
        """The grid cells a box meets (ix0, ix1, iy0, iy1), or None if more than GRID_MAX_CELLS."""
        c = self.cell
        ix0, ix1 = math.floor(x0 / c), math.floor(x1 / c)
        iy0, iy1 = math.floor(y0 / c), math.floor(y1 / c)
        if (ix1 - ix0 + 1) * (iy1 - iy0 + 1) > self.GRID_MAX_CELLS:
            return None
        return ix0, ix1, iy0, iy1

    def _near(self, g: BaseGeometry) -> np.ndarray:
        x0, y0, x1, y1 = g.bounds
        cells = self._cells(x0, y0, x1, y1) if self.cell is not None and self.n > 64 else None
        if cells is None:
            b = self.boxes
            return np.nonzero(self.alive & (b[:, 0] <= x1) & (b[:, 2] >= x0) & (b[:, 1] <= y1)
                              & (b[:, 3] >= y0))[0]
        ix0, ix1, iy0, iy1 = cells
        found: list[int] = []
        grid, alive = self.grid, self._alive
        for ix in range(ix0, ix1 + 1):
            for iy in range(iy0, iy1 + 1):
                ids = grid.get((ix, iy))
                if ids:
                    if len(ids) > 8:  # drop dead parts from a busy cell's list
                        live = [i for i in ids if alive[i]]
                        if len(live) < len(ids):
                            if live:
                                grid[(ix, iy)] = ids = live
                            else:
                                del grid[(ix, iy)]
                                continue
                    found += ids
        if self.wide:
            self.wide = [i for i in self.wide if alive[i]]
            found += self.wide
        if not found:
            return np.zeros(0, dtype=np.int64)
        idx = np.unique(np.asarray(found, dtype=np.int64))
        b = self._boxes[idx]
        ok = alive[idx] & (b[:, 0] <= x1) & (b[:, 2] >= x0) & (b[:, 1] <= y1) & (b[:, 3] >= y0)
        return idx[ok]

    TILE_VERTICES = 2000  # a bigger polygon is cut into tiles so later runs touch only a few

    def _tiles(self, q: BaseGeometry) -> list[BaseGeometry]:
        n = shapely.get_num_coordinates(q)
        if n <= self.TILE_VERTICES:
            return [q]
        k = int(math.ceil(math.sqrt(n / (self.TILE_VERTICES / 4))))
        x0, y0, x1, y1 = q.bounds
        xs, ys = np.linspace(x0, x1, k + 1), np.linspace(y0, y1, k + 1)
        gx0, gy0 = np.meshgrid(xs[:-1], ys[:-1])
        gx1, gy1 = np.meshgrid(xs[1:], ys[1:])
        cells = np.array([shapely.clip_by_rect(q, a, b, c, d) for a, b, c, d in
                          zip(gx0.ravel(), gy0.ravel(), gx1.ravel(), gy1.ravel())], dtype=object)
        # clip_by_rect may leave an invalid polygon (a slit along a cell edge): made valid here,
        # so the later overlays never see one
        bad = ~shapely.is_valid(cells)
        if bad.any():
            cells[bad] = [_polygonal(g) for g in shapely.make_valid(cells[bad])]
        self.tiled = True
        return [t for c in cells for t in shapely.get_parts(_polygonal(c)) if not t.is_empty]

    def _near_tiled(self, g: BaseGeometry) -> np.ndarray:
        """Parts near ``g``, big ones first cut into tiles (only when a later run meets them)."""
        idx = self._near(g)
        x0, y0, x1, y1 = g.bounds
        big = [i for i in idx if shapely.get_num_coordinates(self.parts[i]) > self.TILE_VERTICES
               and not (x0 <= self._boxes[i, 0] and y0 <= self._boxes[i, 1]
                        and self._boxes[i, 2] <= x1 and self._boxes[i, 3] <= y1)]
        if not big:
            return idx
        for i in big:
            self._replace(np.array([i]), self.parts[i], tile=True)
        return self._near(g)

    def _replace(self, idx: np.ndarray, g: BaseGeometry, tile: bool = False) -> None:
        self.whole = None
        for i in idx.tolist():
            if self._alive[i]:
                self._alive[i] = False
                self.parts[i] = None
                self.n_alive -= 1
        if isinstance(g, _Parts):
            new = list(g.parts)
        else:
            new = shapely.get_parts(_polygonal(g))
            new = list(new[~shapely.is_empty(new)])
        if tile:
            new = [t for q in new for t in self._tiles(q)]
        if not new:
            return
        m = len(new)
        if self.n + m > len(self._alive):  # grow by doubling
            cap = max(2 * len(self._alive), self.n + m)
            boxes = np.zeros((cap, 4))
            boxes[:self.n] = self._boxes[:self.n]
            alive = np.zeros(cap, dtype=bool)
            alive[:self.n] = self._alive[:self.n]
            self._boxes, self._alive = boxes, alive
        first = self.n
        bxs = shapely.bounds(np.asarray(new, dtype=object))
        self._boxes[first:first + m] = bxs
        self._alive[first:first + m] = True
        self.parts.extend(new)
        self.n += m
        self.n_alive += m
        if self.cell is not None:
            grid = self.grid
            for i, (x0, y0, x1, y1) in enumerate(bxs.tolist(), first):
                cells = self._cells(x0, y0, x1, y1)
                if cells is None:
                    self.wide.append(i)
                    continue
                ix0, ix1, iy0, iy1 = cells
                for ix in range(ix0, ix1 + 1):
                    for iy in range(iy0, iy1 + 1):
                        grid.setdefault((ix, iy), []).append(i)

    def _gather(self, idx: np.ndarray) -> BaseGeometry:
        parts = np.asarray([self.parts[i] for i in idx], dtype=object)
        if self.tiled:  # neighbouring tiles share edges: not a valid multipolygon
            return _union_all(parts)
        # the parts are disjoint, so their multipolygon is valid without an overlay
        return shapely.multipolygons(parts)

    def add(self, g: BaseGeometry) -> None:
        if g.is_empty:
            return
        first = self.n_alive == 0
        idx = self._near_tiled(g)
        self._replace(idx, shapely.union(self._gather(idx), _geometry(g)) if len(idx) else g)
        if (first and not self.tiled and isinstance(g, BaseGeometry) and g.geom_type == "MultiPolygon"
                and self.n_alive == shapely.get_num_geometries(g)):
            self.whole = g  # what geometry() would build again from g's parts

    def cut(self, g: BaseGeometry) -> None:
        idx = self._near_tiled(g)
        if len(idx):
            self._replace(idx, shapely.difference(self._gather(idx), _geometry(g)))

    def geometry(self) -> BaseGeometry:
        live = np.nonzero(self.alive)[0]
        if not len(live):
            return _EMPTY
        if len(live) == 1:
            return self.parts[live[0]]
        if self.whole is not None:
            return self.whole
        return self._gather(live)


def _grid_cell(runs_geoms: list) -> float | None:
    """A grid cell size for ``_Canvas`` over these runs' primitives: about the side of the board's
    area per run (None for a few runs, where a scan of the boxes is as cheap)."""
    if len(runs_geoms) < 64:
        return None
    boxes = np.array([shapely.total_bounds(g) for g in runs_geoms if len(g)])
    if not len(boxes):
        return None
    boxes = boxes[np.isfinite(boxes).all(axis=1)]
    if not len(boxes):
        return None
    w = boxes[:, 2].max() - boxes[:, 0].min()
    h = boxes[:, 3].max() - boxes[:, 1].min()
    # a run's own box, typically, so a query meets a few cells
    side = float(np.median(np.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1])))
    cell = max(side, math.sqrt(max(w * h, 1e-12) / len(boxes)), 1e-6 * max(w, h, 1e-6))
    return cell if math.isfinite(cell) and cell > 0 else None


# --------------------------------------------------------------------------------------------
# gerbonara backend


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


def _check_standard_aperture(what: str, shape: str, mods, k: float, path, line) -> None:
    """The modifiers of a standard aperture (C, R, O, P) in file order, ``k`` mm per file unit:
    sizes 0 or within limits, a polygon's vertex count and rotation sane; else InputError."""
    sizes = list(mods)
    if shape == "P":
        if len(mods) > 1:
            limits.count(mods[1], f"{what} polygon vertices", limits.MAX_VERTICES, path, line)
        if len(mods) > 2:
            limits.coord(mods[2], f"{what} rotation (degrees)", path, line)
        sizes = mods[:1] + mods[3:]
    for v in sizes:
        limits.size(k * v, f"{what} size", path, line)


def _check_step_repeat(nx: int, ny: int, i_mm: float, j_mm: float, path, line) -> None:
    limits.count(nx * ny, "step-and-repeat copies (X count times Y count)", limits.MAX_REPEAT_COPIES,
                 path, line)
    limits.coord(i_mm * (nx - 1), "step-and-repeat X extent", path, line)
    limits.coord(j_mm * (ny - 1), "step-and-repeat Y extent", path, line)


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


class _MacroValues:
    """A macro primitive's values (mm; rotations in degrees), each evaluated when read and
    checked: an expression that cannot be evaluated (a division by zero) or a value beyond
    limits.MAX_COORD_MM is an InputError (the caller adds the aperture's %AD line)."""

    def __init__(self, prim, binding, unit, what: str):
        self._calc = prim.Calculator(prim, binding, unit)
        self._binding = binding
        self.what = what

    def _checked(self, evaluate, name: str) -> float:
        try:
            v = float(evaluate())
        except (ArithmeticError, ValueError) as e:
            raise InputError(f"{self.what}: its {name} cannot be evaluated ({e})") from None
        return limits.coord(v, f"{self.what} {name}", None, None)

    def __getattr__(self, name: str) -> float:
        return self._checked(lambda: getattr(self._calc, name), name)

    def __call__(self, expr) -> float:
        return self._checked(lambda: self._calc(expr), "point")

    def count(self, name: str, limit: int) -> int:
        """A whole number (vertices, rings) from 0 to ``limit``, rounded."""
        try:
            v = float(getattr(self._calc, name))
        except (ArithmeticError, ValueError) as e:
            raise InputError(f"{self.what}: its {name} cannot be evaluated ({e})") from None
        return limits.count(round(v) if math.isfinite(v) else v, f"{self.what} {name}", limit, None, None)

    def plain(self, expr, name: str) -> float:
        """An expression without a unit (a rotation)."""
        return self._checked(lambda: expr.calculate(self._binding), name)


def _vector_line(w, x1, y1, x2, y2, deg) -> BaseGeometry:
    L = math.hypot(x2 - x1, y2 - y1)
    if w <= 0 or L == 0:
        return _EMPTY
    nx, ny = -(y2 - y1) / L * w / 2, (x2 - x1) / L * w / 2
    pts = np.array([[x1 + nx, y1 + ny], [x1 - nx, y1 - ny], [x2 - nx, y2 - ny], [x2 + nx, y2 + ny]])
    return shapely.Polygon(_rotate_pts(pts, deg))


def _outline(pts: np.ndarray) -> BaseGeometry:
    if len(pts) < 3:
        return _EMPTY
    p = shapely.Polygon(pts)
    return p if p.is_valid else _polygonal(shapely.make_valid(p))


def _thermal(x, y, d_out, d_in, gap, deg, tol) -> BaseGeometry:
    ring = _circle(d_out, tol).difference(_circle(d_in, tol))
    cross = shapely.union(_rect(d_out * 1.01, gap), _rect(gap, d_out * 1.01))
    g = ring.difference(cross)
    g = shapely.affinity.translate(g, x, y)
    return shapely.affinity.rotate(g, deg, origin=(0, 0))


def _moire(c, tol) -> BaseGeometry:
    x, y, rot = c.x, c.y, c.rotation
    pitch = c.line_thickness + c.gap_w
    g = _EMPTY
    for i in range(c.count("num_circles", limits.MAX_MOIRE_RINGS)):
        d = c.d_outer - 2 * i * pitch
        if d <= 0:
            break
        g = g.union(_circle(d, tol).difference(_circle(d - 2 * c.line_thickness, tol)))
    if c.crosshair_thickness > 0 and c.crosshair_length > 0:
        g = g.union(_rect(c.crosshair_length, c.crosshair_thickness)).union(
            _rect(c.crosshair_thickness, c.crosshair_length))
    g = shapely.affinity.translate(g, x, y)
    return shapely.affinity.rotate(g, rot, origin=(0, 0))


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


# --------------------------------------------------------------------------------------------
# pygerber backend


def _pg_num(offset) -> float:
    return float(offset.value)


def _pg_xy(v) -> tuple[float, float]:
    return float(v.x.value), float(v.y.value)


def _pg_dark(transform) -> bool:
    from pygerber.gerberx3.state_enums import Polarity

    return transform.polarity in (Polarity.Dark, Polarity.DarkRegion)


def _pg_aperture(ap, tol, path, line) -> _Aperture:
    from pygerber.gerberx3.parser2.apertures2.circle2 import Circle2
    from pygerber.gerberx3.parser2.apertures2.macro2 import Macro2
    from pygerber.gerberx3.parser2.apertures2.obround2 import Obround2
    from pygerber.gerberx3.parser2.apertures2.polygon2 import Polygon2
    from pygerber.gerberx3.parser2.apertures2.rectangle2 import Rectangle2

    def hole(a):
        return _pg_num(a.hole_diameter) if getattr(a, "hole_diameter", None) is not None else None

    def check(shape, *mods):  # pygerber's numbers are in mm already
        _check_standard_aperture("aperture", shape, [m for m in mods if m is not None], 1.0, path, line)

    if isinstance(ap, Circle2):
        check("C", _pg_num(ap.diameter), hole(ap))  # NoCircle2 (regions' pseudo aperture) is a Circle2 of size 0
        return _Aperture.circle(_pg_num(ap.diameter), hole(ap), tol)
    if isinstance(ap, Obround2):
        w, h = _pg_num(ap.x_size), _pg_num(ap.y_size)
        check("O", w, h, hole(ap))
        g = shapely.affinity.rotate(_obround(w, h, tol), float(ap.rotation), origin=(0, 0))
        return _Aperture.from_shape(_with_hole(g, hole(ap), tol), min(w, h))
    if isinstance(ap, Rectangle2):
        w, h = _pg_num(ap.x_size), _pg_num(ap.y_size)
        check("R", w, h, hole(ap))
        return _Aperture.from_shape(_with_hole(_rect(w, h, 0, 0, float(ap.rotation)), hole(ap), tol), min(w, h))
    if isinstance(ap, Polygon2):
        d = _pg_num(ap.outer_diameter)
        check("P", d, float(ap.number_vertices), float(ap.rotation), hole(ap))
        g = _regular_polygon(d, ap.number_vertices, float(ap.rotation))
        return _Aperture.from_shape(_with_hole(g, hole(ap), tol), d)
    if isinstance(ap, Macro2):
        sub = _Features(path, tol)
        _pg_commands(ap.command_buffer, sub, line)
        runs, _, _, unions, shape = _build(sub)
        return _Aperture.from_shape(paint_runs(runs, unions) if shape is None else shape)
    raise InputError(f"unsupported pygerber aperture {type(ap).__name__}")


def _pg_commands(buffer, f: _Features, line: int, counts: dict | None = None, lines=None):
    """Feed a pygerber command buffer into ``f`` (recursing into step-and-repeat buffers)."""
    from pygerber.gerberx3.parser2.commands2.arc2 import Arc2, CCArc2
    from pygerber.gerberx3.parser2.commands2.buffer_command2 import BufferCommand2
    from pygerber.gerberx3.parser2.commands2.flash2 import Flash2
    from pygerber.gerberx3.parser2.commands2.line2 import Line2
    from pygerber.gerberx3.parser2.commands2.region2 import Region2

    counts = counts if counts is not None else {"draws": 0, "flashes": 0, "regions": 0}
    for n, cmd in enumerate(buffer):
        ln = lines[n] if lines is not None else line
        dark = _pg_dark(cmd.transform)
        if isinstance(cmd, Region2):  # before BufferCommand2: a region is one
            # one G36/G37 may hold several contours (D02 between them): a jump starts a new one
            contours: list[list] = []
            prev = None
            for c in cmd.command_buffer:
                if isinstance(c, Flash2):
                    raise InputError("a flash (D03) inside a region (G36/G37): regions hold only "
                                     "D01 draws and D02 moves", f.path, ln)
                p1, p2 = _pg_xy(c.start_point), _pg_xy(c.end_point)
                if prev is None or p1 != prev:
                    contours.append([])
                if isinstance(c, Arc2):
                    contours[-1].append((p1, p2, (not isinstance(c, CCArc2), _pg_xy(c.center_point))))
                else:
                    contours[-1].append((p1, p2, None))
                prev = p2
            for segs in contours:
                counts["regions"] += 1
                f.region(segs, dark, ln)
        elif isinstance(cmd, BufferCommand2):
            _pg_commands(cmd.command_buffer, f, ln, counts)
        else:
            ap = cmd.aperture
            a = f.aperture(id(ap), ap, lambda: _pg_aperture(ap, f.tol, f.path, ln), ln)
            if isinstance(cmd, Flash2):
                counts["flashes"] += 1
                f.flash(*_pg_xy(cmd.flash_point), a, dark, ln)
            elif isinstance(cmd, Arc2):  # CCArc2 is a subclass: counter-clockwise
                counts["draws"] += 1
                f.arc(_pg_xy(cmd.start_point), _pg_xy(cmd.end_point), _pg_xy(cmd.center_point),
                      not isinstance(cmd, CCArc2), a, dark, ln)
            elif isinstance(cmd, Line2):
                counts["draws"] += 1
                x1, y1 = _pg_xy(cmd.start_point)
                x2, y2 = _pg_xy(cmd.end_point)
                f.line(x1, y1, x2, y2, a, dark, ln)
    return counts


# pygerber reads about 10 KB of Gerber (or a few thousand objects) a second: larger files, and
# step-and-repeat blocks making more objects than this, are refused before it starts
PYGERBER_MAX_BYTES = 1_000_000
PYGERBER_MAX_REPEATED_OBJECTS = 20_000
# pygerber builds an aperture macro's primitives slowly too (5,000 primitives: 31 s; 50,000: over
# 300 s): a macro of more primitives is refused up front
PYGERBER_MAX_MACRO_PRIMITIVES = 1_000
_AM_BLOCK = re.compile(r"%\s*AM([^*%]*)\*([^%]*)%")
_SR_OPEN = re.compile(r"%\s*SRX(\d+)Y(\d+)")
_SR_ANY = re.compile(r"%\s*SR")


def _pygerber_bounds(path: str, text: str) -> None:
    """Refuse, up front, what pygerber would take minutes or hours over: a file beyond
    PYGERBER_MAX_BYTES, or a step-and-repeat block whose statements times its copies exceed
    PYGERBER_MAX_REPEATED_OBJECTS (pygerber's parse cannot be interrupted)."""
    if len(text) > PYGERBER_MAX_BYTES:
        raise InputError(f"{len(text):,} bytes is beyond what the pygerber backend reads "
                         f"({PYGERBER_MAX_BYTES:,} bytes); the default backend (gerbonara) reads it", path)
    for m in _AM_BLOCK.finditer(text):
        prims = sum(1 for st in m[2].split("*") if st.strip() and not st.strip().startswith("0"))
        if prims > PYGERBER_MAX_MACRO_PRIMITIVES:
            line = text.count("\n", 0, m.start()) + 1
            raise InputError(f"aperture macro {m[1].strip()} has {prims:,} primitives, beyond what the "
                             f"pygerber backend reads ({PYGERBER_MAX_MACRO_PRIMITIVES:,}); the default "
                             "backend (gerbonara) reads it", path, line)
    for m in _SR_OPEN.finditer(text):
        line = text.count("\n", 0, m.start()) + 1
        nx, ny = int(m[1]), int(m[2])
        _check_step_repeat(nx, ny, 0.0, 0.0, path, line)
        close = _SR_ANY.search(text, m.end())
        statements = text.count("*", m.end(), close.start() if close else len(text))
        limits.count(nx * ny * statements, f"pygerber: step-and-repeat statements x copies "
                     f"({statements:,} x {nx * ny:,})", PYGERBER_MAX_REPEATED_OBJECTS, path, line)


class _LogWarnings(logging.Handler):
    """Collects what pygerber logs (it warns through the root logger, which would otherwise set
    itself up to print on stderr) as the layer's warnings."""

    def __init__(self, out: list[str]):
        super().__init__(logging.WARNING)
        self.out = out

    def emit(self, record) -> None:
        self.out.append(record.getMessage().split("(See ")[0].strip())


def _read_pygerber(path: str, text: str, f: _Features) -> str:
    _pygerber_bounds(path, text)
    handler = _LogWarnings(f.warnings)
    logging.root.addHandler(handler)
    try:
        return _read_pygerber_logged(path, text, f)
    finally:
        logging.root.removeHandler(handler)


def _read_pygerber_logged(path: str, text: str, f: _Features) -> str:
    try:
        from pygerber.gerberx3.parser2.parser2 import Parser2
        from pygerber.gerberx3.state_enums import Unit
        from pygerber.gerberx3.tokenizer.tokenizer import Tokenizer
    except ImportError as e:  # pragma: no cover - a named dependency
        raise InputError(f"the pygerber backend is not installed ({e})", path) from None

    parser = None
    saw_eof = False
    cmd_lines: list[int] = []
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            ast = Tokenizer().tokenize(text)
        parser = Parser2()
        n = 0
        for token, ctx in parser.parse_iter(ast):
            cmds = ctx.main_command_buffer.commands
            if len(cmds) > n:
                cmd_lines.extend([token.get_token_position().line] * (len(cmds) - n))
                n = len(cmds)
        commands = parser.context.main_command_buffer.commands
        # M02 stops parse_iter from inside (an interrupt), so it is never yielded: look at the
        # token the parser saw last instead
        saw_eof = type(parser.context.current_token).__name__ in ("M02EndOfFile", "M00ProgramStop")
        unit = parser.context.get_draw_units()
    except InputError:
        raise
    except Exception as e:  # pygerber raises pyparsing, pydantic and its own errors alike
        line = getattr(e, "lineno", None)  # pyparsing's ParseException knows it
        if line is None and parser is not None:  # else the token the parser choked on
            try:
                line = parser.context.current_token.get_token_position().line
            except Exception:
                line = None
        what = str(e).strip().splitlines()[0][:160] if str(e).strip() else type(e).__name__
        raise InputError(
            f"pygerber could not parse this file ({type(e).__name__}: {what}); "
            "the default backend (gerbonara) reads more Gerber dialects", path, line) from None
    if not saw_eof:
        raise _truncated(path, text)
    f.counts = _pg_commands(commands, f, 0, lines=cmd_lines)
    return "inch" if unit == Unit.Inches else "mm"


# --------------------------------------------------------------------------------------------
# the reader


_EOF = re.compile(r"M0?[02]\s*\*")


def _truncated(path: str, text: str) -> InputError:
    last = text.count("\n") + (0 if text.endswith("\n") else 1)
    return InputError("truncated: no M02 end-of-file statement (the file was cut short?)", path, last)


def _tell(progress, fraction: float, message: str) -> None:
    """Report a stage to a plain ``f(fraction, message)``; a ``progress.Progress`` (told the
    characters parsed as the parse goes) gets a stage of its own for building the geometry."""
    if progress is None:
        return
    if not hasattr(progress, "set"):
        progress(fraction, message)
    elif fraction == 0.5:
        progress.stage(message[:22])


def _read_text(path: str) -> str:
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise InputError("no such file", path) from None
    except OSError as e:
        raise InputError(f"cannot read file: {e.strerror}", path) from None
    if b"\x00" in data[:4096]:
        raise InputError("not a Gerber file (binary data)", path, 1)
    return data.decode("utf-8", errors="replace")


def read_gerber(path: str, backend: str = "gerbonara", chord_tol_mm: float = 0.002,
                progress=None, lenient: bool = False) -> Layer:
    """Read a Gerber file into a Layer (mm): dark area (its primitives by polarity run; their
    union when first used), pad area, draw centrelines with widths.

    ``backend`` is "gerbonara" (default) or "pygerber". ``chord_tol_mm`` is the largest distance
    of a chord from its arc (arcs of draws and regions, GRBL's segment rule) and of a circle's
    polygon from the circle. ``progress`` (a ``progress.Progress``, told the characters parsed,
    with ``set``, or ``f(fraction, message)``, told of the stages). Geometry the parser cannot
    read (a draw with a stray byte) is an InputError at its line unless ``lenient``: then it is
    skipped, each statement listed in the warnings.
    Raises InputError (file, line) for missing, garbage, truncated or unparsable files.
    """
    path = str(path)
    if backend not in BACKENDS:
        raise InputError(f"unknown Gerber backend {backend!r} (choose from {', '.join(BACKENDS)})", path)
    if not chord_tol_mm > 0:
        raise InputError(f"chord tolerance must be positive, not {chord_tol_mm}", path)
    text = _read_text(path)
    if not looks_like_gerber(text):
        raise InputError("not a Gerber file: no %FS/%MO/%AD statements or D-codes found", path, 1)
    if not _EOF.search(text):
        # checked before parsing so both backends say the same thing about a file cut short
        raise _truncated(path, text)
    _tell(progress, 0.0, f"parsing {Path(path).name} with {backend}")
    f = _Features(path, chord_tol_mm)
    if backend == "gerbonara":
        units = _read_gerbonara(path, text, f, lenient=lenient, progress=progress if hasattr(progress, "set") else None)
    else:
        units = _read_pygerber(path, text, f)
    _tell(progress, 0.5, f"geometry {Path(path).name}")
    runs, pads, draws, unions, dark = _build(f)
    warns = list(dict.fromkeys(f.warnings))  # keep order, drop repeats
    if len(warns) > 20:
        warns = warns[:20] + [f"... and {len(warns) - 20} more parser warnings"]
    if f.capped_arcs:
        warns.append(f"{f.capped_arcs} arcs needed more than {MAX_ARC_SEGMENTS} chords and were "
                     "capped (chord error above tolerance)")
    if not len(draws) and pads.is_empty:  # no draws, so no strokes: the dark area is the pads'
        warns.append("empty layer: no dark area and no draws")
    warns += f.skipped
    _tell(progress, 1.0, "done")
    return Layer(
        path=path, kind="gerber", role="other", units=units, dark=dark, pads=pads, draws=draws,
        n_draws=f.counts["draws"], n_flashes=f.counts["flashes"], n_regions=f.counts["regions"],
        backend=backend, warnings=warns, dark_runs=runs, unions=unions,
    )
