"""G-code parser: hand-computed programs, the corpus against an independent walker, properties."""

from __future__ import annotations

import math
import re
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pcbgantry.board import gcode
from pcbgantry.board.gcode import ARC_CCW, ARC_CW, DWELL, LINE, RAPID, read_gcode
from pcbgantry.errors import InputError

PI = math.pi


def parse_gcode(text, path="<gcode>"):
    """Most tests here parse from a known start, the work origin (as a program that gave
    G0 X0 Y0 Z0 first); the start where the tool is (unknown axes) has its own tests below."""
    return gcode.parse_gcode(text, path, start=(0.0, 0.0, 0.0))


def rows(prog):
    return [(int(k), tuple(np.round(e, 9))) for k, e in zip(prog.kind, prog.end)]


# --- straight moves, words, comments ----------------------------------------------------------


def test_lines_lengths_bounds_feed():
    p = parse_gcode("G21 G90\nG1 F600 X10 Y0\nX10 Y10\nG0 Z5\nX0 Y0\n")
    assert p.units == "mm"
    assert list(p.kind) == [LINE, LINE, RAPID, RAPID]
    np.testing.assert_allclose(p.lengths(), [10, 10, 5, math.sqrt(200)])
    np.testing.assert_allclose(p.start[0], [0, 0, 0])
    np.testing.assert_array_equal(p.start[1:], p.end[:-1])
    np.testing.assert_allclose(p.feed[:2], 10.0)  # 600 mm/min
    assert np.isnan(p.feed[2:]).all()
    assert list(p.line) == [2, 3, 4, 5]
    assert p.bounds_mm == (0, 0, 0, 10, 10, 5)
    assert p.feed_bounds_mm == (0, 0, 0, 10, 10, 0)
    assert p.n_lines == 5


def test_words_without_spaces_and_several_g_per_line():
    p = parse_gcode("G90G21G01X1.0Y2F60\nG91G1X1Y-1\n")
    np.testing.assert_allclose(p.end, [[1, 2, 0], [2, 1, 0]])
    np.testing.assert_allclose(p.feed, 1.0)


def test_comments_line_numbers_checksums_percent_case():
    text = "%\n(header comment)\nN10 G21 G1 X1 F60 (inline) ; rest\nn20 g1 x2 y0.5*57\nN30 G1 (a)X3(b) Y1 ;c\n%\nG1 X100\n"
    p = parse_gcode(text)
    np.testing.assert_allclose(p.end[:, :2], [[1, 0], [2, 0.5], [3, 1]])
    assert list(p.line) == [3, 4, 5]


def test_inch_units():
    p = parse_gcode("G20 G90\nG1 F10 X1 Y2 Z-0.5\n")
    assert p.units == "inch"
    np.testing.assert_allclose(p.end, [[25.4, 50.8, -12.7]])
    np.testing.assert_allclose(p.feed, [10 * 25.4 / 60])


def test_units_unset_is_mm_with_warning():
    p = parse_gcode("G1 F60 X1\n")
    assert p.units == "mm" and any("mm assumed" in w for w in p.warnings)


def test_incremental_g91():
    p = parse_gcode("G21 G91\nG1 F60 X1 Y1\nX1\nY-2 Z-1\nG90 X0 Y0 Z0\n")
    np.testing.assert_allclose(p.end, [[1, 1, 0], [2, 1, 0], [2, -1, -1], [0, 0, 0]])
    np.testing.assert_allclose(p.lengths(), [math.sqrt(2), 1, math.sqrt(5), math.sqrt(6)])


def test_dwell():
    p = parse_gcode("G21\nG0 X1\nG4 P1.5\nG04 P0\n")
    assert list(p.kind) == [RAPID, DWELL, DWELL]
    np.testing.assert_allclose(p.dwell, [0, 1.5, 0])
    np.testing.assert_array_equal(p.start[1], p.end[1])
    assert p.lengths()[1] == 0


