#!/usr/bin/env python3
"""Benchmark big inputs end to end (issue 16): time per MB and peak memory of `info` and `plan`.

Generates in a temp dir, for each size in ``--sizes`` (MB):
  gerber     a KiCad-like copper layer: traces of a round aperture (D02 then D01s) and round and
             rectangular pads, on a grid whose area grows with the size (constant density)
  gerber-pol the same with a clear flash (LPC) in every pad and back to LPD: two polarity
             switches per pad pair
  gcode      a G-code program of G1 X.. Y.. F.. lines (a random walk)
and for each count in ``--vertices`` a layer of one region (G36/G37) of that many vertices.
Runs ``python -m pcbgantry info FILE`` and ``plan FILE -o OUTDIR`` on each in a fresh child (with
PYTHONPATH to this checkout and a machine file of a 10 m travel, so a big synthetic board fits),
and prints file, size MB, command, wall s, s per MB, peak RSS MB (the child's own, from wait4's
rusage) and exit code.

    python tools/bench_big_inputs.py --sizes 1,10 --vertices 1e4 --kinds gerber,gcode
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import _checkout  # noqa: F401 - this checkout first on sys.path

ROOT = Path(__file__).resolve().parents[1]
KINDS = ("gerber", "gerber-pol", "gcode")

MACHINE_TOML = """\
[axes.x]
travel_mm = [0.0, 10000.0]

