"""Placement, arc segmentation by chord tolerance (GRBL), path-to-move expansion, travel checks."""

import math

import numpy as np
import pytest

from pcbgantry.errors import InputError
from pcbgantry.machine import default_machine
from pcbgantry.moves import Placement, arc_chord_counts, check_travel, compute_placement
from pcbgantry.movetable import KIND_CODES, Moves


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
    from pcbgantry.moves import paths_to_moves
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
    from pcbgantry.moves import from_home, gcode_to_moves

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


def reference_paths_to_moves(paths, machine, placement, start_xy=None):
    """paths_to_moves as it was (commit caffba0): rows per path by index arithmetic into (n, 3)
    arrays, then the rows of no length dropped with np.linalg.norm."""
    from pcbgantry.movetable import CUT, DRILL, PLUNGE, RETRACT, TRAVEL
    from pcbgantry.moves import _OP_KIND, _op_depth

    if not paths:
        return Moves()
    t = machine.tool
    safe_z = t.surface_z_mm + t.pen_up_mm
    n_pts = np.fromiter((len(p.coords) for p in paths), dtype=np.int64, count=len(paths))
    ops = [p.op for p in paths]
    is_drill = np.fromiter((o == "drill" for o in ops), dtype=bool, count=len(paths))
    work_z = np.fromiter((_op_depth(machine, o) for o in ops), dtype=float, count=len(paths))
    work_kind = np.fromiter((_OP_KIND[o] for o in ops), dtype=np.int8, count=len(paths))
    work_kind[work_kind == DRILL] = CUT
    pts = placement.apply(np.concatenate([np.asarray(p.coords, float).reshape(-1, 2) for p in paths]))
    first = np.concatenate([[0], np.cumsum(n_pts)[:-1]])
    last = first + n_pts - 1
    n_work = n_pts - 1
    rows = 3 + n_work
    row0 = np.concatenate([[0], np.cumsum(rows)[:-1]])
    total = int(rows.sum())
    start = np.empty((total, 3))
    end = np.empty((total, 3))
    kind = np.empty(total, dtype=np.int8)
    feed = np.empty(total)
    if start_xy is None:
        start_xy = (machine.axes[0].travel_mm[0], machine.axes[1].travel_mm[0])
    prev_end = np.empty((len(paths), 2))
    prev_end[0] = start_xy
    prev_end[1:] = pts[last[:-1]]
    tr = row0
    start[tr, :2], start[tr, 2] = prev_end, safe_z
    end[tr, :2], end[tr, 2] = pts[first], safe_z
    kind[tr], feed[tr] = TRAVEL, t.travel_feed_mm_s
    pl = row0 + 1
    start[pl, :2], start[pl, 2] = pts[first], safe_z
    end[pl, :2], end[pl, 2] = pts[first], work_z
    kind[pl] = np.where(is_drill, DRILL, PLUNGE)
    feed[pl] = t.plunge_feed_mm_s
    path_of_stroke = np.repeat(np.arange(len(paths)), n_work)
    k = np.arange(int(n_work.sum())) - np.repeat(np.cumsum(n_work) - n_work, n_work)
    wr = np.repeat(row0 + 2, n_work) + k
    a = np.repeat(first, n_work) + k
    start[wr, :2], start[wr, 2] = pts[a], work_z[path_of_stroke]
    end[wr, :2], end[wr, 2] = pts[a + 1], work_z[path_of_stroke]
    kind[wr], feed[wr] = work_kind[path_of_stroke], t.print_feed_mm_s
    rt = row0 + rows - 1
    start[rt, :2], start[rt, 2] = pts[last], work_z
    end[rt, :2], end[rt, 2] = pts[last], safe_z
    kind[rt], feed[rt] = RETRACT, t.travel_feed_mm_s
    source = np.repeat(np.arange(len(paths), dtype=np.int32), rows)
    keep = np.linalg.norm(end - start, axis=1) > 1e-9
    return Moves(start[keep], end[keep], kind[keep], feed[keep], source[keep], np.full(total, np.inf)[keep],
                 np.zeros(total)[keep], [p.source for p in paths])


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
def test_paths_to_moves_matches_the_old_implementation(seed):
    from dataclasses import replace

    from pcbgantry.moves import paths_to_moves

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
                                      reference_paths_to_moves(paths, machine, pl, start))
    # one path, non-finite points (their moves have no length to numpy's norm: they are dropped)
    assert_same_moves(paths_to_moves(paths[:1], m, Placement()), reference_paths_to_moves(paths[:1], m, Placement()))
    bad = [replace(p, coords=np.where(rng.random(p.coords.shape) < 0.2, np.nan, p.coords)) for p in paths[:40]]
    bad[3] = replace(bad[3], coords=np.full_like(bad[3].coords, np.inf))
    with np.errstate(invalid="ignore"):
        assert_same_moves(paths_to_moves(bad, m, Placement()), reference_paths_to_moves(bad, m, Placement()))
    # integer and float32 coordinates, a list of lists
    odd = [replace(p, coords=np.round(p.coords).astype(np.int64)) for p in paths[:20]]
    odd += [replace(p, coords=p.coords.astype(np.float32)) for p in paths[20:40]]
    odd += [replace(paths[40], coords=paths[40].coords.tolist())]
    assert_same_moves(paths_to_moves(odd, m, Placement()), reference_paths_to_moves(odd, m, Placement()))