def test_g92_offsets():
    p = parse_gcode("G21\nG0 X10 Y10\nG92 X0 Y0\nG1 F60 X5\nG92.2\nG1 X5\nG92.3\nG1 Y1\nG92.1\nG1 X0\n")
    # after G92 the point (10,10) is called (0,0): X5 is 15 in the start frame; G92.2 suspends,
    # G92.3 brings the offset back, G92.1 clears it
    np.testing.assert_allclose(p.end[:, :2], [[10, 10], [15, 10], [5, 10], [5, 11], [0, 11]])


# --- arcs -------------------------------------------------------------------------------------


def test_arc_ij_quarter_ccw_and_cw():
    p = parse_gcode("G21 G17 G90 F60\nG0 X10 Y0\nG3 X0 Y10 I-10 J0\nG0 X10 Y0\nG2 X0 Y-10 I-10\n")
    assert list(p.kind) == [RAPID, ARC_CCW, RAPID, ARC_CW]
    np.testing.assert_allclose(p.centre[1], [0, 0])
    L = p.lengths()
    assert L[1] == pytest.approx(PI / 2 * 10, abs=1e-12)  # quarter circle
    assert L[3] == pytest.approx(PI / 2 * 10, abs=1e-12)  # CW from 0 to -90 deg
    np.testing.assert_allclose(p.sweep()[[1, 3]], [PI / 2, -PI / 2])
    p = parse_gcode("G21 F60\nG0 X10 Y0\nG2 X0 Y10 I-10 J0\n")  # CW the long way round
    assert p.lengths()[1] == pytest.approx(3 * PI / 2 * 10, abs=1e-12)


def test_arc_bulge_in_bounds():
    # half circle over the top: y reaches 10 though both ends are on y = 0
    p = parse_gcode("G21 F60\nG0 X10 Y0\nG3 X-10 Y0 I-10 J0\n")
    b = p.feed_bounds_mm
    np.testing.assert_allclose(b, [-10, 0, 0, 10, 10, 0], atol=1e-12)


def test_full_circle_ij_and_helix():
    p = parse_gcode("G21 F60\nG0 X10 Y0\nG2 X10 Y0 I-10 J0\nG3 X10 Y0 Z-2 I-10\n")
    L = p.lengths()
    assert L[1] == pytest.approx(20 * PI, abs=1e-12)
    assert L[2] == pytest.approx(math.hypot(20 * PI, 2), abs=1e-12)
    np.testing.assert_allclose(p.feed_bounds_mm, [-10, -10, -2, 10, 10, 0], atol=1e-12)


def test_arc_r_form_short_and_long():
    # CW from (0,0) to (10,10) with R10: centre (10,0) for the short quarter, (0,10) for the long
    p = parse_gcode("G21 F60\nG2 X10 Y10 R10\nG0 X0 Y0\nG2 X10 Y10 R-10\nG0 X0 Y0\nG3 X10 Y10 R10\n")
    np.testing.assert_allclose(p.centre[0], [10, 0], atol=1e-12)
    np.testing.assert_allclose(p.centre[2], [0, 10], atol=1e-12)
    np.testing.assert_allclose(p.centre[4], [0, 10], atol=1e-12)  # CCW short: the other side
    L = p.lengths()
    assert L[0] == pytest.approx(5 * PI, abs=1e-12)
    assert L[2] == pytest.approx(15 * PI, abs=1e-12)
    assert L[4] == pytest.approx(5 * PI, abs=1e-12)


def test_arc_centre_absolute_g90_1_and_inch():
    p = parse_gcode("G20 F6\nG0 X1 Y0\nG90.1\nG3 X-1 Y0 I0 J0\nG91.1\nG3 X1 Y0 I1 J0\n")
    np.testing.assert_allclose(p.centre[1], [0, 0])
    np.testing.assert_allclose(p.centre[2], [0, 0])
    np.testing.assert_allclose(p.lengths()[1:], [PI * 25.4, PI * 25.4])


