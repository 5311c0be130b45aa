#!/usr/bin/env python3
"""Write the bundled samples `samples/blinky/` and `samples/gcode/` (our own, public domain).

A 30 x 20 mm two-layer board: a two-pin header, a resistor and an LED with a ground pour. It is
small enough to read and uses what real boards use: X2 file attributes, circle, rectangle,
obround, polygon and macro apertures, straight and arc draws (single and multi quadrant), flashes,
a region (the pour) with a clear-polarity cut-out, an Excellon drill file with two tools and a
routed slot, and a G-code isolation program with I/J and R arcs, a canned drill cycle and a dwell.

Run `python tools/make_samples.py` to regenerate; the files are committed.
"""

from __future__ import annotations

import math
from pathlib import Path

import _checkout  # noqa: F401 - this checkout first on sys.path

OUT = Path(__file__).resolve().parents[1] / "samples" / "blinky"
GCODE = Path(__file__).resolve().parents[1] / "samples" / "gcode"


def c(v: float) -> str:
    """Gerber coordinate in format 4.6, mm."""
    return str(int(round(v * 1e6)))


def xy(x: float, y: float) -> str:
    return f"X{c(x)}Y{c(y)}"


HEADER = """G04 pcbgantry sample board 'blinky' (public domain)*
%TF.GenerationSoftware,pcbgantry,make_samples,0.1*%
%TF.SameCoordinates,Original*%
%TF.FileFunction,{function}*%
%TF.FilePolarity,Positive*%
%FSLAX46Y46*%
G04 Gerber Fmt 4.6, Leading zero omitted, Abs format (unit mm)*
%MOMM*%
%LPD*%
G01*
"""

# Pad positions (mm, board lower-left at 0, 0)
HEADER_PINS = [(4.0, 8.0), (4.0, 10.54)]
R_PADS = [(12.0, 14.0), (18.0, 14.0)]
LED_PADS = [(24.0, 8.0), (24.0, 10.54)]
VIA = (15.0, 5.0)


