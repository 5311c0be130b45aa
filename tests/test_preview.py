"""preview.png: what is drawn where, checked against independent references (matplotlib's own
axes transform and colormap, shapely's exact areas, matplotlib's own axes and vector drawing)."""

import io
import pickle
from types import SimpleNamespace

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from pcbgantry.motion.moves import DRILL, PLUNGE, PRINT, RETRACT, TRAVEL, Moves
from pcbgantry.motion.segment import Placement
from pcbgantry.io.outputs import figure_png
from pcbgantry.render import preview as P
from pcbgantry.render import raster as R
from pcbgantry.render.preview import _polyline

WORK = (0x7A / 255, 0x1F / 255, 0x1F / 255)  # untimed work moves
TRAVEL_GREY = 0.55
COPPER_TOP = (0xD9 / 255, 0xA4 / 255, 0x41 / 255)
COPPER_BOTTOM = (0x6F / 255, 0xA8 / 255, 0xDC / 255)
PX_PER_PT = 120 / 72


def render(data, **kw):
    """(RGB image in 0..1, rows from the top; the main axes; the figure) as preview.png has it."""
    fig = P.preview_figure(data, **kw)
    ax = fig.axes[0]
    img = np.asarray(Image.open(io.BytesIO(figure_png(fig, tight=False))).convert("RGB")) / 255.0
    return img, ax, fig


def to_px(ax, img, x, y):
    """(row, col) float of data point (x, y) per matplotlib's transform (pixel centres at .5)."""
    dx, dy = ax.transData.transform((x, y))
    return img.shape[0] - dy, dx


def at(img, rc):
    return img[int(np.floor(rc[0])), int(np.floor(rc[1]))]


def pixel_centre_y(ax, img, y):
    """A data y near ``y`` whose pixel row centre it is (so a horizontal line through it covers
    that row symmetrically)."""
    r, _ = to_px(ax, img, 0.0, y)
    r_c = np.floor(r) + 0.5
    return float(ax.transData.inverted().transform((0.0, img.shape[0] - r_c))[1])


def frame_moves(extra_start=(), extra_end=(), extra_kind=(), extra_speed=()):
    """Travel round a fixed 100 x 80 mm frame (fixing the view), plus the given moves."""
    corners = np.array([[0, 0], [100, 0], [100, 80], [0, 80], [0, 0.0]])
    start = np.r_[corners[:-1], np.reshape(extra_start, (-1, 2))]
    end = np.r_[corners[1:], np.reshape(extra_end, (-1, 2))]
    kind = np.r_[np.full(4, TRAVEL), np.asarray(extra_kind, dtype=np.int8)].astype(np.int8)
    speed = np.r_[np.full(4, 50.0), np.asarray(extra_speed, dtype=float)]
    return start, end, kind, speed


def view_of(timed=False):
    """The axes and image of the bare frame (the same view as any job inside it)."""
    s, e, k, v = frame_moves()
    if timed:  # a colorbar narrows the plot: a work move (a dot far inside) makes it timed
        s, e, k, v = frame_moves([[50, 40]], [[50, 40.0]], [PRINT], [1.0])
    img, ax, _ = render(P.PreviewData([], s, e, k, v if timed else None, "t"))
    return ax, img


def coverage(pix, colour):
    """How much of ``colour`` over white a pixel shows, from its most contrasted channel."""
    c = np.asarray(colour, float)
    ch = int(np.argmax(1.0 - c))
    return (1.0 - pix[..., ch]) / (1.0 - c[ch])


# ---------------------------------------------------------------- lines


def test_work_line_is_where_the_axes_put_it_with_its_width():
    ax0, img0 = view_of()
    y = pixel_centre_y(ax0, img0, 33.3)
    s, e, k, v = frame_moves([[20, y]], [[80, y]], [PRINT], [10.0])
    img, ax, _ = render(P.PreviewData([], s, e, k, None, "t"))
    assert np.allclose(ax.transData.get_matrix(), ax0.transData.get_matrix())
    r, c = to_px(ax, img, 50, y)
    centre = at(img, (r, c))
    assert np.abs(centre - WORK).max() < 0.1, centre  # fully covered: the line's colour
    # across the line its coverage adds up to its width, 0.9 pt
    column = img[int(r) - 5:int(r) + 6, int(c)]
    assert abs(coverage(column, WORK).sum() - 0.9 * PX_PER_PT) < 0.12
    for off in (-4, 4):  # off the line: background (white, or a faint grid line)
        assert at(img, (r + off, c)).min() > 0.8
    # along it: ends where the segment does (within the line's round end, < 1 px)
    _, c_end = to_px(ax, img, 80, y)
    assert coverage(at(img, (r, c_end - 1.5)), WORK) > 0.8
    assert coverage(at(img, (r, c_end + 2.5)), WORK) < 0.05


