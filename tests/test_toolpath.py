"""Toolpaths from layers: print coverage and spill, isolation offsets, drills and outlines.

Coverage is measured here independently of the stats: strokes buffered by pen/2, unioned,
intersected with the copper.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from pcbgantry.board.layer import Draws, Holes, Layer, Slots
from pcbgantry.toolpath import drill_paths, isolation_paths, outline_paths, print_paths

PEN = 0.2


def make_layer(traces=(), pads=(), clear_traces=()) -> Layer:
    """A Layer from polylines [(coords, width)] and pad polygons, dark area by shapely."""
    segs, widths, dark = [], [], []
    shapes = []
    for coords, w in traces:
        c = np.asarray(coords, dtype=float)
        segs += [c[i:i + 2] for i in range(len(c) - 1)]
        widths += [w] * (len(c) - 1)
        dark += [True] * (len(c) - 1)
        shapes.append(shapely.LineString(c).buffer(w / 2, quad_segs=16))
    padu = shapely.union_all(list(pads)) if pads else shapely.Polygon()
    dark_area = shapely.union_all(shapes + [padu])
    for coords, w in clear_traces:
        c = np.asarray(coords, dtype=float)
        segs += [c[i:i + 2] for i in range(len(c) - 1)]
        widths += [w] * (len(c) - 1)
        dark += [False] * (len(c) - 1)
        dark_area = dark_area.difference(shapely.LineString(c).buffer(w / 2, quad_segs=16))
    d = Draws(np.array(segs).reshape(-1, 2, 2), np.array(widths, dtype=float), np.array(dark, dtype=bool),
              np.arange(1, len(widths) + 1))
    return Layer(path="synthetic.gbr", kind="gerber", role="copper_top", units="mm", dark=dark_area,
                 pads=padu, draws=d, n_draws=len(widths))


def independent_coverage(layer, paths, pen, excluded=None):
    lines = [shapely.LineString(p.coords) if len(p.coords) > 1 else shapely.Point(p.coords[0]) for p in paths]
    ink = shapely.buffer(lines, pen / 2, quad_segs=16)
    bad = ~shapely.is_valid(ink)  # GEOS leaves the odd buffer of a tiny zigzag invalid
    ink[bad] = shapely.make_valid(ink[bad])
    ink = shapely.union_all(ink, grid_size=1e-4)
    copper = layer.dark if excluded is None else layer.dark.difference(excluded)
    cov = ink.intersection(copper, grid_size=1e-4).area / copper.area
    spill = ink.difference(layer.dark, grid_size=1e-4).area / copper.area
    return cov, spill


def synthetic_board():
    traces = [
        ([(0, 0), (10, 0), (15, 5), (15, 15)], 0.25),
        ([(0, 3), (8, 3), (8, 12)], 0.5),
        ([(2, 20), (20, 20)], 1.0),
        ([(-5, -5), (-5, 10), (0, 14)], 2.0),
        ([(20, 0), (25, 2)], 0.2),  # exactly the pen
    ]
    pads = [shapely.Point(15, 15).buffer(0.8), shapely.box(7.2, 11.2, 8.8, 12.8),
            shapely.box(24, 1, 26, 3)]
    pour = shapely.box(30, 0, 50, 15).difference(shapely.Point(40, 7).buffer(3))  # pour with a hole
    return make_layer(traces, pads + [pour])


def test_print_synthetic_coverage_and_spill():
    layer = synthetic_board()
    tp = print_paths(layer, PEN)
    cov, spill = independent_coverage(layer, tp.paths, PEN)
    print(f"synthetic: coverage {cov:.4f} spill {spill:.5f} stats {tp.stats['coverage']:.4f}")
    assert cov >= 0.98
    assert spill <= 0.01
    assert tp.stats["n_narrow_skipped"] == 0
    assert abs(tp.stats["coverage"] - cov) < 0.005  # the raster estimate agrees
    assert all(p.op == "print" for p in tp.paths)
    assert tp.stats["print_length_mm"] > 0


def test_wide_trace_gets_parallel_passes_within_copper():
    layer = make_layer([([(0, 0), (20, 0)], 1.2)])
    tp = print_paths(layer, PEN, coverage=False)
    # levels from (w - pen)/2 = 0.5 down to pen/2 at steps <= 0.9 pen: 0.5, 0.367, 0.233, 0.1
    assert len(tp.paths) == 4 and all(p.closed for p in tp.paths)
    half = sorted(p.coords[:, 1].max() for p in tp.paths)
    np.testing.assert_allclose(half, [0.1, 0.1 + 0.4 / 3, 0.1 + 0.8 / 3, 0.5], atol=1e-3)
    pts = np.concatenate([p.coords for p in tp.paths])
    assert np.abs(pts[:, 1]).max() <= 0.5 + 1e-6  # pen edge stays on the copper edge
    cov, spill = independent_coverage(layer, tp.paths, PEN)
    assert cov >= 0.99 and spill < 1e-4


def test_trace_at_pen_width_is_its_centreline():
    layer = make_layer([([(0, 0), (5, 0), (5, 5)], PEN)])
    tp = print_paths(layer, PEN, coverage=False)
    assert len(tp.paths) == 1
    np.testing.assert_allclose(tp.paths[0].coords, [(0, 0), (5, 0), (5, 5)])
    assert tp.paths[0].source.startswith("synthetic.gbr:1 trace")


def test_narrow_trace_is_skipped_and_counted():
    layer = make_layer([([(0, 0), (10, 0)], 0.1), ([(0, 5), (10, 5)], 0.5)],
                       pads=[shapely.box(20, 0, 20.15, 5)])  # a pad narrower than the pen
    tp = print_paths(layer, PEN)
    assert tp.stats["n_narrow_traces"] == 1
    assert tp.stats["n_narrow_pads"] == 1
    assert tp.stats["n_narrow_skipped"] == 2
    pts = np.concatenate([p.coords for p in tp.paths])
    assert np.all(np.abs(pts[:, 1] - 5) < 0.3)  # only the wide trace printed
    excluded = shapely.union_all([shapely.LineString([(0, 0), (10, 0)]).buffer(0.05, quad_segs=16),
                                  shapely.box(20, 0, 20.15, 5)])
    cov, spill = independent_coverage(layer, tp.paths, PEN, excluded)
    assert cov >= 0.98 and spill <= 0.01
    assert tp.stats["coverage"] >= 0.98


def test_clear_trace_cut_is_respected():
    pour = shapely.box(0, 0, 10, 10)
    layer = make_layer(pads=[pour], clear_traces=[([(-1, 5), (11, 5)], 1.0)])
    layer.pads = layer.dark  # the fills' source already has the clear cut applied
    tp = print_paths(layer, PEN)
    cov, spill = independent_coverage(layer, tp.paths, PEN)
    assert cov >= 0.98 and spill <= 0.01


def test_pad_fill_rings_and_hatch():
    big = shapely.box(0, 0, 20, 10)
    layer = make_layer(pads=[big, shapely.Point(30, 5).buffer(1.0)])
    tp = print_paths(layer, PEN, max_rings=3)
    assert tp.stats["n_hatched"] == 2  # the box and the round pad's core (r 1.0 > 3 rings)
    assert any(p.source.endswith(" pour hatch") for p in tp.paths)
    cov, spill = independent_coverage(layer, tp.paths, PEN)
    assert cov >= 0.98 and spill <= 0.01


@pytest.mark.parametrize("rel", [
    "arduino-shield/arduino-shield-F_Cu.gbr",
    "kroneum/kroneum-F.Cu.gbr",
    pytest.param("kicad-older/chibi_2024-F.Cu.gbr", marks=pytest.mark.slow),
])
def test_print_corpus_coverage(corpus, rel):
    from pcbgantry.board.gerber import read_gerber

    layer = read_gerber(str(corpus(rel)))
    tp = print_paths(layer, PEN)
    cov, spill = independent_coverage(layer, tp.paths, PEN)
    print(f"{rel}: coverage {cov:.4f} spill {spill:.6f} ({spill * layer.dark.area:.4f} mm2), "
          f"stats coverage {tp.stats['coverage']:.4f} spill {tp.stats['spill_fraction']:.5f}, "
          f"narrow {tp.stats['n_narrow_skipped']}, paths {len(tp.paths)}")
    assert tp.stats["n_narrow_skipped"] == 0
    assert cov >= 0.98
    assert spill <= 0.01


# --- isolation --------------------------------------------------------------------------------

def test_isolation_of_round_pad_is_circle_r_plus_half_tool():
    R, d = 1.0, 0.3
    pad = shapely.Point(2, 3).buffer(R, quad_segs=128)
    layer = make_layer(pads=[pad])
    tp = isolation_paths(layer, d)
    assert len(tp.paths) == 1 and tp.paths[0].closed and tp.paths[0].op == "isolate"
    r = np.hypot(*(tp.paths[0].coords - (2, 3)).T)
    np.testing.assert_allclose(r, R + d / 2, rtol=2e-3)


def test_isolation_passes_spaced_by_overlap():
    R, d, overlap = 1.0, 0.4, 0.25
    layer = make_layer(pads=[shapely.Point(0, 0).buffer(R, quad_segs=128)])
    tp = isolation_paths(layer, d, passes=3, overlap=overlap)
    assert len(tp.paths) == 3
    radii = [np.hypot(*p.coords.T).mean() for p in tp.paths]
    expect = [R + d / 2 + k * d * (1 - overlap) for k in range(3)]
    np.testing.assert_allclose(radii, expect, rtol=3e-3)
    assert tp.stats["pass_offsets_mm"] == pytest.approx([d / 2 + k * d * (1 - overlap) for k in range(3)])


def test_isolation_follows_interiors_and_counts_merged():
    ring = shapely.box(0, 0, 10, 10).difference(shapely.box(3, 3, 7, 7))  # copper with a window
    near = [shapely.box(20, 0, 21, 1), shapely.box(21.1, 0, 22, 1)]  # 0.1 mm gap < tool
    tp = isolation_paths(make_layer(pads=[ring] + near), 0.2)
    assert tp.stats["n_copper_islands"] == 3
    assert tp.stats["n_merged"] == 1
    assert len(tp.paths) == 3  # outside and window of the ring, one round the merged pair
    areas = [shapely.Polygon(p.coords).area for p in tp.paths]
    assert any(a == pytest.approx((4 - 0.2) ** 2, rel=1e-3) for a in areas)  # window shrinks by r


# --- drills and outline -----------------------------------------------------------------------

def test_drill_paths_hits_and_slots():
    layer = Layer(path="x.drl", kind="excellon", role="drill", units="mm",
                  holes=Holes(np.array([[1.0, 2.0], [3.0, 4.0]]), np.array([0.8, 1.0]), np.array([10, 11])),
                  slots=Slots(np.array([[[0.0, 0.0], [2.0, 0.0]]]), np.array([1.2]), np.array([20])))
    tp = drill_paths(layer)
    assert [p.coords.shape for p in tp.paths] == [(1, 2), (1, 2), (2, 2)]
    assert all(p.op == "drill" for p in tp.paths)
    assert [p.tool_mm for p in tp.paths] == [0.8, 1.0, 1.2]
    assert tp.paths[0].source == "x.drl:10 hole 0.800 mm"
    assert tp.stats["n_holes"] == 2 and tp.stats["n_slots"] == 1 and tp.stats["n_tools"] == 3


def test_drill_paths_corpus(corpus):
    from pcbgantry.board.excellon import read_excellon

    layer = read_excellon(str(corpus("kicad-older/chibi_2024.drl")))
    tp = drill_paths(layer)
    assert len(tp.paths) == len(layer.holes) + len(layer.slots) > 0
    np.testing.assert_allclose(np.concatenate([p.coords for p in tp.paths[:len(layer.holes)]]), layer.holes.xy)


def test_outline_from_draws_offsets_outside_and_inside_cutout():
    # board 0..40 x 0..30 drawn as four segments out of order and reversed, plus a 10x10 cut-out
    sq = [((0, 0), (40, 0)), ((40, 30), (40, 0)), ((0, 30), (40, 30)), ((0, 0), (0, 30)),
          ((10, 10), (20, 10)), ((20, 10), (20, 20)), ((20, 20), (10, 20)), ((10, 20), (10, 10))]
    d = Draws(np.array(sq, dtype=float), np.full(len(sq), 0.1), np.ones(len(sq), bool), np.zeros(len(sq), np.int64))
    layer = Layer(path="edge.gbr", kind="gerber", role="outline", units="mm", draws=d)
    tool = 2.0
    tp = outline_paths(layer, tool)
    assert tp.stats["n_loops"] == 2 and tp.stats["n_cutouts"] == 1
    assert len(tp.paths) == 2 and all(p.closed and p.op == "outline" for p in tp.paths)
    polys = sorted((shapely.Polygon(p.coords) for p in tp.paths), key=lambda g: -g.area)
    assert polys[0].bounds == pytest.approx((-1, -1, 41, 31))
    assert polys[1].bounds == pytest.approx((11, 11, 19, 19))
    assert tp.stats["board_mm2"] == pytest.approx(40 * 30 - 100)


def test_outline_from_region():
    layer = Layer(path="edge.gbr", kind="gerber", role="outline", units="mm",
                  dark=shapely.box(0, 0, 5, 5), pads=shapely.box(0, 0, 5, 5))
    tp = outline_paths(layer, 1.0)
    assert tp.stats["from"] == "regions"
    assert shapely.Polygon(tp.paths[0].coords).bounds == pytest.approx((-0.5, -0.5, 5.5, 5.5))


@pytest.mark.parametrize("rel", ["kicad-older/chibi_2024-Edge.Cuts.gbr", "kroneum/kroneum-Edge.Cuts.gbr"])
def test_outline_corpus(corpus, rel):
    from pcbgantry.board.gerber import read_gerber

    layer = read_gerber(str(corpus(rel)))
    tp = outline_paths(layer, 2.0)
    assert tp.stats["n_open_pieces"] == 0
    assert len(tp.paths) >= 1
    b = tp.stats["board_bounds_mm"]
    outer = max((shapely.Polygon(p.coords) for p in tp.paths), key=lambda g: g.area)
    assert outer.bounds == pytest.approx((b[0] - 1, b[1] - 1, b[2] + 1, b[3] + 1), abs=1e-3)
