"""Excellon reader: every corpus drill file against gerbonara's reader, and tiny hand-made files."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from pcbgantry.board.excellon import read_excellon
from pcbgantry.errors import InputError

DRILL_FILES = [
    "allegro/ncdrill-1-4.drl",
    "arduino-shield/arduino-shield-NPTH.drl",
    "arduino-shield/arduino-shield.drl",
    "diptrace/mainboard.drl",
    "eagle-newer/drills.xln",
    "fritzing/combined.txt",
    "geda/controller.plated-drill.cnc",
    "kicad-older/chibi_2024.drl",
    "kroneum/kroneum-NPTH.drl",
    "kroneum/kroneum-PTH.drl",
    "pcb-rnd/power-art.xln",
    "pcb2gcode-D1MiniGSR/D1MiniGSR-PTH.drl",
    "pcb2gcode-multivibrator/multivibrator.drl",
]


def _gerbonara_hits(path, text=None):
    """Hits (x, y, diameter) in mm by gerbonara's ExcellonFile, an independent reader."""
    from gerbonara import ExcellonFile
    from gerbonara.cam import FileSettings
    from gerbonara.utils import MM, Inch

    settings = None
    if "allegro" in str(path):
        # Allegro keeps its format in nc_param.txt, absent here; 2:4 inch is its default and what
        # its Gerbers in the same folder line up with (X004450 -> 0.445 in = X44500 in FSLA25)
        settings = FileSettings(unit=Inch, number_format=(2, 4), zeros="leading")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if text is None:
            ex = ExcellonFile.open(path, settings=settings)
        else:
            ex = ExcellonFile.from_string(text, settings=settings, filename=str(path))
    out = []
    for o in ex.objects:
        if type(o).__name__ == "Flash":
            c = o.converted(MM)
            out.append((c.x, c.y, o.tool.unit.convert_to(MM, o.tool.diameter)))
    return np.array(out).reshape(-1, 3)


@pytest.mark.parametrize("rel", DRILL_FILES)
def test_corpus_drill_matches_gerbonara(corpus, rel):
    path = corpus(rel)
    layer = read_excellon(path)
    assert layer.kind == "excellon" and layer.role == "drill"
    text = None
    if "multivibrator" in rel:
        # gerbonara 1.5 cannot read the X..Y..G85X..Y.. slot lines: compare the hits without them
        text = "\n".join(ln for ln in path.read_text().splitlines() if "G85" not in ln)
    ref = _gerbonara_hits(path, text)
    assert len(layer.holes) == len(ref)
    if len(ref):
        assert np.abs(layer.holes.xy - ref[:, :2]).max() < 1e-3
        assert np.abs(layer.holes.diameters - ref[:, 2]).max() < 1e-6
        assert sorted(set(np.round(layer.holes.diameters, 6))) == sorted(set(np.round(ref[:, 2], 6)))


def test_corpus_units(corpus):
    assert read_excellon(corpus("kicad-older/chibi_2024.drl")).units == "inch"
    assert read_excellon(corpus("kroneum/kroneum-PTH.drl")).units == "mm"
    assert read_excellon(corpus("allegro/ncdrill-1-4.drl")).units == "inch"


def test_corpus_allegro_tools_from_comments(corpus):
    # ';T01 Holesize 1. = 12.000000 ... MILS Quantity = 241' and the 'R02X-000300' repeats
    layer = read_excellon(corpus("allegro/ncdrill-1-4.drl"))
    d = layer.holes.diameters
    quantities = {12: 241, 30: 3, 35: 2, 45: 36, 80: 1, 125: 4}
    for mils, q in quantities.items():
        assert np.isclose(d, mils * 0.0254).sum() == q


def test_corpus_multivibrator_g85_slots(corpus):
    layer = read_excellon(corpus("pcb2gcode-multivibrator/multivibrator.drl"))
    # hand-read from the file: three G85 slots with T2 (C1.001)
    expect = [
        ((96.901, -65.701), (96.901, -67.7)),
        ((102.599, -63.701), (100.601, -63.701)),
        ((102.599, -69.7), (100.601, -69.7)),
    ]
    assert len(layer.slots) == 3
    np.testing.assert_allclose(layer.slots.segments, np.array(expect), atol=1e-9)
    np.testing.assert_allclose(layer.slots.diameters, 1.001)
    assert list(layer.slots.lines) == [37, 39, 41]


def _write(tmp_path, body: str, name="t.drl"):
    p = tmp_path / name
    p.write_text(body)
    return str(p)


# --- zero suppression and units, coordinates computed by hand ---------------------------------