def test_travel_is_dashed_grey_dashes_alternating_along_it():
    ax0, img0 = view_of()
    y = pixel_centre_y(ax0, img0, 47.0)
    s, e, k, v = frame_moves([[10, y]], [[90, y]], [TRAVEL], [10.0])
    img, ax, _ = render(P.PreviewData([], s, e, k, None, "t"))
    r, c0 = to_px(ax, img, 10, y)
    _, c1 = to_px(ax, img, 90, y)
    row = img[int(r), int(c0) + 2:int(c1) - 2]
    assert np.allclose(row.min(axis=1), row.max(axis=1), atol=0.02)  # grey
    on = coverage(row, (TRAVEL_GREY,) * 3) > 0.4
    # runs of on and off, 3 line widths each (matplotlib's (3, 3) dash at 0.5 pt)
    edges = np.flatnonzero(np.diff(on.astype(int)))
    runs = np.diff(edges)
    dash = 3 * 0.5 * PX_PER_PT
    assert len(edges) > 0.8 * 2 * len(row) / (2 * dash)
    assert np.all(np.abs(runs - dash) <= 1.5), runs
    assert at(img, (r, c0 + 30)).min() > 0.3 and coverage(row, (TRAVEL_GREY,) * 3).max() < 1.05


def test_speed_classes_get_their_colormap_colour():
    import matplotlib as mpl

    ax0, img0 = view_of(timed=True)
    ys = [pixel_centre_y(ax0, img0, y) for y in (20.0, 40.0, 60.0)]
    top = 12.0
    speeds = [top, 0.3 * top, 0.51 * top]  # classes 11, 3, 6 of 12
    s, e, k, v = frame_moves([[20, y] for y in ys], [[80, y] for y in ys], [PRINT] * 3, speeds)
    img, ax, fig = render(P.PreviewData([], s, e, k, v, "t"))
    cmap = mpl.colormaps["viridis"]
    for y, speed in zip(ys, speeds):
        cls = min(int(np.floor(12 * speed / top)), 11)
        want = np.array(cmap((cls + 0.5) / 12)[:3])
        got = at(img, to_px(ax, img, 50, y))
        assert np.abs(got - want).max() < 0.1, (speed, got, want)
    # the colorbar: viridis from 0 (bottom) to the top speed (top)
    l, b, w, h = P.COLORBAR_BOX
    H, W = img.shape[:2]
    x = int((l + w / 2) * W)
    assert np.abs(img[int(H - (b + 0.99 * h) * H), x] - cmap(0.99)[:3]).max() < 0.05
    assert np.abs(img[int(H - (b + 0.01 * h) * H), x] - cmap(0.01)[:3]).max() < 0.05


def test_drill_hit_is_a_circle_round_its_centre():
    ax0, img0 = view_of()
    s, e, k, v = frame_moves([[30, 30]], [[30, 30.0]], [DRILL], [0.0])
    img, ax, _ = render(P.PreviewData([], s, e, k, None, "t"))
    r, c = to_px(ax, img, 30, 30)
    assert at(img, (r, c)).min() > 0.7  # hollow
    rad = 3 * PX_PER_PT / 2  # marker size 3 pt
    for dr, dc in ((0, rad), (0, -rad), (rad, 0), (-rad, 0)):
        ring = img[int(r + dr) - 1:int(r + dr) + 2, int(c + dc) - 1:int(c + dc) + 2]
        assert ring.min() < 0.45