def top_copper() -> str:
    s = [HEADER.format(function="Copper,L1,Top")]
    s.append("%TA.AperFunction,Conductor*%\n%ADD10C,0.250000*%\n%ADD11C,0.600000*%\n%TD*%\n")
    s.append("%TA.AperFunction,ComponentPad*%\n")
    s.append("%ADD12R,1.700000X1.700000*%\n")  # square header pin 1
    s.append("%ADD13O,1.700000X1.700000*%\n")  # round-ended header pin 2 (obround)
    s.append("%ADD14R,1.200000X1.400000*%\n")  # resistor pads
    s.append("%ADD15P,1.600000X8X22.5*%\n")  # LED pads: octagon
    s.append("%TD*%\n")
    # A macro: rounded-corner-like pad made of a centre line and two circles.
    s.append("%AMPILL*\n21,1,$1,$2,0,0,0*\n1,1,$2,0-$1/2,0*\n1,1,$2,$1/2,0*%\n")
    s.append("%ADD16PILL,1.000000X0.800000*%\n")
    s.append("%ADD17C,0.800000*%\n")  # via pad

    # Pads
    s.append("D12*\n" + xy(*HEADER_PINS[0]) + "D03*\n")
    s.append("D13*\n" + xy(*HEADER_PINS[1]) + "D03*\n")
    s.append("D14*\n" + xy(*R_PADS[0]) + "D03*\n" + xy(*R_PADS[1]) + "D03*\n")
    s.append("D15*\n" + xy(*LED_PADS[0]) + "D03*\n" + xy(*LED_PADS[1]) + "D03*\n")
    s.append("D16*\n" + xy(15.0, 17.5) + "D03*\n")  # test point (macro)
    s.append("D17*\n" + xy(*VIA) + "D03*\n")

    # Signal trace: header pin 2 up to the resistor, with a 45-degree bend (thin trace).
    s.append("D10*\n")
    s.append(xy(4.0, 10.54) + "D02*\n" + xy(4.0, 12.0) + "D01*\n" + xy(6.0, 14.0) + "D01*\n")
    s.append(xy(12.0, 14.0) + "D01*\n")
    # Resistor to LED anode: a quarter arc (G75 multi quadrant; single-quadrant G74 is deprecated
    # since Gerber revision 2021.02 and tested in tests/test_gerber.py) then straight.
    s.append(xy(18.0, 14.0) + "D02*\n" + xy(21.0, 14.0) + "D01*\n")
    s.append("G75*\nG02*\n" + xy(24.0, 11.0) + "I0J-3000000D01*\nG01*\n")
    s.append(xy(24.0, 10.54) + "D01*\n")
    # Power trace (wide): header pin 1 to the via, with a multi-quadrant half circle (G75).
    s.append("D11*\n")
    s.append(xy(4.0, 8.0) + "D02*\n" + xy(4.0, 5.0) + "D01*\n" + xy(9.0, 5.0) + "D01*\n")
    s.append("G75*\nG03*\n" + xy(13.0, 5.0) + "I2000000J0D01*\nG01*\n")
    s.append(xy(15.0, 5.0) + "D01*\n")

    # Ground pour: a region along the right side, with a clear cut-out around the LED cathode pad
    # and the signal trace, then the pad's connection drawn dark again (polarity in file order).
    s.append("%TA.AperFunction,Conductor*%\n")
    s.append("G36*\n" + xy(20.0, 1.5) + "D02*\n")
    for p in [(28.5, 1.5), (28.5, 7.0), (20.0, 7.0)]:
        s.append(xy(*p) + "D01*\n")
    s.append(xy(20.0, 1.5) + "D01*\nG37*\n")
    s.append("%LPC*%\n")
    s.append("G36*\n" + xy(22.5, 3.0) + "D02*\n")
    for p in [(25.5, 3.0), (25.5, 5.5), (22.5, 5.5)]:
        s.append(xy(*p) + "D01*\n")
    s.append(xy(22.5, 3.0) + "D01*\nG37*\n")
    s.append("%LPD*%\n")
    s.append("D11*\n" + xy(24.0, 8.0) + "D02*\n" + xy(24.0, 6.5) + "D01*\n")
    s.append("%TD*%\nM02*\n")
    return "".join(s)


def bottom_copper() -> str:
    s = [HEADER.format(function="Copper,L2,Bot")]
    s.append("%ADD10C,0.400000*%\n%ADD11C,1.700000*%\n%ADD12C,0.800000*%\n")
    for p in HEADER_PINS + LED_PADS:
        s.append("D11*\n" + xy(*p) + "D03*\n")
    s.append("D12*\n" + xy(*VIA) + "D03*\n")
    # Return path: via to the LED cathode along the bottom, around the board's lower right.
    s.append("D10*\n" + xy(*VIA) + "D02*\n" + xy(20.0, 5.0) + "D01*\n" + xy(24.0, 8.0) + "D01*\n")
    # Header pin 1 to pin 2 on the bottom with a full-width trace, and a step-and-repeat
    # row of four small test pads (SR 4 x 1).
    s.append(xy(4.0, 8.0) + "D02*\n" + xy(4.0, 10.54) + "D01*\n")
    s.append("%SRX4Y1I2.5J0*%\n")
    s.append("D12*\n" + xy(8.0, 17.0) + "D03*\n")
    s.append("%SR*%\n")
    s.append("M02*\n")
    return "".join(s)