def test_arc_incremental_g91():
    p = parse_gcode("G21 G91 F60\nG1 X5\nG3 X-5 Y5 I-5\n")
    np.testing.assert_allclose(p.end[1], [0, 5, 0], atol=1e-12)
    np.testing.assert_allclose(p.centre[1], [0, 0])
    assert p.lengths()[1] == pytest.approx(2.5 * PI)


def test_arc_huge_radius():
    p = parse_gcode("G21 F60\nG2 X1 Y0 R1000000000\n")
    assert p.lengths()[0] == pytest.approx(1.0, rel=1e-9)
    assert p.feed_bounds_mm[3] == pytest.approx(1.0)


# --- canned cycles ----------------------------------------------------------------------------


def test_g81_g98_bare_xy():
    p = parse_gcode("G21 G90\nG0 Z10\nG98 G81 R2 Z-1 F120 X1 Y1\nX2 Y1\nG80\nG0 X0\n")
    assert rows(p) == [
        (RAPID, (0, 0, 10)),
        (RAPID, (1, 1, 10)),
        (RAPID, (1, 1, 2)),
        (LINE, (1, 1, -1)),
        (RAPID, (1, 1, 10)),  # G98: back to the initial Z
        (RAPID, (2, 1, 10)),
        (RAPID, (2, 1, 2)),
        (LINE, (2, 1, -1)),
        (RAPID, (2, 1, 10)),
        (RAPID, (0, 1, 10)),
    ]
    assert list(np.nonzero(p.drill)[0]) == [3, 7]
    np.testing.assert_allclose(p.feed[p.drill], 2.0)
    assert list(p.line) == [2, 3, 3, 3, 3, 4, 4, 4, 4, 6]


def test_g81_g99_retract_to_r():
    p = parse_gcode("G21 G90\nG0 Z10\nG99 G81 R2 Z-1 F120 X1 Y1\nX2 Y1\n")
    assert rows(p)[1:] == [
        (RAPID, (1, 1, 10)),
        (RAPID, (1, 1, 2)),
        (LINE, (1, 1, -1)),
        (RAPID, (1, 1, 2)),  # G99: to the R plane
        (RAPID, (2, 1, 2)),
        (LINE, (2, 1, -1)),
        (RAPID, (2, 1, 2)),
    ]


def test_g82_dwell_and_g83_peck():
    p = parse_gcode("G21\nG0 Z5\nG82 R2 Z-1 P0.5 F60 X1 Y1\nG80\nG83 R2 Z-4 Q2 F60 X3 Y3\n")
    d = p.dwell[p.kind == DWELL]
    np.testing.assert_allclose(d, [0.5])
    strokes = p.lengths()[p.drill]
    # G82: 2 -> -1; G83 pecks 2 -> 0, then from 0.254 above the last bottom: 0.254 -> -2, -1.746 -> -4
    np.testing.assert_allclose(strokes, [3, 2, 2.254, 2.254])


def test_g81_incremental_and_l_repeats():
    p = parse_gcode("G21 G90\nG0 X0 Y0 Z5\nG91 G99 G81 R-3 Z-2 X10 L3 F60\n")
    # G91: R 3 below the start (Z2), bottom 2 below R (Z0); holes step 10 in X
    holes = p.end[p.drill]
    np.testing.assert_allclose(holes, [[10, 0, 0], [20, 0, 0], [30, 0, 0]])
    # a bare incremental line after G99 left Z at R: R still counts from the Z the run began at
    p = parse_gcode("G21 G90\nG0 X0 Y0 Z5\nG91 G99 G81 R-3 Z-2 X10 F60\nX10\n")
    np.testing.assert_allclose(p.end[p.drill], [[10, 0, 0], [20, 0, 0]])


