"""Placement, arc segmentation by chord tolerance (GRBL), path-to-move expansion, travel checks."""

import importlib.util
import json
from pathlib import Path as FsPath

import numpy as np
import pytest

from pcbgantry.errors import InputError
from pcbgantry.machine import default_machine
from pcbgantry.motion.segment import Placement, arc_chord_counts, check_travel, compute_placement
from pcbgantry.motion.moves import KIND_CODES, Moves


def test_lower_left_placement_puts_board_corner_at_margin():
    m = default_machine()
    pl = compute_placement((-10.0, -120.0, 20.0, -100.0), m)  # KiCad page coordinates, negative Y
    corner = pl.apply(np.array([[-10.0, -120.0]]))[0]
    assert corner == pytest.approx([m.tool.margin_mm, m.tool.margin_mm])


def test_mirrored_placement_keeps_board_inside_and_flips_x():
    m = default_machine()
    b = (0.0, 0.0, 30.0, 20.0)
    pl = compute_placement(b, m, mirror_x=True)
    pts = pl.apply(np.array([[0.0, 0.0], [30.0, 20.0]]))
    # The file's left edge lands on the right: x' = -x + dx; the board spans margin .. margin + 30.
    assert pts[0, 0] - pts[1, 0] == pytest.approx(30.0)
    assert pts[:, 0].min() == pytest.approx(m.tool.margin_mm)
    assert pl.as_json() == {"offset_mm": [pytest.approx(35.0), pytest.approx(5.0)], "mirror_x": True}


def test_center_and_file_origins_and_offset():
    m = default_machine()
    b = (0.0, 0.0, 30.0, 20.0)
    c = compute_placement(b, m, "center").apply(np.array([[15.0, 10.0]]))[0]
    assert c == pytest.approx([150.0, 100.0])
    f = compute_placement(b, m, "file", offset=(3.0, 4.0)).apply(np.array([[1.0, 2.0]]))[0]
    assert f == pytest.approx([4.0, 6.0])
    with pytest.raises(InputError):
        compute_placement(b, m, "upper-right")


def test_chord_count_bounds_the_sagitta():
    rng = np.random.default_rng(1)
    r = 10 ** rng.uniform(-1, 3, 2000)
    sweep = rng.uniform(0.01, 2 * np.pi, 2000)
    tol = 0.002
    n = arc_chord_counts(r, sweep, tol)
    # GRBL's count makes each chord's half-length at most sqrt(tol (2r - tol)) * 2 / 2 ... i.e. the
    # sagitta r (1 - cos(theta / 2n)) stays within a factor of the tolerance; check against the
    # exact sagitta of the chord that count gives.
    sagitta = r * (1 - np.cos(sweep / n / 2))
    assert np.all(sagitta <= 4.01 * tol)
    # and the formula itself, independently written
    expected = np.maximum(np.floor(np.abs(0.5 * sweep * r) / np.sqrt(tol * (2 * r - tol))), 1)
    assert np.array_equal(n, expected.astype(np.int64))


def _moves(points, kind="print"):
    p = np.asarray(points, float)
    n = len(p) - 1
    return Moves(p[:-1], p[1:], np.full(n, KIND_CODES[kind], np.int8), np.full(n, 10.0),
                 np.arange(n, dtype=np.int32), np.full(n, np.inf), np.zeros(n),
                 [f"board.gbr:{i + 1}" for i in range(n)])


def test_travel_check_names_the_move_and_its_source():
    m = default_machine()
    ok = _moves([[1, 1, 10], [299, 199, 10]])
    check_travel(ok, m)
    bad = _moves([[1, 1, 10], [50, 50, 10], [350, 50, 10]])
    with pytest.raises(InputError) as e:
        check_travel(bad, m)
    err = e.value
    assert err.path == "board.gbr" and err.line == 2
    assert "move 1" in err.message and "X = 350" in err.message and "[0, 300]" in err.message


def test_travel_check_rejects_non_finite():
    with pytest.raises(InputError):
        check_travel(_moves([[1, 1, 10], [np.nan, 1, 10]]), default_machine())


def _assert_connected(moves):
    """Each move starts where the one before it ended: the table is one continuous path."""
    assert np.allclose(moves.end[:-1], moves.start[1:], atol=1e-9, rtol=0)


