#!/usr/bin/env python3
"""Benchmark preview.png: this checkout's drawing against the committed one (git HEAD), from
PreviewData to PNG bytes with warm matplotlib, CPU and wall per drawing, old and new alternated.

Cases: the corpus board chibi (kicad-older chibi_2024-F.Cu, ~1e5 moves, drawn by the figures
worker from pickled data) and the synthetic board of N traces (default 20,000, ~2.7e6 moves,
drawn in a forked child from the job's own arrays). Also prints what sending the data costs.

    python tools/bench_preview.py [--traces 20000] [--cases chibi,synthetic] [--repeat 7]
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import pickle
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import _checkout  # noqa: F401 - this checkout first on sys.path
from bench_plan import CORPUS, ROOT, synthetic_gerber


def head_preview():
    """pcbgantry/report/preview.py as committed, as a module of the package (its relative
    imports resolve), or None outside a git checkout."""
    r = subprocess.run(["git", "-C", str(ROOT), "show", "HEAD:pcbgantry/report/preview.py"],
                       capture_output=True, text=True)
    if r.returncode:
        return None
    d = tempfile.mkdtemp()
    p = Path(d) / "preview_head.py"
    p.write_text(r.stdout)
    spec = importlib.util.spec_from_file_location("pcbgantry.report._preview_head", p)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def plan(files):
    from pcbgantry.job import PlanOptions, run_plan
    from pcbgantry.machine import default_machine, from_dict

    m = from_dict({"axes": {"x": {"travel_mm": [0.0, 1000.0]}, "y": {"travel_mm": [0.0, 1000.0]}}},
                  base=default_machine())
    return run_plan(files, m, PlanOptions())


def measure(fn, data, fork: bool):
    """(CPU s, wall s) of fn(data): here, or in a child forked for it, as plan's large jobs draw
    (fresh memory: the drawing's page faults count, as they do there)."""
    if not fork:
        c, t = time.process_time(), time.perf_counter()
        fn(data)
        return time.process_time() - c, time.perf_counter() - t
    r, w = os.pipe()
    t = time.perf_counter()
    pid = os.fork()
    if pid == 0:  # the child: time its own drawing
        os.close(r)
        c = time.process_time()
        fn(data)
        os.write(w, repr(time.process_time() - c).encode())
        os._exit(0)
    os.close(w)
    with os.fdopen(r) as f:
        cpu = float(f.read())
    os.waitpid(pid, 0)
    return cpu, time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--traces", type=int, default=20000)
    ap.add_argument("--cases", default="chibi,synthetic")
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()

    from pcbgantry.figures import warm_figures
    from pcbgantry.outputs import figure_png
    from pcbgantry.report import preview as new

    old = head_preview()
    warm_figures()
    cases = {}
    with tempfile.TemporaryDirectory() as d:
        if "chibi" in args.cases:
            f = CORPUS / "kicad-older" / "chibi_2024-F.Cu.gbr"
            if f.exists():
                cases["chibi"] = (plan([str(f)]), True)
            else:
                print(f"skipping chibi: {f} absent")
        if "synthetic" in args.cases:
            p = Path(d) / "synthetic-F_Cu.gbr"
            synthetic_gerber(p, args.traces)
            cases[f"synthetic {args.traces}"] = (plan([str(p)]), False)
    for name, (job, sent) in cases.items():
        data = new.preview_data(job)
        c = time.process_time()
        blob = pickle.dumps(data, protocol=pickle.HIGHEST_PROTOCOL)
        print(f"== {name}: {len(job.moves)} moves; PreviewData pickles to {len(blob) / 1e6:.1f} MB in "
              f"{time.process_time() - c:.3f} s CPU")
        if sent:  # the worker draws what it was sent
            data = pickle.loads(blob)
        runs = {"new": (lambda d: figure_png(new.preview_figure(d), tight=False), data)}
        if old is not None:
            od = old.preview_data(job)  # (makes the union, outside the timing)
            ob = pickle.dumps(od, protocol=pickle.HIGHEST_PROTOCOL)
            print(f"   HEAD's PreviewData pickles to {len(ob) / 1e6:.1f} MB")
            runs["HEAD"] = (lambda d: figure_png(old.preview_figure(d), tight=False), pickle.loads(ob) if sent else od)
        res = {k: ([], []) for k in runs}
        reps = args.repeat if len(job.moves) < 1e6 else max(2, args.repeat // 2)
        for _ in range(reps):
            for k, (fn, d) in runs.items():
                cpu, wall = measure(fn, d, fork=not sent)
                res[k][0].append(cpu)
                res[k][1].append(wall)
        how = "in the worker (warm, sent data)" if sent else "in a forked child (warm matplotlib)"
        for k, (cpu, wall) in res.items():
            print(f"   {k:5s} {how}: CPU median {statistics.median(cpu):.3f} s (min {min(cpu):.3f})  "
                  f"wall median {statistics.median(wall):.3f} s  [{reps} runs, load {os.getloadavg()[0]:.2f}]")
        del data, runs


if __name__ == "__main__":
    main()