@pytest.mark.parametrize(
    "header, x, y",
    [
        # LZ keeps leading zeros: digits read from the left, 3:3 -> '0125' = 012.5, '015' = 015.000
        ("METRIC,LZ", 12.5, -15.0),
        # TZ keeps trailing zeros: digits read from the right -> 0.125, 0.015
        ("METRIC,TZ", 0.125, -0.015),
        # inch 2:4: LZ '0125' = 01.25 in, '015' = 01.5 in
        ("INCH,LZ", 1.25 * 25.4, -1.5 * 25.4),
        # inch TZ: 0.0125 in, 0.0015 in
        ("INCH,TZ", 0.0125 * 25.4, -0.0015 * 25.4),
        # explicit format 2:3 with LZ: '0125' = 01.25, '015' = 01.5
        ("METRIC,LZ,00.000", 1.25, -1.5),
        # format 4:2 with TZ: 1.25, 0.15
        ("METRIC,TZ,0000.00", 1.25, -0.15),
    ],
)
def test_zero_suppression(tmp_path, header, x, y):
    p = _write(tmp_path, f"M48\n{header}\nT1C0.5\n%\nT1\nX0125Y-015\nM30\n")
    layer = read_excellon(p)
    np.testing.assert_allclose(layer.holes.xy, [[x, y]], atol=1e-12)
    scale = 25.4 if header.startswith("INCH") else 1.0
    np.testing.assert_allclose(layer.holes.diameters, [0.5 * scale])
    assert layer.units == ("inch" if header.startswith("INCH") else "mm")


def test_decimal_points_and_modal_coordinates(tmp_path):
    p = _write(tmp_path, "M48\nMETRIC,TZ\nT1C0.8\n%\nT1\nX1.5Y2.25\nY3.\nX-.5\nX+4.Y+5.\nX+4000\nM30\n")
    layer = read_excellon(p)
    np.testing.assert_allclose(layer.holes.xy, [[1.5, 2.25], [1.5, 3.0], [-0.5, 3.0], [4, 5], [4, 5]])  # X+4000 (TZ 3:3) = 4.000
    assert list(layer.holes.lines) == [6, 7, 8, 9, 10]


def test_m71_m72_and_default_formats(tmp_path):
    # no METRIC/INCH statement, M72 selects inch; bare INCH means 2:4 as gEDA/pcb-rnd write it
    p = _write(tmp_path, "M48\nINCH\nT1C0.030\n%\nT1\nX011000Y013000\nM71\nX001000\nM30\n")
    layer = read_excellon(p)
    # after M71 the file is metric with 3:3 default: X001000 = 1.000 mm
    np.testing.assert_allclose(layer.holes.xy, [[1.1 * 25.4, 1.3 * 25.4], [1.0, 1.3 * 25.4]])
    np.testing.assert_allclose(layer.holes.diameters, 0.030 * 25.4)


def test_file_format_comment(tmp_path):
    p = _write(tmp_path, "M48\n;FILE_FORMAT=2:5\nMETRIC,LZ\nT1C1.0\n%\nT1\nX0112345Y-02\nM30\n")
    layer = read_excellon(p)
    # LZ 2:5: 0112345 = 01.12345, 02 = 02.00000
    np.testing.assert_allclose(layer.holes.xy, [[1.12345, -2.0]])


def test_kicad_format_comment(tmp_path):
    p = _write(tmp_path, "M48\n;FORMAT={3:3/ absolute / metric / suppress trailing zeros}\nMETRIC,LZ\nT1C1.0\n%\nT1\nX001Y0105\nM30\n")
    layer = read_excellon(p)
    np.testing.assert_allclose(layer.holes.xy, [[1.0, 10.5]])


def test_incremental_g91_and_repeat(tmp_path):
    p = _write(tmp_path, "M48\nMETRIC\nT1C1.0\n%\nT1\nX1.0Y1.0\nG91\nX0.5\nY-0.25\nG90\nX10.Y10.\nR03X1.0Y-2.0\nM30\n")
    layer = read_excellon(p)
    np.testing.assert_allclose(
        layer.holes.xy, [[1, 1], [1.5, 1], [1.5, 0.75], [10, 10], [11, 8], [12, 6], [13, 4]]
    )


def test_inline_tool_definition_in_body(tmp_path):
    # some CAD tools define tools where they select them, after the header
    p = _write(tmp_path, "M48\nMETRIC\n%\nT01C0.6\nX1.Y1.\nT02C1.2F100S30\nX2.Y2.\nT01\nX3.Y3.\nM30\n")
    layer = read_excellon(p)
    np.testing.assert_allclose(layer.holes.diameters, [0.6, 1.2, 0.6])


