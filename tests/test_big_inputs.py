"""Issue 16: big inputs in bounded memory and time (small versions here, no timing: speed is
measured by tools/bench_big_inputs.py). References are independent: closed-form areas, a naive
shapely painting of the image in file order, GEOS's own buffer."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from pcbgantry.board.gerber import pygerber_backend
from pcbgantry.board import limits
from pcbgantry.board.gcode import parse_gcode
from pcbgantry.board.gerber import read_gerber
from pcbgantry.cli import main
from pcbgantry.errors import InputError
from pcbgantry.toolpath.printing import erode


def c(v: float) -> str:
    return str(int(round(v * 1e6)))


def test_2000_polarity_switches_paint_in_file_order(tmp_path):
    """1,000 dark 1 mm squares, each followed by a clear 0.5 mm square at its right edge that the
    next dark square (0.9 mm on) partly covers again: 2,000 polarity switches. The area is that of
    the image painted naively in file order with shapely (union, then difference, one by one)."""
    out = ["%FSLAX46Y46*%", "%MOMM*%", "%ADD10R,1.0X1.0*%", "%ADD11R,0.5X0.5*%"]
    img = shapely.Polygon()
    for k in range(1000):
        x, y = (k % 40) * 0.9, (k // 40) * 2.0
        out += ["%LPD*%", "D10*", f"X{c(x)}Y{c(y)}D03*", "%LPC*%", "D11*", f"X{c(x + 0.4)}Y{c(y)}D03*"]
        img = img.union(shapely.box(x - 0.5, y - 0.5, x + 0.5, y + 0.5))
        img = img.difference(shapely.box(x + 0.15, y - 0.25, x + 0.65, y + 0.25))
    p = tmp_path / "pol.gbr"
    p.write_text("\n".join(out + ["M02*"]) + "\n")
    layer = read_gerber(str(p))
    assert layer.n_flashes == 2000
    assert layer.dark.area == pytest.approx(img.area, rel=1e-9)
    assert shapely.symmetric_difference(layer.dark, img).area < 1e-9
    # closed form of a row: squares 36.1 x 1 mm; each hole but the last keeps 0.25 x 0.5 mm (the
    # next square covers the rest), the last keeps the 0.35 x 0.5 mm inside its square
    row = (39 * 0.9 + 1.0) - 39 * 0.25 * 0.5 - 0.35 * 0.5
    assert img.area == pytest.approx(25 * row, rel=1e-9)


def test_region_beyond_vertex_limit_is_refused_at_its_line(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(limits, "MAX_REGION_VERTICES", 100)
    a = np.linspace(0, 2 * np.pi, 300, endpoint=False)
    body = [f"X{c(10 * np.cos(t))}Y{c(10 * np.sin(t))}D01*" for t in a[1:]]
    p = tmp_path / "region.gbr"
    p.write_text("\n".join(["%FSLAX46Y46*%", "%MOMM*%", "%ADD10C,0.1*%", "D10*", "G36*",
                            f"X{c(10)}Y0D02*", *body, "G37*", "M02*"]) + "\n")
    with pytest.raises(InputError, match="300 vertices") as e:
        read_gerber(str(p))
    assert e.value.line == 5  # the G36
    assert main(["info", "--quiet", str(p)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"pcbgantry: error: {p}:5: region contour of 300 vertices (limit 100")


def _macro_file(tmp_path, n: int) -> str:
    """A macro of n centre-line rectangles (code 21) 0.05 x 0.1 mm, 0.1 mm apart: area n * 0.005."""
    prims = [f"21,1,0.05,0.1,{0.1 * k:.3f},0,0*" for k in range(n)]
    prims[-1] += "%"
    p = tmp_path / "macro.gbr"
    p.write_text("\n".join(["%FSLAX46Y46*%", "%MOMM*%", "%AMMANY*", *prims, "%ADD10MANY*%", "D10*",
                            "X0Y0D03*", "M02*"]) + "\n")
    return str(p)


def test_pygerber_macro_beyond_limit_is_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(pygerber_backend, "PYGERBER_MAX_MACRO_PRIMITIVES", 10)
    path = _macro_file(tmp_path, 20)
    with pytest.raises(InputError, match="20 primitives") as e:
        read_gerber(path, backend="pygerber")
    assert e.value.line == 3
    assert main(["info", "--quiet", "--gerber-backend", "pygerber", path]) == 2
    assert capsys.readouterr().err.startswith(f"pcbgantry: error: {path}:3: aperture macro MANY")
    # the default backend reads it (one union per run of dark primitives)
    assert read_gerber(path).dark.area == pytest.approx(20 * 0.005, rel=1e-9)


def test_many_macro_primitives_with_clear_ones(tmp_path):
    """Dark, dark, clear (exposure 0) ... in order: each clear square cuts what came before it."""
    prims = []
    for k in range(300):
        prims += [f"21,1,1.0,1.0,{2.0 * k:.1f},0,0*", f"21,0,0.5,0.5,{2.0 * k:.1f},0,0*"]
    prims[-1] += "%"
    p = tmp_path / "m.gbr"
    p.write_text("\n".join(["%FSLAX46Y46*%", "%MOMM*%", "%AMSQ*", *prims, "%ADD10SQ*%", "D10*",
                            "X0Y0D03*", "M02*"]) + "\n")
    assert read_gerber(str(p)).dark.area == pytest.approx(300 * 0.75, rel=1e-9)


def test_gcode_line_beyond_limit_is_refused_at_its_line():
    text = "G21\nG90\n" + "G1 X1 Y1 F100 " * (limits.MAX_LINE_CHARS // 10) + "\nM2\n"
    with pytest.raises(InputError, match="longer than") as e:
        parse_gcode(text, "long.ngc")
    assert e.value.line == 3


def test_erode_dense_square_is_closed_form():
    """A 10 mm square with 4,000 vertices on each side eroded by 1 mm is the 8 mm square."""
    t = np.linspace(0, 10, 4000, endpoint=False)
    ring = np.concatenate([np.column_stack([t, 0 * t]), np.column_stack([10 + 0 * t, t]),
                           np.column_stack([10 - t, 10 + 0 * t]), np.column_stack([0 * t, 10 - t])])
    sq = shapely.Polygon(ring)
    e = erode(sq, 1.0)
    assert e.area == pytest.approx(64.0, rel=1e-9)
    assert shapely.symmetric_difference(e, shapely.box(1, 1, 9, 9)).area < 1e-9


def test_erode_dense_ripple_matches_geos_buffer(monkeypatch):
    from pcbgantry.toolpath import printing

    monkeypatch.setattr(printing, "ERODE_BIG_VERTICES", 2000)  # the band, not GEOS's own buffer
    n = 6000
    a = 2 * np.pi * np.arange(n) / n
    r = 20 + 0.3 * (np.arange(n) % 2)
    p = shapely.Polygon(np.column_stack([r * np.cos(a), r * np.sin(a)]))
    ref = shapely.buffer(p, -0.2, quad_segs=8)
    e = erode(p, 0.2)
    assert e.is_valid
    # the same set up to the flattening of the round joins (8 segments per quarter circle)
    assert shapely.symmetric_difference(e, ref).area < 1e-3 * ref.area


def test_excellon_line_beyond_limit_is_refused_at_its_line(tmp_path):
    from pcbgantry.board.excellon import read_excellon

    p = tmp_path / "long.drl"
    p.write_text("M48\nMETRIC\nT1C0.8\n%\nT1\n" + "X1Y1" * (limits.MAX_LINE_CHARS // 3) + "\nM30\n")
    with pytest.raises(InputError, match="longer than") as e:
        read_excellon(str(p))
    assert e.value.line == 6


@pytest.mark.parametrize("kind", ["gcode", "gerber"])
def test_job_beyond_move_limit_is_refused_before_planning(tmp_path, monkeypatch, capsys, kind):
    """A job of more moves than MAX_MOVES is exit 2 naming the file and the limit, and OUTDIR
    is not made. The G-code program has 60 G1 moves (more than a limit of 50); the Gerber layer
    one long trace of 60 points."""
    from pcbgantry.motion import moves as movetable

    monkeypatch.setattr(movetable, "MAX_MOVES", 50)
    if kind == "gcode":
        p = tmp_path / "many.ngc"
        p.write_text("G21 G90\nG0 Z1\nG1 Z-0.1 F300\n" + "".join(f"G1 X{k % 2} Y{k * 0.5}\n" for k in range(60)) + "M2\n")
    else:
        p = tmp_path / "trace.gbr"
        pts = [f"X{c(k * 0.5)}Y{c(k % 2)}D01*" for k in range(1, 60)]
        p.write_text("\n".join(["%FSLAX46Y46*%", "%MOMM*%", "%ADD10C,0.25*%", "D10*", "X0Y0D02*", *pts, "M02*"]) + "\n")
    out = tmp_path / "out"
    assert main(["plan", "--quiet", str(p), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"pcbgantry: error: {p}: the job has more than 50 moves with this file, the limit")
    assert not out.exists()
    monkeypatch.setattr(movetable, "MAX_MOVES", 1000)
    assert main(["plan", "--quiet", str(p), "-o", str(out)]) == 0
