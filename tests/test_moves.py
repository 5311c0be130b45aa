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