def test_header_tools_not_selected(tmp_path):
    p = _write(tmp_path, "M48\nMETRIC\nT1C0.6\nT2C1.2\n%\nX1.Y1.\nM30\n")
    with pytest.raises(InputError, match="before any tool") as e:
        read_excellon(p)
    assert e.value.line == 6


def test_g85_slot_modal(tmp_path):
    p = _write(tmp_path, "M48\nMETRIC\nT3C2.0\n%\nT3\nX1.0Y2.0G85X5.0\nY7.0G85X3.0Y8.0\nM30\n")
    layer = read_excellon(p)
    np.testing.assert_allclose(layer.slots.segments, [[[1, 2], [5, 2]], [[5, 7], [3, 8]]])
    np.testing.assert_allclose(layer.slots.diameters, 2.0)
    assert len(layer.holes) == 0


def test_route_mode_lines_and_arc(tmp_path):
    body = (
        "M48\nMETRIC\nT1C1.0\n%\nT1\n"
        "G00X0.Y0.\nM15\nG01X10.Y0.\nY5.\nM16\n"  # two cuts, then lift
        "G00X20.Y0.\nG01X30.Y0.\n"  # moved with the tool up: no slot
        "G00X20.Y20.\nM15\nG03X0.Y20.I-10.J0.\nM17\nG05\nX50.Y50.\nM30\n"
    )
    layer = read_excellon(_write(tmp_path, body))
    seg = layer.slots.segments
    np.testing.assert_allclose(seg[:2], [[[0, 0], [10, 0]], [[10, 0], [10, 5]]])
    arc = seg[2:]
    # a CCW half circle of radius 10 about (10, 20), through (10, 30)
    length = np.hypot(*(arc[:, 1] - arc[:, 0]).T).sum()
    assert math.pi * 10 * (1 - 1e-4) < length <= math.pi * 10  # chords of at most 1 um sagitta
    np.testing.assert_allclose(np.hypot(arc[..., 0] - 10, arc[..., 1] - 20), 10, atol=1e-9)
    assert arc[:, :, 1].max() == pytest.approx(30.0, abs=2e-3)
    np.testing.assert_allclose(arc[0, 0], [20, 20])
    np.testing.assert_allclose(arc[-1, 1], [0, 20])
    np.testing.assert_allclose(layer.holes.xy, [[50, 50]])  # G05 back to drilling


def test_route_with_coordinates_on_next_line(tmp_path):
    body = "M48\nMETRIC\nT1C1.0\n%\nT1\nG00\nX1.Y1.\nM15\nG01\nX4.Y5.\nM16\nG05\nM30\n"
    layer = read_excellon(_write(tmp_path, body))
    np.testing.assert_allclose(layer.slots.segments, [[[1, 1], [4, 5]]])


# --- errors -----------------------------------------------------------------------------------


def test_error_garbage(tmp_path):
    p = _write(tmp_path, "M48\nMETRIC\nT1C1.0\n%\nT1\nX1.Y1.\nhello world\nM30\n")
    with pytest.raises(InputError) as e:
        read_excellon(p)
    assert e.value.line == 7 and "unknown Excellon statement" in str(e.value)
    assert str(e.value).startswith(f"{p}:7: ")


def test_error_gerber_given_as_drill(tmp_path, corpus):
    with pytest.raises(InputError) as e:
        read_excellon(corpus("kroneum/kroneum-Edge.Cuts.gbr"))
    assert e.value.line is not None


def test_error_truncated(tmp_path):
    p = _write(tmp_path, "M48\nMETRIC\nT1C1.0\n%\nT1\nX1.Y1.\nX2.Y")
    with pytest.raises(InputError) as e:
        read_excellon(p)
    assert e.value.line == 7
    p = _write(tmp_path, "M48\nMETRIC\nT1C1.0\n%\nT1\nX1.Y1.\nX2.Y2.\n")
    with pytest.raises(InputError, match="M30") as e:
        read_excellon(p)
    assert e.value.line == 7


def test_error_binary(tmp_path):
    p = tmp_path / "b.drl"
    p.write_bytes(b"M48\nMETRIC\n\x00\x01\x02")
    with pytest.raises(InputError, match="binary"):
        read_excellon(str(p))


def test_error_malformed_number_and_undefined_tool(tmp_path):
    with pytest.raises(InputError, match="malformed") as e:
        read_excellon(_write(tmp_path, "M48\nMETRIC\nT1C1.0\n%\nT1\nX1.2.3Y1\nM30\n"))
    assert e.value.line == 6
    with pytest.raises(InputError, match="T7") as e:
        read_excellon(_write(tmp_path, "M48\nMETRIC\nT1C1.0\n%\nT7\nX1.Y1.\nM30\n"))
    assert e.value.line == 5


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="cannot read"):
        read_excellon(str(tmp_path / "absent.drl"))