@settings(max_examples=25, deadline=None)
@given(st.floats(0, np.pi), st.floats(0, 1), st.floats(0, 1), st.sampled_from([0.75, 0.4167]))
def test_line_coverage_matches_the_exact_area_of_the_band(angle, fu, fv, hw):
    """Pieces splatted along a straight segment cover each pixel as much as the band of the
    line's width does (shapely's exact area), within the kernel's sampling error."""
    w = h = 24
    grid = R.Grid(0.0, float(h), 1.0, w, h)  # 1 px per mm, rows from the top
    cu, cv = 12 + fu, 12 + fv
    d = np.array([np.cos(angle), np.sin(angle)]) * 9.0
    a, b = np.array([cu, cv]) - d, np.array([cu, cv]) + d
    step = 0.5 if hw > 0.5 else 0.35
    f = np.float32
    pu, pv, _ = R.line_pieces(np.array([a[0]], f), np.array([a[1]], f), np.array([b[0]], f), np.array([b[1]], f), step)
    buf = np.zeros((1, h + 2, w + 2), np.float32)
    R.splat(buf, 0, pu, pv, hw, step, grid)
    got = buf[0, 1:-1, 1:-1]
    band = shapely.LineString([a, b]).buffer(hw, cap_style="flat")
    jj, ii = np.mgrid[0:h, 0:w]
    boxes = shapely.box(ii, jj, ii + 1, jj + 1)
    exact = shapely.area(shapely.intersection(boxes, band))
    # away from the ends (where the pieces end in a half piece, not square)
    centres = shapely.points(ii + 0.5, jj + 0.5)
    inner = shapely.distance(centres, shapely.LineString([a + d / 9 * 2, b - d / 9 * 2])) < 3
    inner &= shapely.distance(centres, shapely.points(a[0], a[1])) > 2.5
    inner &= shapely.distance(centres, shapely.points(b[0], b[1])) > 2.5
    err = np.abs(np.minimum(got, 1.0) - exact)[inner]
    assert err.max() < 0.12, err.max()
    assert err.mean() < 0.025
    # all of it: the ink of the band within a few % (a pixel's coverage is taken from its
    # centre's distance to the line, exact across a row or column, near it on a slant)
    assert abs(got.sum() - band.area) < 0.08 * band.area


def test_line_pieces_tile_a_path_evenly_across_segment_joins():
    """A run of tiny segments gets pieces every step of its length, as one long segment does."""
    t = np.linspace(0, 40, 401)
    pts = np.c_[t, 0.1 * np.sin(t / 3)].astype(np.float32)
    u, v, seg = R.line_pieces(pts[:-1, 0], pts[:-1, 1], pts[1:, 0], pts[1:, 1], 0.5)
    length = np.hypot(*np.diff(pts.astype(float), axis=0).T).sum()
    assert abs(len(u) - length / 0.5) <= 1
    gaps = np.hypot(np.diff(u), np.diff(v))
    assert np.allclose(gaps, 0.5, atol=0.01)
    # every piece on its segment
    a, b = pts[seg], pts[seg + 1]
    cross = (b[:, 0] - a[:, 0]) * (v - a[:, 1]) - (b[:, 1] - a[:, 1]) * (u - a[:, 0])
    assert np.abs(cross).max() < 1e-3


def test_a_run_shorter_than_a_piece_is_still_drawn():
    """Three separate runs 0.1 px long: pieces fall every 0.5 px of the path, so the third holds
    one (at 0.25) and the first two get a piece at their start instead of vanishing."""
    f = np.float32
    su, sv = np.array([3.0, 9.0, 15.0], f), np.array([3.0, 9.0, 15.0], f)
    u, v, seg = R.line_pieces(su, sv, su + f(0.1), sv, 0.5)
    assert sorted(seg) == [0, 1, 2]
    got = {int(s_): (round(float(a), 3), round(float(b), 3)) for a, b, s_ in zip(u, v, seg)}
    assert got[0] == (3.0, 3.0) and got[1] == (9.0, 9.0) and got[2] == (15.05, 15.0)


# ---------------------------------------------------------------- copper


def copper_cases():
    # (off the grid lines, which show through the copper)
    pad = shapely.Point(41.3, 51.7).buffer(3.0)
    ring = shapely.Point(61.3, 31.7).buffer(4.0).difference(shapely.Point(61.3, 31.7).buffer(2.0))
    return pad, ring