# --- errors -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text, line, match",
    [
        ("G21\nG41 D1\n", 2, "unsupported: cutter compensation G41"),
        ("G21\nG1 F60 X1\nG123 X2\n", 3, "unknown G word G123"),
        ("G21\nM99\n", 2, "unknown M word M99"),
        ("G21\nG1 F60 E5 X1\n", 2, r"unsupported word E5"),
        ("G21\nG18\n", 2, "only the XY plane"),
        ("G21\nG1 F60 X1.2.3\n", 2, "malformed word"),
        ("G21\nG1 F60 Xnan\n", 2, "malformed word"),
        ("G21\nG1 F60 X1e12\n", 2, "unsupported word E12"),
        ("G21\nG1 X1\n", 2, "no feed rate"),
        ("G21 F0\nG1 X1\n", 2, "feed rate is zero"),
        ("G21\nG93\n", 2, "inverse time"),
        ("G21 F60\nG0 X0 Y0\nG2 X10 Y0 I4 J0\n", 3, "differs from radius to start"),
        ("G21 F60\nG2 X0 Y0 R5\n", 2, "full circle needs I/J"),
        ("G21 F60\nG2 X10 Y0 R4\n", 2, "smaller than half the chord"),
        ("G21\nG53 G0 Z0\n", 2, "G53"),
        ("G21\nG28\n", 2, "G28"),
        ("G21\nG0 X1 X2\n", 2, "twice"),
        ("G21\nG0 G1 X1\n", 2, "two motion words"),
        ("G21\n(unclosed\n", 2, "parenthesis"),
        ("G21\n#1=5\n", 2, "parameters"),
        ("G21\nG80 X1\n", 2, "G80"),
        ("G21 F60\nG83 R2 Z-1000000 Q0.000001 X1\n", 2, "more than"),
        ("G21 F60\nG81 R2 Z-1 X1 L1000000000000\n", 2, "more than"),
    ],
)
def test_errors_with_line(text, line, match):
    with pytest.raises(InputError, match=match) as e:
        parse_gcode(text, path="prog.ngc")
    assert e.value.line == line
    assert str(e.value).startswith(f"prog.ngc:{line}: ")


def test_radius_within_tolerance_accepted():
    # end radius 10.004 vs start 10: under 0.005 mm, accepted as LinuxCNC does
    p = parse_gcode("G21 F60\nG0 X10 Y0\nG3 X-10.004 Y0 I-10 J0\n")
    assert p.kind[1] == ARC_CCW


def test_tool_change_and_pause_warn():
    p = parse_gcode("G21\nT1 M6\nM0\nM3 S1000\nG0 X1\nM5\nM2\nG0 X5\n")
    assert any("M6" in w for w in p.warnings)
    assert any("M0" in w for w in p.warnings)
    assert any("after program end" in w for w in p.warnings)
    np.testing.assert_allclose(p.end, [[1, 0, 0]])  # nothing after M2


def test_huge_number_no_blowup():
    # a coordinate beyond any board (limits.MAX_COORD_MM, 100 m) is refused at its line, not carried
    p = parse_gcode("G21 F60\nG1 X100000\n")
    assert p.lengths()[0] == pytest.approx(1e5)
    with pytest.raises(InputError, match="X 1e\\+12 mm is beyond any board") as e:
        parse_gcode("G21 F60\nG1 X1000000000000\n", path="a.nc")
    assert (e.value.path, e.value.line) == ("a.nc", 2)


def test_read_gcode_file(tmp_path):
    f = tmp_path / "a.nc"
    f.write_text("G21\nG0 X1\n")
    assert len(read_gcode(str(f))) == 1
    with pytest.raises(InputError, match="cannot read"):
        read_gcode(str(tmp_path / "missing.nc"))


# --- corpus -----------------------------------------------------------------------------------