def test_toolpaths_become_one_continuous_path_with_slots_and_hits():
    from pcbgantry.motion.segment import paths_to_moves
    from pcbgantry.toolpath import Path

    m = default_machine()
    paths = [Path(np.array([[10.0, 10.0]]), "drill", "hole"),
             Path(np.array([[20.0, 10.0], [20.0, 14.0]]), "drill", "slot"),
             Path(np.array([[30.0, 10.0], [35.0, 10.0], [35.0, 15.0]]), "print", "trace"),
             Path(np.array([[40.0, 10.0], [45.0, 10.0], [45.0, 15.0], [40.0, 10.0]]), "isolate", "loop", closed=True)]
    mv = paths_to_moves(paths, m, Placement())
    _assert_connected(mv)
    kinds = [KIND_CODES_INV[k] for k in mv.kind]
    # hole: travel, drill, retract; slot: travel, drill (plunge), cut along, retract
    assert kinds[:3] == ["travel", "drill", "retract"]
    assert kinds[3:7] == ["travel", "drill", "cut", "retract"]
    safe = m.tool.surface_z_mm + m.tool.pen_up_mm
    assert mv.start[0, 2] == safe and mv.end[-1, 2] == safe
    # the print strokes run at the pen-down height, the drill to the drill depth
    pr = mv.kind == KIND_CODES["print"]
    assert np.all(mv.start[pr, 2] == m.tool.surface_z_mm + m.tool.pen_down_mm)
    dr = mv.kind == KIND_CODES["drill"]
    assert np.all(mv.end[dr, 2] == pytest.approx(m.tool.surface_z_mm - m.tool.drill_depth_mm))


KIND_CODES_INV = {v: k for k, v in KIND_CODES.items()}


def test_gcode_moves_are_continuous_and_arcs_stay_on_their_circle(tmp_path):
    from pcbgantry.board.gcode import parse_gcode
    from pcbgantry.motion.segment import from_home, gcode_to_moves

    prog = parse_gcode("G21 G90\nG0 X10 Y10 Z1\nG1 Z-0.1 F60\nG2 X10 Y10 I5 J0 F300\n"
                       "G3 X20 Y20 R10\nG0 Z2\n", "t.ngc")
    m = default_machine()
    mv = from_home(gcode_to_moves(prog, m, Placement((50.0, 50.0))), m)
    _assert_connected(mv)
    # the full circle about (15 + 50, 10 + 50), r = 5: every chord end on it, chords within tolerance
    arc = np.isclose(mv.arc_radius, 5.0)
    assert arc.sum() > 10
    ends = mv.end[arc, :2] - [65.0, 60.0]
    assert np.allclose(np.hypot(*ends.T), 5.0, atol=1e-9)
    mid = (mv.start[arc, :2] + mv.end[arc, :2]) / 2 - [65.0, 60.0]
    assert np.all(5.0 - np.hypot(*mid.T) <= 4 * m.planner.chord_tolerance_mm)
    # n equal chords of a full circle add up to n 2 r sin(pi / n)
    n = int(arc.sum())
    assert mv.length[arc].sum() == pytest.approx(n * 2 * 5.0 * np.sin(np.pi / n), rel=1e-12)


# ----------------------------------------------------------------------------------------------
# paths_to_moves, check_travel, Moves.concat / take against the implementation they replaced