@pytest.mark.parametrize("raster_copper", [False, True])
def test_copper_colour_inside_a_pad_and_not_outside(monkeypatch, raster_copper):
    if raster_copper:
        monkeypatch.setattr(P, "COPPER_VECTOR_MAX", 0)  # the raster's scanline fill, not Agg
    pad, ring = copper_cases()
    s, e, k, v = frame_moves()
    geoms = np.array([pad, shapely.reverse(ring)], dtype=object)  # any orientation
    img, ax, _ = render(P.PreviewData([("copper_top", geoms, Placement())], s, e, k, None, "t"))
    want = 0.45 * np.array(COPPER_TOP) + 0.55  # alpha 0.45 over white
    assert np.abs(at(img, to_px(ax, img, 41.3, 51.7)) - want).max() < 0.03
    assert np.abs(at(img, to_px(ax, img, 64.3, 31.7)) - want).max() < 0.03  # in the ring
    assert at(img, to_px(ax, img, 61.3, 31.7)).min() > 0.8  # its hole
    assert at(img, to_px(ax, img, 47.3, 51.7)).min() > 0.8  # beside the pad


@pytest.mark.parametrize("raster_copper", [False, True])
def test_bottom_copper_mirrored_as_placed(monkeypatch, raster_copper):
    if raster_copper:
        monkeypatch.setattr(P, "COPPER_VECTOR_MAX", 0)
    pad = shapely.Point(31.3, 21.7).buffer(3.0)  # file coordinates: on the machine (-x + 100, y + 10)
    placement = Placement(offset_mm=(100.0, 10.0), mirror_x=True)
    s, e, k, v = frame_moves()
    img, ax, _ = render(P.PreviewData([("copper_bottom", pad, placement)], s, e, k, None, "t"))
    want = 0.45 * np.array(COPPER_BOTTOM) + 0.55
    assert np.abs(at(img, to_px(ax, img, 68.7, 31.7)) - want).max() < 0.03
    assert at(img, to_px(ax, img, 31.3, 31.7)).min() > 0.8


def shape(x, y, r, ang, rect, rev):
    """A pad (with a hole when large) or a rotated rectangle, in either orientation."""
    g = shapely.Point(x, y).buffer(r) if not rect else shapely.affinity.rotate(
        shapely.box(x - r, y - r / 3, x + r, y + r / 3), ang, use_radians=True)
    if r > 2 and not rect:
        g = g.difference(shapely.Point(x, y).buffer(r / 2))  # a hole
    return shapely.reverse(g) if rev else g


def fill_error(geoms, k, mirror):
    """|fill coverage - exact coverage of the union| per pixel (shapely's areas)."""
    placement = Placement(offset_mm=(20.0, 0.0), mirror_x=True) if mirror else Placement()
    rings = R.copper_rings(np.array(geoms, dtype=object), placement)
    w = h = int(20 * k)
    got = R.fill_coverage(rings, R.Grid(0.0, 20.0, k, w, h)).reshape(h, w)
    union = shapely.union_all([shapely.transform(g, placement.apply) for g in geoms])
    jj, ii = np.mgrid[0:h, 0:w]
    boxes = shapely.box(ii / k, 20 - (jj + 1) / k, (ii + 1) / k, 20 - jj / k)
    return np.abs(got - shapely.area(shapely.intersection(boxes, union)) * k * k)


SHAPE = st.tuples(st.floats(0.3, 4), st.floats(0, 3), st.booleans(), st.booleans())


@settings(max_examples=20, deadline=None)
@given(st.lists(st.tuples(st.floats(2, 18), st.floats(2, 18)), min_size=1, max_size=6),
       st.lists(SHAPE, min_size=6, max_size=6), st.sampled_from([1.0, 3.7]), st.booleans())
def test_fill_coverage_matches_the_exact_area_of_the_union(centres, shapes, k, mirror):
    """Overlapping pads, rotated rectangles and rings, either orientation: the fill covers the
    pixels as their union does (shapely, exactly). Where edges of two primitives cross one pixel
    their partial coverages add (so a pixel can come out up to about half a pixel darker: a pad
    flashed twice has a darker rim), hence the loose bound on the worst pixel."""
    err = fill_error([shape(x, y, *sh) for (x, y), sh in zip(centres, shapes)], k, mirror)
    assert err.mean() < 0.02
    assert err.max() < 0.6