PROGRAMS = [
    "kroneum/isolation.nc",
    "kroneum/holes.nc",
    "kroneum/cutout.nc",
    "arduino-shield/arduino-shield_back.ngc",
    "arduino-shield/arduino-shield_front.ngc",
    "arduino-shield/arduino-shield_drill.ngc",
    "arduino-shield/arduino-shield_outline.ngc",
    "pcb2gcode-D1MiniGSR/expected-back.ngc",
    "pcb2gcode-D1MiniGSR/expected-front.ngc",
    "pcb2gcode-D1MiniGSR/expected-drill.ngc",
    "pcb2gcode-D1MiniGSR/expected-outline.ngc",
    "pcb2gcode-multivibrator/expected-back.ngc",
    "pcb2gcode-multivibrator/expected-milldrill.ngc",
    "pcb2gcode-multivibrator/expected-outline.ngc",
]


def _walk_feed_length(text: str) -> tuple[float, str]:
    """Total G1/G2/G3 length by a separate, simple route: whitespace-split words, arcs flattened.

    Knows only what these CAM files use outside canned cycles (absolute, G91.1 arcs, G20/G21);
    lines inside G81 cycles are skipped, their strokes are checked separately. An axis is
    unknown until the file gives it; a move from an unknown coordinate is not counted.
    """
    scale, mode, in_cycle = 1.0, None, False
    x = y = z = math.nan
    total = 0.0
    for raw in text.splitlines():
        raw = re.sub(r"\(.*?\)", " ", raw).split(";")[0]
        words = {}
        for tok in re.findall(r"[A-Za-z][-+]?[0-9.]+", raw):
            letter, val = tok[0].upper(), tok[1:]
            if letter in "GM":
                code = float(val)
                if letter == "G":
                    if code == 20:
                        scale = 25.4
                    elif code == 21:
                        scale = 1.0
                    elif code in (0, 1, 2, 3):
                        mode, in_cycle = int(code), False
                    elif code == 81:
                        in_cycle = True
                    elif code == 80:
                        in_cycle, mode = False, None
            else:
                words[letter] = float(val) * scale
        if in_cycle or not any(k in words for k in "XYZ"):
            continue
        nx, ny, nz = words.get("X", x), words.get("Y", y), words.get("Z", z)
        if mode == 1:
            d = [b - a for a, b in zip((x, y, z), (nx, ny, nz)) if not (math.isnan(a) and math.isnan(b))]
            if not any(math.isnan(v) for v in d):
                total += math.hypot(*d)
        elif mode in (2, 3):
            cx, cy = x + words.get("I", 0.0), y + words.get("J", 0.0)
            a0 = math.atan2(y - cy, x - cx)
            a1 = math.atan2(ny - cy, nx - cx)
            if mode == 3:
                sweep = (a1 - a0) % (2 * PI) or 2 * PI
            else:
                sweep = -((a0 - a1) % (2 * PI) or 2 * PI)
            # radius goes linearly from start to end radius (a spiral, as LinuxCNC runs a slightly
            # inconsistent arc; pcb2gcode's rounding leaves 1e-5 in)
            t = np.linspace(0, 1, 20001)
            r = math.hypot(x - cx, y - cy) * (1 - t) + math.hypot(nx - cx, ny - cy) * t
            pts = np.column_stack([cx + r * np.cos(a0 + sweep * t), cy + r * np.sin(a0 + sweep * t), z + (nz - z) * t])
            total += float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
        x, y, z = nx, ny, nz
    return total, ("inch" if scale != 1.0 else "mm")