def outline() -> str:
    s = [HEADER.format(function="Profile,NP")]
    s.append("%TA.AperFunction,Profile*%\n%ADD10C,0.100000*%\n%TD*%\nD10*\n")
    # 30 x 20 mm with 2 mm radius rounded corners (quarter arcs, multi quadrant).
    r = 2.0
    w, h = 30.0, 20.0
    s.append("G75*\n")
    s.append(xy(r, 0) + "D02*\n" + xy(w - r, 0) + "D01*\n")
    s.append("G03*\n" + xy(w, r) + f"I0J{c(r)}D01*\nG01*\n")
    s.append(xy(w, h - r) + "D01*\n")
    s.append("G03*\n" + xy(w - r, h) + f"I{c(-r)}J0D01*\nG01*\n")
    s.append(xy(r, h) + "D01*\n")
    s.append("G03*\n" + xy(0, h - r) + f"I0J{c(-r)}D01*\nG01*\n")
    s.append(xy(0, r) + "D01*\n")
    s.append("G03*\n" + xy(r, 0) + f"I{c(r)}J0D01*\nG01*\n")
    s.append("M02*\n")
    return "".join(s)


def drill() -> str:
    s = ["M48\n", "; DRILL file pcbgantry sample 'blinky'\n", "; FORMAT={-:-/ absolute / metric / decimal}\n",
         "; #@! TF.FileFunction,Plated,1,2,PTH\n", "FMAT,2\n", "METRIC\n",
         "T1C0.400\n", "T2C1.000\n", "T3C1.200\n", "%\n", "G90\n", "G05\n"]
    s.append("T1\n" + f"X{VIA[0]:.3f}Y{VIA[1]:.3f}\n")
    s.append("T2\n")
    for p in HEADER_PINS + LED_PADS:
        s.append(f"X{p[0]:.3f}Y{p[1]:.3f}\n")
    s.append("T3\n")
    # A routed mounting slot (G85).
    s.append("X27.000Y15.000G85X27.000Y17.000\n")
    s.append("T0\nM30\n")
    return "".join(s)


def isolation_gcode() -> str:
    """A short hand-written milling program: what a CAM tool would emit, in work coordinates."""
    lines = [
        "( pcbgantry sample: isolation around the header pins and a drilled via, mm )",
        "G21 G90 G94 G17",
        "G91.1 ; arc centres incremental (I, J relative to the start)",
        "M3 S10000",
        "G0 Z2.000",
        "G0 X2.650 Y8.000",
        "G1 Z-0.050 F60",
        "G1 F300",
        "( a square pad isolated with a 0.1 mm tool: straight sides )",
        "X5.350",
        "Y10.000",
        "( the round-ended pin 2: a full circle by I/J )",
        "G2 X5.350 Y10.000 I-1.350 J0.540",
        "G1 X2.650",
        "Y8.000",
        "G0 Z2.000",
        "( the signal trace: a line and a quarter circle by R )",
        "G0 X18.000 Y14.500",
        "G1 Z-0.050 F60",
        "G1 X21.000 F300",
        "G2 X23.500 Y12.000 R2.500",
        "G3 X24.500 Y11.000 R-1.000 ; R < 0: the long way round",
        "G0 Z2.000",
        "G4 P0.5 ( let the spindle settle )",
        "( drill the via and the LED pins: canned cycle, bare XY lines )",
        "G98 G81 X15.000 Y5.000 Z-1.800 R1.000 F120",
        "X24.000 Y8.000",
        "Y10.540",
        "G80",
        "G0 Z5.000",
        "M5",
        "M2",
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    files = {
        "blinky-F_Cu.gbr": top_copper(),
        "blinky-B_Cu.gbr": bottom_copper(),
        "blinky-Edge_Cuts.gbr": outline(),
        "blinky-PTH.drl": drill(),
    }
    for name, text in files.items():
        (OUT / name).write_text(text)
        print(f"wrote {OUT / name} ({len(text)} bytes)")
    GCODE.mkdir(parents=True, exist_ok=True)
    (GCODE / "blinky-isolation.ngc").write_text(isolation_gcode())
    print(f"wrote {GCODE / 'blinky-isolation.ngc'}")


if __name__ == "__main__":
    main()