@settings(max_examples=20, deadline=None)
@given(st.lists(SHAPE, min_size=1, max_size=4), st.sampled_from([1.0, 3.7]), st.booleans())
def test_fill_coverage_of_shapes_apart_is_exact_to_the_scanlines(shapes, k, mirror):
    """Shapes that share no pixel: every pixel is within the scanlines' sampling of the exact
    coverage (five a pixel row: up to 0.1 of a pixel per edge along a row, and a thin shape puts
    two edges in one)."""
    geoms = [shape(4 + 9.5 * (i % 2), 4 + 9.5 * (i // 2), min(sh[0], 3.0), *sh[1:]) for i, sh in enumerate(shapes)]
    err = fill_error(geoms, k, mirror)
    assert err.max() < 0.21, err.max()
    assert err.mean() < 0.01


def test_preview_uses_the_primitives_and_leaves_the_union_alone(monkeypatch):
    """Without a clear run the copper comes from Layer.dark_runs; the union is never made."""
    from pcbgantry.board import layer as layer_mod
    from pcbgantry.board.layer import Layer

    pads = np.array([shapely.Point(31.3 + 3 * i, 41.7).buffer(2.0) for i in range(5)], dtype=object)
    layer = Layer("x.gbr", "gerber", "copper_top", "mm", dark_runs=((True, pads),))

    def no_union(*a, **k):
        raise AssertionError("the preview computed the dark area's union")

    monkeypatch.setattr(layer_mod, "paint_runs", no_union)
    s, e, k, _ = frame_moves()
    job = SimpleNamespace(layers=[SimpleNamespace(source=layer, placement=Placement())],
                          moves=Moves(s, e, k, np.ones(len(k)), np.zeros(len(k), np.int32), np.full(len(k), np.inf),
                                      np.zeros(len(k)), ["t"]), plan=None)
    data = P.preview_data(job)
    img, ax, _ = render(pickle.loads(pickle.dumps(data)))
    want = 0.45 * np.array(COPPER_TOP) + 0.55
    assert np.abs(at(img, to_px(ax, img, 35.8, 41.7)) - want).max() < 0.03  # where pads overlap: once
    assert at(img, to_px(ax, img, 35.8, 45.7)).min() > 0.8


def test_a_clear_run_is_cut_out_of_the_copper():
    from pcbgantry.board.layer import Layer

    dark = np.array([shapely.box(21.3, 21.3, 58.7, 48.7)], dtype=object)
    clear = np.array([shapely.Point(41.3, 35.7).buffer(5.0)], dtype=object)
    layer = Layer("x.gbr", "gerber", "copper_top", "mm", dark_runs=((True, dark), (False, clear)))
    s, e, k, _ = frame_moves()
    job = SimpleNamespace(layers=[SimpleNamespace(source=layer, placement=Placement())],
                          moves=Moves(s, e, k, np.ones(len(k)), np.zeros(len(k), np.int32), np.full(len(k), np.inf),
                                      np.zeros(len(k)), ["t"]), plan=None)
    img, ax, _ = render(P.preview_data(job))
    want = 0.45 * np.array(COPPER_TOP) + 0.55
    assert np.abs(at(img, to_px(ax, img, 25.3, 25.3)) - want).max() < 0.03
    assert at(img, to_px(ax, img, 41.3, 35.7)).min() > 0.8


# ---------------------------------------------------------------- against matplotlib itself


@pytest.mark.parametrize("timed,offset", [(True, 0.0), (False, -55.0)])
def test_axes_ticks_labels_grid_and_colorbar_are_matplotlibs(timed, offset):
    """Outside the plot the figure is what matplotlib's own axes and colorbar draw for the same
    box and limits (ticks, tick labels, grid, axis labels, title, colorbar)."""
    import matplotlib as mpl
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rng = np.random.default_rng(3)
    n = 40
    start = np.c_[rng.uniform(0, 80, n) + offset, rng.uniform(0, 60, n)]
    end = start + rng.normal(0, 5, (n, 2))
    speed = rng.uniform(0, 17, n)
    data = P.PreviewData([], start, end, np.zeros(n, np.int8), speed if timed else None, "a title")
    img, ax, fig = render(data)
    ref = Figure(figsize=(9, 7), dpi=120)
    FigureCanvasAgg(ref)
    rax = ref.add_axes(ax.get_position().bounds)
    rax.set_xlim(ax.get_xlim())
    rax.set_ylim(ax.get_ylim())
    rax.set_axisbelow(True)
    rax.grid(True, lw=0.3, alpha=0.5)
    rax.set_xlabel("machine X (mm)")
    rax.set_ylabel("machine Y (mm)")
    rax.set_title("a title")
    if timed:
        top = float(np.float32(speed).max())
        ref.colorbar(mpl.cm.ScalarMappable(cmap="viridis", norm=mpl.colors.Normalize(0, top)),
                     cax=ref.add_axes(P.COLORBAR_BOX), label="planned peak speed (mm/s)")
    want = np.asarray(Image.open(io.BytesIO(figure_png(ref, tight=False))).convert("RGB")) / 255.0
    x0, y0, x1, y1 = np.array(rax.bbox.extents)
    H = img.shape[0]
    outside = np.ones(img.shape[:2], dtype=bool)
    outside[int(H - y1) - 1:int(np.ceil(H - y0)) + 1, int(x0) - 1:int(np.ceil(x1)) + 1] = False
    diff = np.abs(img - want).max(axis=2)[outside]
    assert diff.max() < 0.05, diff.max()


def test_raster_agrees_with_the_vector_drawing_on_a_corpus_board(corpus):
    from pcbgantry.pipeline.plan import PlanOptions, run_plan
    from pcbgantry.machine import default_machine

    path = corpus("kicad-older/chibi_2024-F.Cu.gbr")
    data = P.preview_data(run_plan([str(path)], default_machine(), PlanOptions()))
    raster, _, _ = render(data)
    vector, _, _ = render(data, raster=False)
    diff = np.abs(raster - vector).max(axis=2)
    assert (diff > 0.25).mean() < 0.01
    assert np.abs(raster - vector).mean() < 0.01


def test_empty_preview_draws():
    img, ax, _ = render(P.PreviewData([], np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int8), None, "empty"))
    assert img.shape == (840, 1080, 3)


def test_plunges_and_retracts_alone_draw_nothing_in_the_plot():
    s = np.array([[10, 10], [10, 10], [90, 70.0]])
    k = np.array([PLUNGE, RETRACT, TRAVEL], np.int8)
    img, ax, _ = render(P.PreviewData([], s, s + [[0, 0], [0, 0], [0.0, 0.0]], k, None, "t"))
    r, c = to_px(ax, img, 10, 10)
    assert at(img, (r, c)).min() > 0.8


# ---------------------------------------------------------------- polyline (the vector drawing)


def segments_of(x, y):
    """Consecutive point pairs of a NaN-separated polyline."""
    p = np.c_[x, y]
    ok = ~np.isnan(p[:-1, 0]) & ~np.isnan(p[1:, 0])
    return {(tuple(a), tuple(b)) for a, b in zip(p[:-1][ok], p[1:][ok])}


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 3), st.integers(0, 3), st.booleans()), min_size=1, max_size=60))
def test_polyline_draws_every_segment_and_nothing_else(steps):
    # a walk on a small grid that sometimes jumps (a travel left out of the drawn kind)
    pts, starts, ends = (0.0, 0.0), [], []
    for dx, dy, jump in steps:
        if jump:
            pts = (pts[0] + 10.0, pts[1])
        nxt = (pts[0] + dx, pts[1] + dy)
        starts.append((*pts, 0.0))
        ends.append((*nxt, 0.0))
        pts = nxt
    s, e = np.array(starts), np.array(ends)
    x, y = _polyline(s, e)
    want = {(tuple(a[:2]), tuple(b[:2])) for a, b in zip(s, e)}
    assert segments_of(x, y) == want
    # one point per move plus one per run start (and a NaN between runs)
    runs = 1 + int(np.any(s[1:, :2] != e[:-1, :2], axis=1).sum())
    assert len(x) == len(s) + runs + (runs - 1)


def test_empty():
    x, y = _polyline(np.zeros((0, 3)), np.zeros((0, 3)))
    assert len(x) == 0 and len(y) == 0


# ---------------------------------------------------------------- sending it to another process