@pytest.mark.parametrize("rel", PROGRAMS)
def test_corpus_program_parses_and_feed_length(corpus, rel):
    path = corpus(rel)
    prog = read_gcode(str(path))
    assert len(prog.kind) == len(prog.line) == len(prog.start)
    assert prog.n_lines == len(path.read_text().splitlines())
    ref, ref_units = _walk_feed_length(path.read_text())
    assert prog.units == ref_units
    feed = (prog.kind == LINE) | (prog.kind == ARC_CW) | (prog.kind == ARC_CCW)
    # a move's length is unknown exactly when it goes from where the tool is to a given coordinate
    L = prog.lengths()
    from_tool = (np.isnan(prog.start) & ~np.isnan(prog.end)).any(axis=1)
    assert np.array_equal(np.isnan(L), from_tool & (prog.kind != DWELL))
    mine = float(np.nansum(L[feed & ~prog.drill]))
    assert mine == pytest.approx(ref, rel=1e-6, abs=1e-9)
    assert np.all(prog.feed[feed] > 0)
    # each axis is unknown (where the tool is) only until the program first gives it
    for k in range(3 if len(prog) else 0):
        given = np.isfinite(prog.end[:, k])
        assert given.any() and given[np.argmax(given):].all()


def test_corpus_multivibrator_is_inch(corpus):
    prog = read_gcode(str(corpus("pcb2gcode-multivibrator/expected-back.ngc")))
    assert prog.units == "inch"
    # the mill feed in the file: F360 in/min (millproject: mill-feed=360 in/min)
    assert np.nanmax(prog.feed) == pytest.approx(360 * 25.4 / 60)


@pytest.mark.parametrize(
    "ngc, drl, depth",
    [
        # R and Z of the G81 line in the file; hole counts from the Excellon the program came from
        ("arduino-shield/arduino-shield_drill.ngc", "arduino-shield/arduino-shield.drl", 0.5 + 2.0),
        ("pcb2gcode-D1MiniGSR/expected-drill.ngc", "pcb2gcode-D1MiniGSR/D1MiniGSR-PTH.drl", 5.0 + 2.5),
    ],
)
def test_corpus_g81_strokes_match_excellon(corpus, ngc, drl, depth):
    from pcbgantry.board.excellon import read_excellon

    prog = read_gcode(str(corpus(ngc)))
    n_holes = len(read_excellon(str(corpus(drl))).holes)
    assert prog.drill.sum() == n_holes
    np.testing.assert_allclose(prog.lengths()[prog.drill], depth, atol=1e-9)


def _edge_bbox_mm(path):
    from gerbonara import GerberFile
    from gerbonara.utils import MM

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        (x0, y0), (x1, y1) = GerberFile.open(path).bounding_box(MM)
    return x0, y0, x1, y1


@pytest.mark.parametrize(
    "ngc, edge, cutter, mirror",
    [
        # FlatCAM cutout with the 1.5 mm tool named in its header
        ("kroneum/cutout.nc", "kroneum/kroneum-Edge.Cuts.gbr", 1.5, False),
        # pcb2gcode cuts the outline from the back: X mirrored; cutter-diameter=1.5mm in millproject
        ("pcb2gcode-multivibrator/expected-outline.ngc", "pcb2gcode-multivibrator/multivibrator-Edge.Cuts.gbr", 1.5, True),
    ],
)
def test_corpus_outline_matches_board_size(corpus, ngc, edge, cutter, mirror):
    prog = read_gcode(str(corpus(ngc)))
    x0, y0, _, x1, y1, _ = prog.feed_bounds_mm
    if mirror:
        x0, x1 = -x1, -x0
    bx0, by0, bx1, by1 = _edge_bbox_mm(corpus(edge))
    r = cutter / 2
    # the cutter centre runs one radius outside the edge (to within the 0.15 mm edge line width)
    np.testing.assert_allclose([x0, y0, x1, y1], [bx0 - r, by0 - r, bx1 + r, by1 + r], atol=0.08)


def test_corpus_flatcam_ranges(corpus):
    # FlatCAM writes the X/Y range of its cuts in the header
    for rel in ("kroneum/isolation.nc", "kroneum/cutout.nc"):
        path = corpus(rel)
        text = path.read_text()
        xr = [float(v) for v in re.search(r"\(X range:\s*(\S+)\s*\.\.\.\s*(\S+)", text).groups()]
        yr = [float(v) for v in re.search(r"\(Y range:\s*(\S+)\s*\.\.\.\s*(\S+)", text).groups()]
        b = read_gcode(str(path)).feed_bounds_mm
        np.testing.assert_allclose([b[0], b[3], b[1], b[4]], xr + yr, atol=1e-3)


