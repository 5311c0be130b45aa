"""Parse rate and peak memory of pcbgantry.board.gcode.

    python tools/bench_gcode.py [--lines 1000000] [--tracemalloc]

Measures a real pcb2gcode program (corpus pcb2gcode-D1MiniGSR/expected-back.ngc) and a synthetic
program of --lines lines (isolation-like G1 runs, arcs, rapids, comments, a G81 block), written to a
temporary file and streamed through read_gcode. Prints lines/s and peak memory: the process's peak
RSS growth (resource), and with --tracemalloc the Python allocation peak (slower run).
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import _checkout  # noqa: F401, E402 - this checkout first on sys.path
from pcbgantry.board.gcode import parse_gcode, read_gcode

ROOT = Path(__file__).resolve().parents[1]
CORPUS = ROOT / "tests" / "data" / "corpus"


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # kB on Linux


def synthetic(path: Path, n_lines: int) -> None:
    """A program of n_lines lines shaped like CAM output: mostly short G1 moves."""
    with open(path, "w") as fh:
        fh.write("( synthetic benchmark )\nG94\nG21\nG90\nG91.1\nG01 F600.00000\nG00 Z1.00000\n")
        n = 6
        k = 0
        while n < n_lines:
            block = k % 50
            if block == 0:
                fh.write(f"G00 X{k % 977 * 0.1:.5f} Y{k % 613 * 0.1:.5f} ( rapid move to begin. )\nG01 Z-0.05000\n")
                n += 2
            elif block == 25:
                fh.write("G91\nG02 X-1.0 Y0.0 I-0.5 J0.0\nG03 X1.0 Y0.0 R0.5\nG90\n")
                n += 4
            elif block == 49:
                fh.write("G81 R1.0 Z-1.5 F300 X5.0 Y5.0\nX6.0 Y5.0\nG80\nG00 Z1.00000\n")
                n += 4
            else:
                a = k * 0.01
                fh.write(f"G01 X{10 * math.cos(a):.5f} Y{10 * math.sin(a):.5f}\n")
                n += 1
            k += 1


def run(label: str, fn, n_lines: int, use_tracemalloc: bool) -> None:
    base = rss_mb()
    if use_tracemalloc:
        tracemalloc.start()
    t, c = time.perf_counter(), time.process_time()
    prog = fn()
    dt, dc = time.perf_counter() - t, time.process_time() - c
    extra = ""
    if use_tracemalloc:
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        extra = f", tracemalloc peak {peak / 2**20:.1f} MB"
    print(
        f"{label}: {n_lines} lines, {len(prog)} rows in {dt:.3f} s wall = {n_lines / dt:,.0f} lines/s "
        f"({n_lines / dc:,.0f} lines/s of CPU time: the machine is shared); "
        f"peak RSS growth {rss_mb() - base:.1f} MB{extra}"
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lines", type=int, default=1_000_000)
    ap.add_argument("--tracemalloc", action="store_true", help="also trace Python allocations (slower)")
    args = ap.parse_args(argv)

    real = CORPUS / "pcb2gcode-D1MiniGSR" / "expected-back.ngc"
    if real.exists():
        text = real.read_text()
        n = len(text.splitlines())
        parse_gcode(text)  # warm up
        run(f"corpus {real.name}", lambda: parse_gcode(text, str(real)), n, args.tracemalloc)
    else:
        print(f"corpus file {real} absent, skipped", file=sys.stderr)

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "synthetic.ngc"
        synthetic(p, args.lines)
        n = sum(1 for _ in open(p))
        print(f"synthetic file: {p.stat().st_size / 2**20:.1f} MB")
        run("synthetic (read_gcode, streamed)", lambda: read_gcode(str(p)), n, args.tracemalloc)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