def rows_by_spec(paths, machine, placement, start_xy=None):
    """paths_to_moves as its docstring states it, one row at a time: per path a travel at the
    safe height to its first point, a plunge (for a drill, the drill stroke) to the work height
    of its operation, a stroke between consecutive points, a retract; then the rows of no length
    (numpy's norm of end - start not above 1e-9 mm) left out."""
    from pcbgantry.motion.moves import CUT, DRILL, PLUNGE, PRINT, RETRACT, TRAVEL

    if not paths:
        return Moves()
    t = machine.tool
    safe = t.surface_z_mm + t.pen_up_mm
    work_z = {"print": t.surface_z_mm + t.pen_down_mm, "isolate": t.surface_z_mm - t.cut_depth_mm,
              "outline": t.surface_z_mm - t.outline_depth_mm, "drill": t.surface_z_mm - t.drill_depth_mm}
    stroke = {"print": PRINT, "isolate": CUT, "outline": CUT, "drill": CUT}  # a slot is routed along
    here = start_xy if start_xy is not None else (machine.axes[0].travel_mm[0], machine.axes[1].travel_mm[0])
    rows = []  # (start, end, kind, feed, source)
    for i, p in enumerate(paths):
        xy = placement.apply(np.asarray(p.coords, float).reshape(-1, 2))
        z = work_z[p.op]
        rows.append(((here[0], here[1], safe), (*xy[0], safe), TRAVEL, t.travel_feed_mm_s, i))
        rows.append(((*xy[0], safe), (*xy[0], z), DRILL if p.op == "drill" else PLUNGE, t.plunge_feed_mm_s, i))
        rows += [((*a, z), (*b, z), stroke[p.op], t.print_feed_mm_s, i) for a, b in zip(xy[:-1], xy[1:])]
        rows.append(((*xy[-1], z), (*xy[-1], safe), RETRACT, t.travel_feed_mm_s, i))
        here = xy[-1]
    start = np.array([r[0] for r in rows], float)
    end = np.array([r[1] for r in rows], float)
    keep = np.linalg.norm(end - start, axis=1) > 1e-9
    n = int(keep.sum())
    return Moves(start[keep], end[keep], np.array([r[2] for r in rows], np.int8)[keep],
                 np.array([r[3] for r in rows], float)[keep], np.array([r[4] for r in rows], np.int32)[keep],
                 np.full(n, np.inf), np.zeros(n), [p.source for p in paths])


def assert_same_moves(got, want):
    """Every column the same, bit for bit (signed zeros and NaN too), and the same dtypes."""
    assert len(got) == len(want)
    for f in ("start", "end", "kind", "feed", "source", "arc_radius", "dwell"):
        a, b = getattr(got, f), getattr(want, f)
        assert a.dtype == b.dtype and a.shape == b.shape, f
        if a.dtype.kind == "f":
            assert np.array_equal(a.view(np.int64), b.view(np.int64)), f
        else:
            assert np.array_equal(a, b), f
    assert got.sources == want.sources


def random_paths(rng, n, empty=True, near=True):
    """Drill hits, slots, print strokes, isolation loops and outlines; ``empty``: some with
    repeated points (strokes of no length), some starting where the previous one ended (travels
    of no length); ``near``: some with steps just around the 1e-9 mm threshold."""
    from pcbgantry.toolpath import Path

    paths, here = [], rng.random(2) * 100
    for i in range(n):
        kind = rng.integers(0, 6)
        m = 1 if kind == 0 else 2 if kind == 1 else int(rng.integers(2, 9))
        pts = here + np.cumsum(rng.normal(size=(m, 2)) * rng.choice([1.0, 1e-3]), axis=0)
        if empty and rng.random() < 0.3:
            pts[0] = here  # starts where the tool is
        if empty and m > 2 and rng.random() < 0.3:
            pts[1] = pts[0]  # a stroke of no length
        if near and m > 2 and rng.random() < 0.2:
            pts[2] = pts[1] + rng.choice([0.5e-9, 1e-9, 1e-9 * (1 + 2e-16), 2e-9])  # about 1e-9
        if empty and rng.random() < 0.1:
            pts = np.round(pts)  # grid points, ties and -0.0 after a mirror
        op = ["drill", "drill", "print", "isolate", "outline", "print"][kind]
        closed = kind == 3 and m > 2
        if closed:
            pts = np.vstack([pts, pts[:1]])
        paths.append(Path(pts, op, f"f.gbr:{i + 1} thing", closed=closed))
        here = pts[-1]
    return paths


