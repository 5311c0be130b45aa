#!/usr/bin/env python3
"""Benchmark the CSV formatter (pcbgantry.csvformat) on moves.csv and plan.csv of a synthetic
board (issue 2): CPU time (time.process_time) of csv_bytes, best of several rounds.

The tables' columns are captured once from a real plan of the synthetic board of bench_plan.py
and cached (a pickle of plain arrays) so later runs start at once. With --against, another copy
of csvformat.py (say the previous version, saved to /tmp) is timed too, alternating with this
one round by round, and both outputs must be byte-identical.

    python tools/bench_csv.py [--traces 20000] [--repeat 5] [--against /tmp/csvformat_old.py]
"""

from __future__ import annotations

import argparse
import importlib.util
import io
import os
import pickle
import sys
import tempfile
import time
from pathlib import Path

import _checkout  # noqa: F401 - this checkout first on sys.path

import numpy as np


def capture(traces: int) -> list:
    """[(name, header, columns, decimals, trim)] of moves.csv and plan.csv; Labels columns as
    (labels, codes)."""
    import bench_plan
    import pcbgantry.io.csvformat as csvformat
    from pcbgantry.pipeline import plan as jobmod
    from pcbgantry.machine import default_machine, from_dict

    with tempfile.TemporaryDirectory() as d:
        gbr = Path(d) / "synthetic-F_Cu.gbr"
        bench_plan.synthetic_gerber(gbr, traces)
        m = from_dict({"axes": {"x": {"travel_mm": [0.0, 1000.0]}, "y": {"travel_mm": [0.0, 1000.0]}}},
                      base=default_machine())
        job = jobmod.run_plan([str(gbr)], m, jobmod.PlanOptions(coverage="off"))
    tables = []
    real = csvformat.write_csv

    def keep(fh, header, columns, decimals, trim_zeros=False, *a, **k):
        cols = [(list(c.labels), np.asarray(c.codes)) if isinstance(c, csvformat.Labels) else np.asarray(c)
                for c in columns]
        tables.append((list(header), cols, list(decimals), trim_zeros))

    csvformat.write_csv = keep  # the writers import it when they run
    try:
        jobmod.write_moves_csv(io.BytesIO(), job.moves)
        job.plan.write_csv(io.BytesIO())
    finally:
        csvformat.write_csv = real
    return [("moves.csv", *tables[0]), ("plan.csv", *tables[1])]


def load_module(path: str, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--traces", type=int, default=20000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--against", help="another csvformat.py to time alternately")
    ap.add_argument("--cache", help="pickle of the captured columns (default: in the temp dir)")
    args = ap.parse_args()
    cache = Path(args.cache or Path(tempfile.gettempdir()) / f"pcbgantry-bench-csv-{args.traces}.pkl")
    if cache.exists():
        tables = pickle.loads(cache.read_bytes())
    else:
        print(f"planning the synthetic board of {args.traces} traces (once; cached in {cache})")
        tables = capture(args.traces)
        cache.write_bytes(pickle.dumps(tables, protocol=pickle.HIGHEST_PROTOCOL))
    import pcbgantry.io.csvformat as this

    mods = [("this", this)]
    if args.against:
        mods.append((args.against, load_module(args.against, "csvformat_against")))
    print(f"load average before: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    best: dict = {}
    outputs: dict = {}
    for r in range(args.repeat):
        for label, mod in (mods if r % 2 == 0 else mods[::-1]):
            for name, header, cols, decimals, trim in tables:
                columns = [mod.Labels(*c) if isinstance(c, tuple) else c for c in cols]
                t = time.process_time()
                out = mod.csv_bytes(header, columns, decimals, trim)
                dt = time.process_time() - t
                if outputs.setdefault(name, out) != out:
                    sys.exit(f"{label}: {name} differs from the other's")
                best[label, name] = min(best.get((label, name), float("inf")), dt)
                del out
    for name, header, cols, *_ in tables:
        n = len(cols[0]) if not isinstance(cols[0], tuple) else len(cols[0][1])
        print(f"{name}: {n} rows, {len(outputs[name]) / 1e6:.0f} MB")
        for label, _ in mods:
            dt = best[label, name]
            print(f"   {label:<28} CPU {dt:6.3f} s  ({dt / n * 1e9:4.0f} ns a row)")
    print(f"load average after: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