def test_paths_to_moves_table_is_continuous_and_drops_only_empty_rows():
    from pcbgantry.moves import paths_to_moves

    rng = np.random.default_rng(11)
    paths = [p for p in random_paths(rng, 500)]
    mv = paths_to_moves(paths, default_machine(), Placement())
    _assert_connected(mv)
    assert np.all(mv.length > 1e-9)
    n_rows = sum(len(p.coords) + 2 for p in paths)
    assert len(mv) < n_rows  # some rows had no length (the generator makes them)


def corpus_plan_checked(files, mode, monkeypatch):
    """Run a plan with every paths_to_moves call checked against the old implementation."""
    import pcbgantry.job as J
    from pcbgantry.job import PlanOptions, run_plan
    from pcbgantry.machine import from_dict

    calls = []
    real = J.paths_to_moves

    def checked(paths, machine, placement, start_xy=None):
        got = real(paths, machine, placement, start_xy)
        assert_same_moves(got, reference_paths_to_moves(paths, machine, placement, start_xy))
        for pl in (Placement((1.5, -2.0), True), Placement((0.25, 0.5))):
            assert_same_moves(real(paths, machine, pl, start_xy),
                              reference_paths_to_moves(paths, machine, pl, start_xy))
        calls.append(len(paths))
        return got

    monkeypatch.setattr(J, "paths_to_moves", checked)
    m = from_dict({"axes": {"x": {"travel_mm": [0.0, 1000.0]}, "y": {"travel_mm": [0.0, 1000.0]}}},
                  base=default_machine())
    run_plan([str(f) for f in files], m, PlanOptions(mode=mode, coverage="off"))
    return calls


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["print", "isolate"])
def test_paths_to_moves_matches_the_old_implementation_on_corpus_boards(corpus, mode, monkeypatch):
    files = [corpus("arduino-shield/arduino-shield-F_Cu.gbr"), corpus("arduino-shield/arduino-shield-B_Cu.gbr"),
             corpus("arduino-shield/arduino-shield-Edge_Cuts.gbr"), corpus("arduino-shield/arduino-shield.drl"),
             corpus("kicad-older/chibi_2024-F.Cu.gbr")]
    calls = corpus_plan_checked(files, mode, monkeypatch)
    assert len(calls) >= 3 and min(calls) > 0


def reference_check_travel(moves, machine):
    """check_travel as it was: every row tested."""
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
        assert len(reference_check_travel(mv, m)) == 1
        with pytest.raises(InputError) as e:
            check_travel(mv, m)
        assert f"move {row} " in e.value.message


def test_column_bounds_against_numpy():
    from pcbgantry.moves import _column_bounds

    rng = np.random.default_rng(2)
    for n in (1, 7, 256, 257, 513, 3000):
        a = rng.normal(size=(n, 3)) * 100
        mn, mx = _column_bounds(a)
        assert np.array_equal(mn, a.min(axis=0)) and np.array_equal(mx, a.max(axis=0))
        a[rng.integers(0, n), rng.integers(0, 3)] = np.nan
        mn, mx = _column_bounds(a)
        assert np.array_equal(np.isnan(mn), np.isnan(a.min(axis=0)))
        assert np.array_equal(np.isnan(mx), np.isnan(a.max(axis=0)))
        # a non-contiguous (N, 3) view
        b = rng.normal(size=(n, 6))[:, ::2]
        mn, mx = _column_bounds(b)
        assert np.array_equal(mn, b.min(axis=0)) and np.array_equal(mx, b.max(axis=0))


def test_concat_and_take_as_before():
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
