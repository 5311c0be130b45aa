#!/usr/bin/env python3
"""Time path ordering and the move table on the very paths ``pcbgantry plan`` hands them.

    python tools/bench_moves.py [FILE...] [--traces 20000] [--reps 5]

Without files: the corpus layer chibi_2024-F.Cu and the synthetic board of ``--traces`` traces
(tools/bench_plan.py's ``synthetic_gerber``). Each case is planned once (print mode, coverage
off, a machine of 1000 mm travel as bench_plan.py uses) with the calls to ``order_paths`` and
``paths_to_moves`` recorded; then, ``--reps`` times, the recorded calls are repeated and timed:
``order`` (order_paths as the plan calls it, with its 2-opt round budget) and ``moves``
(paths_to_moves + Moves.concat + from_home + check_travel, as build_moves runs them). Prints
the medians of CPU and wall seconds per stage (CPU is the fairer figure on a shared machine),
with the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import _checkout  # noqa: F401 - this checkout first on sys.path

ROOT = Path(__file__).resolve().parents[1]
CORPUS = ROOT / "tests" / "data" / "corpus"


def recorded_calls(files: list[str]):
    """(machine, order_paths calls, paths_to_moves calls) of one plan of ``files``."""
    import pcbgantry.pipeline.plan as J
    import pcbgantry.toolpath as tp
    from pcbgantry.pipeline.plan import PlanOptions, run_plan
    from pcbgantry.machine import default_machine, from_dict

    m = from_dict({"axes": {"x": {"travel_mm": [0.0, 1000.0]}, "y": {"travel_mm": [0.0, 1000.0]}}},
                  base=default_machine())
    orders, moves = [], []
    real_o, real_m = tp.order_paths, J.paths_to_moves

    def spy_o(paths, start_xy=(0.0, 0.0), **kw):
        orders.append((paths, start_xy, kw))
        return real_o(paths, start_xy=start_xy, **kw)

    def spy_m(paths, machine, placement, start_xy=None):
        moves.append((paths, machine, placement, start_xy))
        return real_m(paths, machine, placement, start_xy=start_xy)

    tp.order_paths, J.paths_to_moves = spy_o, spy_m  # build_moves looks both up when it runs
    try:
        run_plan(files, m, PlanOptions(coverage="off"))
    finally:
        tp.order_paths, J.paths_to_moves = real_o, real_m
    return m, orders, moves


def bench(files: list[str], reps: int) -> dict:
    from pcbgantry.motion.moves import Moves
    from pcbgantry.motion.segment import check_travel, from_home, paths_to_moves
    from pcbgantry.toolpath import order_paths

    machine, orders, moves = recorded_calls(files)
    runs = {"order": [], "moves": []}
    for _ in range(reps):
        w, c = time.perf_counter(), time.process_time()
        for paths, start, kw in orders:
            _, st = order_paths(paths, start_xy=start, **kw)
        runs["order"].append((time.process_time() - c, time.perf_counter() - w))
        w, c = time.perf_counter(), time.process_time()
        parts = [paths_to_moves(p, m, pl, start_xy=s) for p, m, pl, s in moves]
        mv = from_home(Moves.concat(parts), machine)
        check_travel(mv, machine)
        runs["moves"].append((time.process_time() - c, time.perf_counter() - w))
    out = {"files": [os.path.basename(f) for f in files], "n_paths": sum(len(o[0]) for o in orders),
           "n_moves": len(mv), "travel_after_mm": round(st["travel_after_mm"], 3),
           "two_opt_rounds": st["two_opt_rounds"]}
    for k, v in runs.items():
        out[f"{k}_cpu_s"] = round(statistics.median(r[0] for r in v), 3)
        out[f"{k}_wall_s"] = round(statistics.median(r[1] for r in v), 3)
        out[f"{k}_cpu_s_all"] = [round(r[0], 3) for r in v]
    out["load_avg_1min"] = round(os.getloadavg()[0], 2)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("files", nargs="*")
    ap.add_argument("--traces", type=int, default=20000)
    ap.add_argument("--reps", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        cases = [[f] for f in args.files]
        if not cases:
            chibi = CORPUS / "kicad-older" / "chibi_2024-F.Cu.gbr"
            if chibi.exists():
                cases.append([str(chibi)])
            from bench_plan import synthetic_gerber

            p = Path(d) / f"synthetic-{args.traces}-F_Cu.gbr"
            synthetic_gerber(p, args.traces)
            cases.append([str(p)])
        for files in cases:
            print(json.dumps(bench(files, args.reps)), flush=True)


if __name__ == "__main__":
    sys.exit(main())