[axes.y]
travel_mm = [0.0, 10000.0]
"""


def _c(v: float) -> str:  # mm to FSLAX46 integer
    return str(int(round(v * 1e6)))


def gerber_cell(x0: float, y0: float, rnd, polarity: bool) -> list[str]:
    """One cell of a KiCad-like board (2.5 mm pitch): a three-segment trace between two pads."""
    dx, dy = 0.6 + 1.2 * rnd(), -0.5 + rnd()
    out = ["D10*", f"X{_c(x0)}Y{_c(y0)}D02*", f"X{_c(x0 + dx / 3)}Y{_c(y0)}D01*",
           f"X{_c(x0 + 2 * dx / 3)}Y{_c(y0 + dy)}D01*", f"X{_c(x0 + dx)}Y{_c(y0 + dy)}D01*",
           "D11*", f"X{_c(x0)}Y{_c(y0)}D03*", "D12*", f"X{_c(x0 + dx)}Y{_c(y0 + dy)}D03*"]
    if polarity:  # a clear dot in each pad (the isolation cut pad by pad some CAMs write)
        out += ["%LPC*%", "D13*", f"X{_c(x0)}Y{_c(y0)}D03*", f"X{_c(x0 + dx)}Y{_c(y0 + dy)}D03*",
                "%LPD*%"]
    return out


def write_gerber(path: Path, mb: float, polarity: bool = False, seed: int = 1) -> None:
    import random

    rng = random.Random(seed)
    head = ["%TF.GenerationSoftware,KiCad,Pcbnew,7.0*%", "%TF.FileFunction,Copper,L1,Top*%",
            "%FSLAX46Y46*%", "G04 Gerber Fmt 4.6, Leading zero omitted, Abs format*", "%MOMM*%",
            "%LPD*%", "G01*", "%ADD10C,0.250000*%", "%ADD11C,1.600000*%", "%ADD12R,1.700000X1.700000*%",
            "%ADD13C,0.400000*%"]
    per_cell = len("\n".join(gerber_cell(10.0, 10.0, rng.random, polarity))) + 1
    cells = max(1, int(mb * 1e6 / per_cell))
    cols = int(math.ceil(math.sqrt(cells)))
    pitch = 2.5
    with open(path, "w") as fh:
        fh.write("\n".join(head) + "\n")
        buf = []
        for k in range(cells):
            buf += gerber_cell(1.0 + (k % cols) * pitch, 1.0 + (k // cols) * pitch, rng.random, polarity)
            if len(buf) > 100_000:
                fh.write("\n".join(buf) + "\n")
                buf = []
        buf.append("M02*")
        fh.write("\n".join(buf) + "\n")


def write_region(path: Path, n: int) -> None:
    """One dark region of n straight edges: a circle of 40 mm radius with a ripple (not convex)."""
    head = ["%FSLAX46Y46*%", "%MOMM*%", "%LPD*%", "G01*", "%ADD10C,0.250000*%", "D10*", "G36*"]
    pts = []
    for k in range(n):
        a = 2 * math.pi * k / n
        r = 40.0 + (0.5 if k % 2 else 0.0)
        pts.append((50.0 + r * math.cos(a), 50.0 + r * math.sin(a)))
    body = [f"X{_c(pts[0][0])}Y{_c(pts[0][1])}D02*"] + [f"X{_c(x)}Y{_c(y)}D01*" for x, y in pts[1:]]
    body.append(f"X{_c(pts[0][0])}Y{_c(pts[0][1])}D01*")
    path.write_text("\n".join(head + body + ["G37*", "M02*"]) + "\n")


def write_gcode(path: Path, mb: float, seed: int = 1) -> None:
    import random

    rng = random.Random(seed)
    head = ["G21", "G90", "G0 Z2.0", "G0 X10 Y10", "G1 Z-0.1 F300"]
    with open(path, "w") as fh:
        fh.write("\n".join(head) + "\n")
        x = y = 10.0
        written = 0
        target = int(mb * 1e6)
        buf = []
        while written < target:
            x = min(190.0, max(10.0, x + rng.uniform(-1.0, 1.0)))
            y = min(190.0, max(10.0, y + rng.uniform(-1.0, 1.0)))
            s = f"G1 X{x:.4f} Y{y:.4f} F600\n"
            buf.append(s)
            written += len(s)
            if len(buf) >= 100_000:
                fh.write("".join(buf))
                buf = []
        buf.append("G0 Z2.0\nM2\n")
        fh.write("".join(buf))


def run(cmd: list[str], timeout: float) -> tuple[float, float, int]:
    """(wall s, peak RSS MB, exit code) of one fresh child; exit -9 when killed at the timeout."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = t0 + timeout
    while True:
        pid, status, ru = os.wait4(p.pid, os.WNOHANG)
        if pid:
            break
        if time.perf_counter() > deadline:
            p.kill()
            pid, status, ru = os.wait4(p.pid, 0)
            break
        time.sleep(0.05)
    wall = time.perf_counter() - t0
    err = p.stderr.read().decode(errors="replace").strip().splitlines()
    p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode not in (0,) and err:
        print(f"    ({err[-1][:150]})", file=sys.stderr)
    return wall, ru.ru_maxrss / 1024.0, p.returncode


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="1,10,50", help="file sizes in MB, comma separated (default 1,10,50)")
    ap.add_argument("--vertices", default="1e4,1e5", help="region vertex counts ('' for none)")
    ap.add_argument("--kinds", default=",".join(KINDS), help=f"of {', '.join(KINDS)} ('' for none)")
    ap.add_argument("--commands", default="info,plan", help="info, plan or both")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per run before it is killed")
    ap.add_argument("--keep", metavar="DIR", help="generate into DIR and keep the files")
    a = ap.parse_args(argv)
    sizes = [float(s) for s in a.sizes.split(",") if s]
    verts = [int(float(s)) for s in a.vertices.split(",") if s]
    kinds = [k for k in a.kinds.split(",") if k]
    commands = [c for c in a.commands.split(",") if c]
    tmp = tempfile.TemporaryDirectory() if not a.keep else None
    d = Path(a.keep or tmp.name)
    d.mkdir(parents=True, exist_ok=True)
    machine = d / "big-travel.toml"
    machine.write_text(MACHINE_TOML)
    files = []
    for kind in kinds:
        for mb in sizes:
            p = d / f"{kind}-{mb:g}MB.{'ngc' if kind == 'gcode' else 'gbr'}"
            if not p.exists():
                if kind == "gcode":
                    write_gcode(p, mb)
                else:
                    write_gerber(p, mb, polarity=kind == "gerber-pol")
            files.append(p)
    for n in verts:
        p = d / f"region-{n:.0e}v.gbr".replace("+0", "")
        if not p.exists():
            write_region(p, n)
        files.append(p)
    print(f"{'file':<22} {'MB':>7} {'command':<7} {'wall s':>8} {'s/MB':>8} {'peak MB':>8} {'exit':>5}")
    for p in files:
        mb = p.stat().st_size / 1e6
        for c in commands:
            cmd = [sys.executable, "-m", "pcbgantry", c, str(p)]
            if c == "plan":
                cmd += ["-o", str(d / f"out-{p.stem}"), "--machine", str(machine), "--quiet"]
            wall, rss, rc = run(cmd, a.timeout)
            print(f"{p.name:<22} {mb:7.2f} {c:<7} {wall:8.2f} {wall / mb:8.2f} {rss:8.0f} {rc:5d}", flush=True)
    if tmp:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
