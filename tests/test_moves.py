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