# --- property: random programs with lengths known by construction ------------------------------


@st.composite
def programs(draw):
    inch = draw(st.booleans())
    s = 25.4 if inch else 1.0
    out = ["G20" if inch else "G21", "G17 G90 G91.1", f"F{draw(st.integers(1, 5000))}"]
    pos = np.zeros(3)  # mm, by construction
    absolute, arc_abs = True, False
    expect = []  # (kind, length mm)
    fl = st.floats(-50, 50, allow_nan=False, allow_infinity=False)

    def fmt(v):
        return format(float(v), ".15f")  # G-code has no exponents

    for _ in range(draw(st.integers(1, 12))):
        if draw(st.integers(0, 3)) == 0:
            absolute = not absolute
            out.append("G90" if absolute else "G91")
        if draw(st.integers(0, 4)) == 0:
            arc_abs = not arc_abs
            out.append("G90.1" if arc_abs else "G91.1")
        what = draw(st.sampled_from(["line", "rapid", "arc_ij", "arc_r", "circle"]))
        dz = draw(st.sampled_from([0.0, draw(fl) / 10]))
        if what in ("line", "rapid"):
            target = np.array([draw(fl), draw(fl), pos[2] + dz])
            length = float(np.linalg.norm(target - pos))
            kind = LINE if what == "line" else RAPID
            words = "G1" if kind == LINE else "G0"
        else:
            r = draw(st.floats(0.1, 100))
            a0 = draw(st.floats(-PI, PI))
            if what == "circle":
                sweep = draw(st.sampled_from([2 * PI, -2 * PI]))
            elif what == "arc_r":
                # keep away from the half circle, where R form is ill-conditioned
                mag = draw(st.one_of(st.floats(0.05, PI - 0.1), st.floats(PI + 0.1, 2 * PI - 0.05)))
                sweep = mag * draw(st.sampled_from([1, -1]))
            else:
                sweep = draw(st.floats(0.05, 2 * PI - 0.05)) * draw(st.sampled_from([1, -1]))
            centre = pos[:2] - r * np.array([math.cos(a0), math.sin(a0)])
            if what == "circle":
                end_xy = pos[:2].copy()
            else:
                end_xy = centre + r * np.array([math.cos(a0 + sweep), math.sin(a0 + sweep)])
            target = np.array([end_xy[0], end_xy[1], pos[2] + dz])
            length = math.hypot(r * abs(sweep), dz)
            kind = ARC_CCW if sweep > 0 else ARC_CW
            words = "G3" if sweep > 0 else "G2"
            if what == "arc_r":
                words += f" R{fmt((r if abs(sweep) <= PI else -r) / s)}"
            else:
                ij = centre if arc_abs else centre - pos[:2]
                words += f" I{fmt(ij[0] / s)} J{fmt(ij[1] / s)}"
        if what == "circle" and not absolute:
            words += f" X0 Y0 Z{fmt(dz / s)}"
        elif absolute:
            words += "".join(f" {a}{fmt(v / s)}" for a, v in zip("XYZ", target))
        else:
            words += "".join(f" {a}{fmt((v - p) / s)}" for a, v, p in zip("XYZ", target, pos))
        out.append(words)
        expect.append((kind, length))
        pos = target
    return "\n".join(out) + "\n", expect, ("inch" if inch else "mm")


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(programs())
def test_property_random_programs(case):
    text, expect, units = case
    p = parse_gcode(text)
    assert p.units == units
    assert [int(k) for k in p.kind] == [k for k, _ in expect]
    np.testing.assert_allclose(p.lengths(), [length for _, length in expect], rtol=0, atol=1e-9)