@pytest.mark.parametrize("seed", range(6))
def test_paths_to_moves_matches_the_row_by_row_statement(seed):
    from dataclasses import replace

    from pcbgantry.motion.segment import paths_to_moves

    rng = np.random.default_rng(seed)
    # rows of no length that vanish exactly, also ones just under 1e-9 mm, or none at all
    paths = random_paths(rng, 300, empty=seed % 3 != 2, near=seed % 3 == 0)
    m = default_machine()
    flat = replace(m, tool=replace(m.tool, pen_up_mm=0.0))  # printing at the safe height: no plunges
    odd_z = replace(m, tool=replace(m.tool, cut_depth_mm=np.inf, drill_depth_mm=np.nan))  # non-finite
    for machine in (m, flat, odd_z):
        for pl in (Placement(), Placement((3.25, -7.5), True), Placement((-0.0, 0.0), True), Placement((0.1, 0.2))):
            for start in (None, (0.0, 0.0), tuple(paths[0].coords[0])):
                with np.errstate(invalid="ignore"):
                    assert_same_moves(paths_to_moves(paths, machine, pl, start),
                                      rows_by_spec(paths, machine, pl, start))
    # one path, non-finite points (their moves have no length to numpy's norm: they are dropped)
    assert_same_moves(paths_to_moves(paths[:1], m, Placement()), rows_by_spec(paths[:1], m, Placement()))
    bad = [replace(p, coords=np.where(rng.random(p.coords.shape) < 0.2, np.nan, p.coords)) for p in paths[:40]]
    bad[3] = replace(bad[3], coords=np.full_like(bad[3].coords, np.inf))
    with np.errstate(invalid="ignore"):
        assert_same_moves(paths_to_moves(bad, m, Placement()), rows_by_spec(bad, m, Placement()))
    # integer and float32 coordinates, a list of lists
    odd = [replace(p, coords=np.round(p.coords).astype(np.int64)) for p in paths[:20]]
    odd += [replace(p, coords=p.coords.astype(np.float32)) for p in paths[20:40]]
    odd += [replace(paths[40], coords=paths[40].coords.tolist())]
    assert_same_moves(paths_to_moves(odd, m, Placement()), rows_by_spec(odd, m, Placement()))


def test_paths_to_moves_table_is_continuous_and_drops_only_empty_rows():
    from pcbgantry.motion.segment import paths_to_moves

    rng = np.random.default_rng(11)
    paths = [p for p in random_paths(rng, 500)]
    mv = paths_to_moves(paths, default_machine(), Placement())
    _assert_connected(mv)
    assert np.all(mv.length > 1e-9)
    n_rows = sum(len(p.coords) + 2 for p in paths)
    assert len(mv) < n_rows  # some rows had no length (the generator makes them)


GOLDEN = FsPath(__file__).resolve().parent / "data" / "golden"
_spec = importlib.util.spec_from_file_location("make_golden", GOLDEN / "make_golden.py")
G = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(G)  # the corpus jobs and what is recorded of them, shared with the generator
CORPUS_GOLDEN = json.loads((GOLDEN / "corpus_plans.json").read_text())


@pytest.mark.slow
@pytest.mark.parametrize("key", sorted(CORPUS_GOLDEN))
def test_moves_of_corpus_boards_match_golden(key):
    """The move table of real boards planned end to end against the recorded one
    (tests/data/golden/corpus_plans.json; a deliberate change of the moves regenerates it)."""
    name, mode = key.split("/")
    job = G.run_corpus_job(name, mode)
    want = CORPUS_GOLDEN[key]
    _assert_connected(job.moves)
    assert np.all(job.moves.length > 1e-9)
    for lj, w in zip(job.layers, want["layers"]):
        what = f"{key} {w['file']}"
        assert (lj.n_paths, lj.travel["travel_before_mm"]) == (
            w["n_paths"], pytest.approx(w["travel"]["travel_before_mm"], rel=1e-12)), \
            f"{what}: the toolpaths changed (not the moves made of them)"
        rows = slice(lj.first_move, lj.first_move + lj.n_moves)
        kinds = np.bincount(job.moves.kind[rows], minlength=len(KIND_CODES))
        assert {KIND_CODES_INV[k]: int(c) for k, c in enumerate(kinds) if c} == w["kinds"], what
        # one travel, plunge and retract per path; (a drill hit: its plunge is the drill stroke)
        assert kinds[KIND_CODES["retract"]] == lj.n_paths and kinds[KIND_CODES["travel"]] <= lj.n_paths, what
        assert (lj.first_move, lj.n_moves) == (w["first_move"], w["n_moves"]), what
        assert G.moves_digest(job.moves, rows) == w["moves_digest"], what
    assert len(job.layers) == len(want["layers"]) and len(job.moves) == want["n_moves"]
    assert G.moves_digest(job.moves) == want["moves_digest"]


