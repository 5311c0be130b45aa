"""The closed forms and shortcuts of print toolpaths, each against an independent computation:
shapely (buffers, unions, exact areas, line_merge), a brute-force definition, or the copper
union where the estimate renders the reader's polarity runs instead.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from pcbgantry.board.layer import Draws, Layer
from pcbgantry.toolpath import print_paths
from pcbgantry.toolpath import coverage as C
from pcbgantry.toolpath import ngon as N
from pcbgantry.toolpath import printing as P

PEN = 0.2
STEP = PEN * 0.9


def ngon(cx, cy, r, n, phase=0.0):
    a = phase + 2 * np.pi * np.arange(n) / n
    return shapely.Polygon(np.c_[cx + r * np.cos(a), cy + r * np.sin(a)])


def exact_coverage(copper, paths, pen=PEN):
    lines = [shapely.LineString(p.coords) if len(p.coords) > 1 else shapely.Point(p.coords[0]) for p in paths]
    ink = shapely.buffer(lines, pen / 2, quad_segs=16)
    bad = ~shapely.is_valid(ink)
    ink[bad] = shapely.make_valid(ink[bad])
    ink = shapely.union_all(ink, grid_size=1e-5)
    cov = ink.intersection(copper, grid_size=1e-5).area / copper.area
    spill = ink.difference(copper, grid_size=1e-5).area / copper.area
    return cov, spill


# --- round pads: regular n-gons and their unions ------------------------------------------------

def test_regular_polygons_match_area_definition(corpus):
    """Regular iff n >= 8, no holes and the area is the regular n-gon's for the farthest vertex
    from the area centroid (shapely) - a definition independent of the vertex statistics used."""
    from pcbgantry.board.gerber import read_gerber

    pads = []
    for rel in ("kicad-older/chibi_2024-F.Cu.gbr", "diptrace/mainboard_Top.gbr", "allegro/l1_primary.art"):
        g = read_gerber(str(corpus(rel))).pads
        pads += list(shapely.get_parts(g))
    pads += [ngon(0, 0, 0.4, 32), ngon(1, 1, 0.4, 32).union(ngon(1.5, 1, 0.4, 32)), shapely.box(0, 0, 1, 1),
             ngon(0, 0, 1, 7), ngon(0, 0, 1, 64, 0.3)]
    pads = np.array(pads, dtype=object)
    ok, c, R, n = N.regular_polygons(pads)
    cen = shapely.centroid(pads)
    m = shapely.get_num_coordinates(pads) - 1
    far = np.array([np.hypot(*(np.asarray(p.exterior.coords) - [q.x, q.y]).T).max() for p, q in zip(pads, cen)])
    regular_area = m / 2 * far ** 2 * np.sin(2 * np.pi / np.maximum(m, 3))
    want = (shapely.get_num_interior_rings(pads) == 0) & (m >= 8) & np.isclose(shapely.area(pads), regular_area, rtol=1e-8)
    assert ok.sum() > 100
    np.testing.assert_array_equal(ok, want)
    np.testing.assert_allclose(c[ok], shapely.get_coordinates(cen)[ok], atol=1e-9)
    np.testing.assert_allclose(R[ok], far[ok], rtol=1e-6)


def _random_unions(rng, count):
    """Unions of 2-4 overlapping round flashes (n-gons of various n, radii and phases)."""
    polys, parts = [], []
    for _ in range(count):
        k = rng.integers(2, 5)
        n = int(rng.choice([16, 24, 32, 40, 64]))
        r = rng.uniform(0.3, 1.0)
        c = [complex(*rng.uniform(0, 100, 2))]
        for _ in range(k - 1):
            c.append(c[-1] + r * rng.uniform(0.4, 1.6) * np.exp(1j * rng.uniform(0, 2 * np.pi)))
        g = [ngon(z.real, z.imag, r * rng.uniform(0.8, 1.2), n, rng.uniform(0, 1)) for z in c]
        u = shapely.union_all(g)
        if u.geom_type == "Polygon" and len(u.interiors) == 0:
            polys.append(u)
            parts.append(g)
    return np.array(polys, dtype=object), parts


def test_ngon_unions_recover_the_flashes():
    rng = np.random.default_rng(7)
    polys, parts = _random_unions(rng, 600)
    table = N.outline_table(polys)
    reg = N.regular_ngons(*table)[0]
    assert not reg.any()
    ok, (own, c, R, n, z) = N.ngon_unions(*table)
    # some flashes show one vertex or none (no n-gon to recover): those pads go to fill_rings
    assert ok.mean() > 0.75
    xy = N.as_xy(z)
    gb = np.cumsum(n) - n
    rec = np.array([shapely.Polygon(xy[b:b + k]) for b, k in zip(gb, n)], dtype=object)
    for i in np.flatnonzero(ok):
        mine = shapely.union_all(rec[own == i])
        assert shapely.area(shapely.symmetric_difference(mine, polys[i])) < 1e-9 * polys[i].area
        # every recovered n-gon is one of the flashes
        for g in rec[own == i]:
            assert any(shapely.area(shapely.symmetric_difference(g, f)) < 1e-9 for f in parts[i])


@pytest.mark.parametrize("shape", [
    ngon(0, 0, 1, 32).intersection(shapely.box(-2, -2, 2, 0.3)),  # a D: an arc and a chord
    shapely.box(0, 0, 3, 2).buffer(0.5, quad_segs=8),  # rounded rectangle: arcs of circles
    ngon(0, 0, 1, 32).difference(shapely.box(0.5, -0.1, 2, 0.1)),  # a notch
    ngon(0, 0, 1, 32).union(shapely.box(0.5, -0.3, 2, 0.3)),  # a flash and a rectangle
    ngon(0, 0, 1, 32).union(ngon(1.2, 0, 1, 32)).union(ngon(0.6, 0.9, 0.3, 7)),  # a 7-gon
])
def test_ngon_unions_reject_other_shapes(shape):
    ok, _ = N.ngon_unions(*N.outline_table(np.array([shape], dtype=object)))
    assert not ok.any()


def test_union_pads_printed_flash_by_flash_inside_the_copper():
    rng = np.random.default_rng(3)
    polys, _ = _random_unions(rng, 40)
    pads = shapely.union_all(polys)
    layer = Layer(path="u.gbr", kind="gerber", role="copper_top", units="mm", dark=pads, pads=pads)
    tp = print_paths(layer, PEN, coverage=False)
    assert tp.stats["n_narrow_pads"] == 0
    cov, spill = exact_coverage(pads, tp.paths)
    assert cov >= 0.99
    assert spill < 1e-5  # every ring inside its flash
    # the paths are the flashes' closed-form fills: starts on each flash's outermost ring
    assert tp.stats["n_fill_paths"] >= sum(len(shapely.get_parts(p)) for p in polys)


# --- trace loops ---------------------------------------------------------------------------------

def test_trace_loops_are_the_buffer_outline():
    rng = np.random.default_rng(11)
    lines, dist = [], []
    for _ in range(3000):
        m = rng.integers(1, 7)
        ang = np.cumsum(rng.normal(0, 0.8, m))
        seg = rng.uniform(0.05, 2.0, m) * np.exp(1j * ang)
        p = np.r_[0j, np.cumsum(seg)] + complex(*rng.uniform(0, 50, 2))
        lines.append(shapely.LineString(np.c_[p.real, p.imag]))
        dist.append(rng.uniform(0.01, 0.5))
    lines, dist = np.array(lines, dtype=object), np.array(dist)
    tol = 1e-3
    ok, rows, starts = P.trace_loops(lines, dist, tol)
    assert 0.2 < ok.mean() < 1.0
    st = starts.tolist()
    mine = np.array([shapely.Polygon(rows[a:b]) for a, b in zip(st[:-1], st[1:])], dtype=object)
    assert len(mine) == ok.sum()
    assert shapely.is_valid(mine).all()
    ref = shapely.buffer(lines[ok], dist[ok], quad_segs=128)
    hd = shapely.hausdorff_distance(shapely.get_exterior_ring(mine), shapely.get_exterior_ring(ref))
    assert hd.max() <= tol * 1.05
    # vertices on the circle, chords inside it: nothing outside the buffer (the reference is itself
    # inscribed in its circle, by 2e-5 of the radius at 128 segments per quarter)
    assert shapely.area(shapely.difference(mine, shapely.buffer(lines[ok], dist[ok] * (1 + 1e-4), quad_segs=128))).max() < 1e-9


def test_trace_loops_leave_hard_cases_to_geos():
    u_turn = shapely.LineString([(0, 0), (5, 0), (0, 0.3)])
    short = shapely.LineString([(0, 0), (0.1, 0), (0.1, 5)])
    crossing = shapely.LineString([(0, 0), (4, 0), (4, 4), (2, 4), (2, -2)])
    fine = shapely.LineString([(0, 0), (5, 0), (8, 3)])
    ok, _, _ = P.trace_loops(np.array([u_turn, short, crossing, fine], dtype=object), np.full(4, 0.2), 1e-3)
    assert ok.tolist() == [False, False, False, True]


def test_wide_trace_loops_stay_in_copper_with_a_turn():
    layer_traces = [([(0, 0), (10, 0), (14, 4), (14, 12)], 1.0), ([(20, 0), (20, 0.5)], 0.6)]
    segs, widths = [], []
    shapes = []
    for c, w in layer_traces:
        c = np.asarray(c, float)
        segs += [c[i:i + 2] for i in range(len(c) - 1)]
        widths += [w] * (len(c) - 1)
        shapes.append(shapely.LineString(c).buffer(w / 2, quad_segs=32))
    d = Draws(np.array(segs), np.array(widths), np.ones(len(widths), bool), np.arange(1, len(widths) + 1))
    dark = shapely.union_all(shapes)
    layer = Layer(path="t.gbr", kind="gerber", role="copper_top", units="mm", dark=dark, draws=d, n_draws=len(widths))
    tp = print_paths(layer, PEN, coverage=False)
    cov, spill = exact_coverage(dark, tp.paths)
    assert cov >= 0.99 and spill < 1e-4


# --- chains --------------------------------------------------------------------------------------

@pytest.mark.parametrize("rel", ["kicad-older/chibi_2024-F.Cu.gbr", "kroneum/kroneum-F.Cu.gbr",
                                 "diptrace/mainboard_Top.gbr", "allegro/l1_primary.art"])
def test_merge_chains_as_line_merge_per_width(corpus, rel):
    """The merged lines are shapely.line_merge's per width, as sets (direction and order aside),
    with the source segment of a chain ending where each merged line starts."""
    from pcbgantry.board.gerber import read_gerber

    layer = read_gerber(str(corpus(rel)))
    d = layer.draws
    kept = np.flatnonzero(d.dark.astype(bool) & (d.widths >= PEN - 1e-9))
    lines, widths, first = P.chain_draws(d.segments[kept], d.widths[kept])
    got_l, got_w, got_f = P.merge_chains(lines, widths, first)
    want = []
    for w in np.unique(widths):
        want += [(g, w) for g in shapely.get_parts(shapely.line_merge(shapely.multilinestrings(lines[widths == w])))]
    key = lambda g, w: (shapely.to_wkb(shapely.normalize(g)), float(w))  # noqa: E731
    assert sorted(key(g, w) for g, w in zip(got_l, got_w)) == sorted(key(g, w) for g, w in want)
    ends = {}
    for g, f in zip(lines, first):
        for p in (g.coords[0], g.coords[-1]):
            ends.setdefault(p, f)
    assert [ends.get(g.coords[0], -1) for g in got_l] == got_f.tolist()


# --- the coverage estimate -----------------------------------------------------------------------

class _NoUnion(Layer):
    """A layer whose union must not be asked for."""

    @property
    def dark(self):
        raise AssertionError("the dark union was computed")

    @dark.setter
    def dark(self, g):
        pass


def test_print_and_estimate_never_union_the_copper(corpus):
    from pcbgantry.board.gerber import read_gerber

    src = read_gerber(str(corpus("kroneum/kroneum-F.Cu.gbr")))
    layer = _NoUnion(src.path, src.kind, src.role, src.units, pads=src.pads, draws=src.draws,
                     n_draws=src.n_draws, dark_runs=src.dark_runs)
    assert not layer.has_clear and not (~layer.draws.dark.astype(bool)).any()
    tp = print_paths(layer, PEN, defer_coverage=True)
    m = tp.measure()
    assert m["coverage"] > 0.98


@pytest.mark.parametrize("rel", ["eagle-newer/copper_bottom.gbr",  # five polarity runs
                                 "allegro/l4_secondary.art",  # clear run of 59 primitives
                                 "kroneum/kroneum-F.Cu.gbr",
                                 pytest.param("kicad-older/chibi_2024-F.Cu.gbr", marks=pytest.mark.slow)])
def test_raster_from_runs_agrees_with_union_and_exact(corpus, rel):
    from pcbgantry.board.gerber import read_gerber

    layer = read_gerber(str(corpus(rel)))
    tp = print_paths(layer, PEN, coverage=False)
    runs = C.measure_coverage(layer.dark_runs, tp.paths, PEN)
    union = C.measure_coverage(layer.dark, tp.paths, PEN)
    exact = C.measure_coverage(layer.dark, tp.paths, PEN, method="exact")
    print(rel, {k: (runs[k], union[k], exact[k]) for k in ("coverage", "spill_fraction", "copper_mm2")})
    # the stated tolerance: coverage and spill within 0.1 percentage point of exact; the runs
    # painted one by one give the same pixels as their union
    assert abs(runs["coverage"] - union["coverage"]) < 1e-4
    assert abs(runs["coverage"] - exact["coverage"]) < 1e-3
    assert abs(runs["spill_fraction"] - exact["spill_fraction"]) < 1e-3
    assert abs(runs["copper_mm2"] - layer.dark.area) < 2e-3 * layer.dark.area


def test_raster_in_small_chunks_agrees_with_exact(corpus, monkeypatch):
    """The raster prepares edges a chunk at a time (bounded memory on a board of millions of
    moves): with chunks of a few items, on a real board, it still agrees with the exact measure."""
    from pcbgantry.board.gerber import read_gerber

    layer = read_gerber(str(corpus("kroneum/kroneum-F.Cu.gbr")))
    tp = print_paths(layer, PEN, coverage=False)
    exact = C.measure_coverage(layer.dark, tp.paths, PEN, method="exact")
    monkeypatch.setattr(C, "CHUNK_ITEMS", 130)  # polygons 2, segments 32, discs 130 at a time
    small = C.measure_coverage(layer.dark_runs, tp.paths, PEN)
    assert abs(small["coverage"] - exact["coverage"]) < 1e-3
    assert abs(small["spill_fraction"] - exact["spill_fraction"]) < 1e-3
    assert abs(small["copper_mm2"] - layer.dark.area) < 2e-3 * layer.dark.area


def test_raster_paints_the_union_of_overlapping_and_holed_polygons():
    """Mixed windings, overlaps and holes painted from the parts equal the shapely union."""
    rng = np.random.default_rng(2)
    parts = []
    for _ in range(300):
        x, y = rng.uniform(0, 40, 2)
        g = shapely.box(x, y, x + rng.uniform(1, 4), y + rng.uniform(1, 4))
        if rng.random() < 0.3:
            g = g.difference(shapely.Point(g.centroid).buffer(0.3))
        if rng.random() < 0.5:
            g = shapely.reverse(g)  # clockwise exterior
        parts.append(g)
    parts = np.array(parts, dtype=object)
    runs = ((True, parts),)
    empty = []
    m = C.measure_coverage(runs, empty, PEN)
    assert m["copper_mm2"] == pytest.approx(shapely.union_all(parts).area, rel=2e-3)


def test_clear_runs_erase_in_order():
    a = shapely.box(0, 0, 10, 10)
    hole = shapely.box(2, 2, 8, 8)
    dot = shapely.box(4, 4, 6, 6)
    runs = ((True, np.array([a], dtype=object)), (False, np.array([hole], dtype=object)),
            (True, np.array([dot], dtype=object)))
    m = C.measure_coverage(runs, [], PEN)
    assert m["copper_mm2"] == pytest.approx(100 - 36 + 4, rel=2e-3)
    assert C.paint(runs).area == pytest.approx(68)


def test_single_point_paths_ink_a_dot():
    from pcbgantry.toolpath.paths import Path

    pad = shapely.Point(0, 0).buffer(0.1, quad_segs=32)
    runs = ((True, np.array([pad], dtype=object)),)
    m = C.measure_coverage(runs, [Path(np.array([[0.0, 0.0]]), "print", "dot")], PEN)
    assert m["ink_mm2"] == pytest.approx(np.pi * 0.1 ** 2, rel=0.05)


@pytest.mark.parametrize("angle", [0.0, 0.3, np.pi / 4, 1.2])
def test_raster_ink_is_the_pixel_centres_in_the_buffered_stroke(angle):
    """The raster inks exactly the pixel centres inside the stroke's buffer (shapely, a fine
    arc); its area is the closed form within the sampling error: L * pen + pi (pen / 2)^2 for a
    straight stroke, plus the outer quarter disc less the inner square for a right-angle turn."""
    L = 3.0
    d = np.array([np.cos(angle), np.sin(angle)])
    e = np.array([np.cos(angle + np.pi / 2), np.sin(angle + np.pi / 2)])
    box = ((True, np.array([shapely.box(-5, -5, 6, 6)], dtype=object)),)
    r = PEN / 2
    for pts, want in (([[0.0, 0.0], L * d], L * PEN + np.pi * r * r),
                      ([[0.0, 0.0], L * d, L * d + L * e], 2 * L * PEN + np.pi * r * r + np.pi / 4 * r * r - r * r)):
        pts = np.array(pts)
        m = C.measure_coverage(box, (pts, np.array([len(pts)])), PEN)
        res = m["raster_mm"]
        x0 = y0 = -5 - PEN  # the copper's bounds less a pen
        w = h = int(np.ceil((11 + 2 * PEN) / res))
        X, Y = np.meshgrid(x0 + (np.arange(w) + 0.5) * res, y0 + (np.arange(h) + 0.5) * res)
        inside = shapely.contains_xy(shapely.LineString(pts).buffer(r, quad_segs=256), X, Y)
        assert abs(m["ink_mm2"] / res ** 2 - inside.sum()) <= 2
        assert m["ink_mm2"] == pytest.approx(want, rel=0.03)
        assert m["spill_mm2"] == 0.0 and m["coverage"] == pytest.approx(m["ink_mm2"] / 121, rel=1e-9)


@pytest.mark.parametrize("rel", ["kicad-older/chibi_2024-F.Cu.gbr", "eagle-newer/copper_bottom.gbr"])
def test_stats_length_and_strokes_are_the_paths(corpus, rel):
    """The print length summed per block and the estimate's flat strokes match the paths."""
    from pcbgantry.board.gerber import read_gerber
    from pcbgantry.toolpath.paths import total_length

    layer = read_gerber(str(corpus(rel)))
    tp = print_paths(layer, PEN, defer_coverage=True)
    assert tp.stats["print_length_mm"] == pytest.approx(total_length(tp.paths), rel=1e-12)
    # the deferred measure is the measure of the returned paths
    assert tp.measure()["coverage"] == C.measure_coverage(layer.dark_runs, tp.paths, PEN)["coverage"]
