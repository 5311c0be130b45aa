"""Benchmark `pcbgantry report` end to end on one board: time per stage (wall and CPU), peak
RSS, dynamics.csv size and write rate.

    python tools/bench_report.py [BOARD...] [-o OUTDIR] [--rate HZ]

Default board: the largest corpus board (kicad-older chibi_2024-F.Cu). The machine may be
shared: CPU time (this process, resource.getrusage) is printed beside wall time, with the load.
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
from pathlib import Path

import _checkout  # noqa: F401 - this checkout first on sys.path

CORPUS_BOARD = Path(__file__).resolve().parents[1] / "tests" / "data" / "corpus" / "kicad-older" / "chibi_2024-F.Cu.gbr"


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def main() -> None:
    from pcbgantry.pipeline.report import analyse, report_files
    from pcbgantry.pipeline.plan import PlanOptions, run_plan
    from pcbgantry.machine import default_machine
    from pcbgantry.io.outputs import write_all

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("boards", nargs="*", default=[str(CORPUS_BOARD)])
    ap.add_argument("-o", "--output", help="output directory (default: a temporary one)")
    ap.add_argument("--rate", type=float, default=None, help="sample rate (default: the report's)")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    out = args.output or tempfile.mkdtemp(prefix="bench_report_")
    rows = []

    def stage(name, fn):
        t0, c0 = time.perf_counter(), cpu_s()
        res = fn()
        rows.append((name, time.perf_counter() - t0, cpu_s() - c0))
        return res

    job = stage("read + plan", lambda: run_plan(args.boards, default_machine(), PlanOptions()))
    a = stage("sample + dynamics + knots", lambda: analyse(job, rate_hz=args.rate))
    files = report_files(a)
    for name, content in files:
        stage(f"write {name}", lambda: write_all(out, [(name, content)]))
    csv = Path(out) / "dynamics.csv"
    n = len(a.trajectory)
    print(f"{len(job.moves)} moves, cycle {job.plan.cycle_time:.1f} s, {n} samples at {a.trajectory.rate_hz:g} Hz")
    for k, v in a.timings_s.items():
        print(f"  analyse/{k:<20} {v:8.3f} s wall")
    for name, wall, cpu in rows:
        print(f"{name:<28} {wall:8.3f} s wall {cpu:8.3f} s CPU")
    total_w, total_c = sum(r[1] for r in rows), sum(r[2] for r in rows)
    print(f"{'total':<28} {total_w:8.3f} s wall {total_c:8.3f} s CPU")
    wall_csv = next(w for nm, w, _ in rows if nm == "write dynamics.csv")
    size = csv.stat().st_size
    print(f"dynamics.csv {size / 1e6:.1f} MB, {n / wall_csv / 1e6:.3f} M rows/s, {wall_csv / max(n, 1) * 1e6:.2f} us/row "
          f"({size / wall_csv / 1e6:.1f} MB/s), in {out}")
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    print(f"load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