def rows_outside(moves, machine):
    """The rows with a value outside the travel (by more than 1e-9 mm) or not finite."""
    if not len(moves):
        return
    lo = np.array([a.travel_mm[0] for a in machine.axes])
    hi = np.array([a.travel_mm[1] for a in machine.axes])
    pts = np.stack([moves.start, moves.end], 1)
    bad = ((pts < lo - 1e-9) | (pts > hi + 1e-9) | ~np.isfinite(pts)).any(axis=(1, 2))
    return np.flatnonzero(bad)


@pytest.mark.parametrize("n", [1, 5, 255, 256, 257, 1000, 5000])
def test_travel_check_finds_every_bad_value_wherever_it_is(n):
    """The fast bounds pass must not miss one value out of travel, in start or end, any axis,
    in the bulk or the remainder rows; NaN and inf too; values at the limit are fine."""
    m = default_machine()
    lo = np.array([a.travel_mm[0] for a in m.axes])
    hi = np.array([a.travel_mm[1] for a in m.axes])
    rng = np.random.default_rng(n)
    base = _moves(lo + rng.random((n + 1, 3)) * (hi - lo))
    check_travel(base, m)
    edge = _moves(np.where(rng.random((n + 1, 3)) < 0.5, lo, hi))
    check_travel(edge, m)  # exactly at the limits
    for trial in range(12):
        col = ["start", "end"][trial % 2]
        row, ax = int(rng.integers(0, n)), int(rng.integers(0, 3))
        val = [lo[ax] - 1e-6, hi[ax] + 1e-6, np.nan, np.inf, -np.inf, hi[ax] + 1e3][trial % 6]
        mv = _moves(lo + rng.random((n + 1, 3)) * (hi - lo))
        mv.start, mv.end = mv.start.copy(), mv.end.copy()  # (_moves shares their rows)
        getattr(mv, col)[row, ax] = val
        assert len(rows_outside(mv, m)) == 1  # (the test made one bad row)
        with pytest.raises(InputError) as e:
            check_travel(mv, m)
        assert f"move {row} " in e.value.message


@pytest.mark.parametrize("n", [1, 7, 256, 257, 513, 3000])
def test_travel_check_on_non_contiguous_columns(n):
    """Moves whose start and end are strided views (rows of a wider array): every bad value is
    still found, in the first, a middle and the last row (blocks and remainder of the bounds pass)."""
    m = default_machine()
    lo = np.array([a.travel_mm[0] for a in m.axes])
    hi = np.array([a.travel_mm[1] for a in m.axes])
    rng = np.random.default_rng(n)
    for row in sorted({0, n // 2, n - 1}):
        for col in ("start", "end"):
            ax = (row + (col == "end")) % 3
            for val in (np.nan, hi[ax] + 1e-6, lo[ax] - 1e-3):
                wide = lo + rng.random((n, 6, 3)) * (hi - lo)
                mv = Moves(wide[:, 0], wide[:, 3], np.full(n, KIND_CODES["travel"], np.int8), np.full(n, 10.0),
                           np.arange(n, dtype=np.int32), np.full(n, np.inf), np.zeros(n),
                           [f"b.gbr:{i + 1}" for i in range(n)])
                assert n == 1 or not mv.start.flags.c_contiguous
                check_travel(mv, m)
                getattr(mv, col)[row, ax] = val  # (a view: writes the wide array)
                assert len(rows_outside(mv, m)) == 1
                with pytest.raises(InputError) as e:
                    check_travel(mv, m)
                assert f"move {row} " in e.value.message


def test_concat_and_take():
    rng = np.random.default_rng(4)
    a = _moves(rng.random((50, 3)) * 10)
    b = _moves(rng.random((30, 3)) * 10)
    one = Moves.concat([Moves(), a, Moves()])  # one part: the same rows, nothing to renumber
    assert_same_moves(one, a)
    two = Moves.concat([a, b])
    assert np.array_equal(two.start, np.r_[a.start, b.start])
    assert np.array_equal(two.source, np.r_[a.source, b.source + len(a.sources)])
    assert two.sources == a.sources + b.sources
    mask = rng.random(len(a)) < 0.5
    t = a.take(mask)
    assert np.array_equal(t.start, a.start[mask]) and np.array_equal(t.kind, a.kind[mask])
    assert np.array_equal(a.take(np.flatnonzero(mask)).end, a.end[mask])
    assert np.array_equal(a.take(slice(3, 9)).feed, a.feed[3:9])
    with pytest.raises(IndexError):
        a.take(np.ones(len(a) + 1, dtype=bool))
