#!/usr/bin/env python3
"""Benchmark `pcbgantry plan` end to end, split by stage, with peak memory (issue 2, section 9).

Cases: the largest corpus copper layer (kicad-older chibi_2024-F.Cu, 7,373 objects) and a
synthetic board of N traces (default 20,000) with a pad at each end. Each case runs in its own
process so its peak RSS is its own. Prints wall and CPU time per stage.

    python tools/bench_plan.py [--traces 20000] [--cases chibi,synthetic]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import _checkout  # noqa: F401 - this checkout first on sys.path

ROOT = Path(__file__).resolve().parents[1]
CORPUS = ROOT / "tests" / "data" / "corpus"


def synthetic_gerber(path: Path, n_traces: int, seed: int = 1) -> None:
    """n_traces short two-segment traces (0.25 mm) on a grid, each with two round pads."""
    import numpy as np

    rng = np.random.default_rng(seed)
    cols = int(np.ceil(np.sqrt(n_traces)))
    pitch = 2.0
    out = ["%FSLAX46Y46*%", "%MOMM*%", "%TF.FileFunction,Copper,L1,Top*%", "%ADD10C,0.250000*%",
           "%ADD11C,0.800000*%", "%LPD*%", "G01*", "D10*"]
    c = lambda v: str(int(round(v * 1e6)))
    pads = []
    for k in range(n_traces):
        x0, y0 = (k % cols) * pitch, (k // cols) * pitch
        dx, dy = rng.uniform(0.4, 1.4), rng.uniform(-0.6, 0.6)
        out.append(f"X{c(x0)}Y{c(y0)}D02*")
        out.append(f"X{c(x0 + dx / 2)}Y{c(y0 + dy)}D01*")
        out.append(f"X{c(x0 + dx)}Y{c(y0 + dy)}D01*")
        pads += [(x0, y0), (x0 + dx, y0 + dy)]
    out.append("D11*")
    out += [f"X{c(x)}Y{c(y)}D03*" for x, y in pads]
    out.append("M02*")
    path.write_text("\n".join(out) + "\n")


def run_case(files: list[str], outdir: str) -> dict:
    from pcbgantry.pipeline.plan import PlanOptions, render_outputs, run_plan
    from pcbgantry.machine import default_machine, from_dict
    from pcbgantry.io.outputs import write_all

    m = default_machine()
    # the synthetic board is larger than the default travel
    m = from_dict({"axes": {"x": {"travel_mm": [0.0, 1000.0]}, "y": {"travel_mm": [0.0, 1000.0]}}}, base=m)
    def cpu():  # user + sys of this process (all threads) and of its waited-for children
        a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return a.ru_utime + a.ru_stime, b.ru_utime + b.ru_stime, a.ru_stime + b.ru_stime

    t0, c0 = time.perf_counter(), cpu()
    job = run_plan(files, m, PlanOptions())
    t1 = time.perf_counter()
    write_all(outdir, render_outputs(job))
    t2, c2 = time.perf_counter(), cpu()
    stages: dict[str, float] = {}
    for k, v in job.timings_s.items():
        stages[k.split(":")[0]] = stages.get(k.split(":")[0], 0.0) + v
    stages["outputs"] = t2 - t1
    cov = [l.stats for l in job.layers if "coverage" in l.stats]
    return {
        "wall_s": t2 - t0, "cpu_s": c2[0] - c0[0], "children_cpu_s": c2[1] - c0[1], "sys_s": c2[2] - c0[2], "plan_wall_s": t1 - t0, "stages_s": stages,
        "n_moves": len(job.moves), "n_paths": sum(l.n_paths for l in job.layers),
        "cycle_time_s": job.plan.cycle_time,
        "coverage": cov[0].get("coverage") if cov else None,
        "travel": [l.travel for l in job.layers],
        "toolpath_timing": [l.stats.get("timing") for l in job.layers if l.stats.get("timing")],
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--traces", type=int, default=20000)
    ap.add_argument("--cases", default="chibi,synthetic")
    ap.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        with tempfile.TemporaryDirectory() as d:
            print(json.dumps(run_case(args.child, d)))
        return
    with tempfile.TemporaryDirectory() as d:
        cases = {}
        if "chibi" in args.cases:
            f = CORPUS / "kicad-older" / "chibi_2024-F.Cu.gbr"
            if f.exists():
                cases["chibi F.Cu"] = [str(f)]
            else:
                print(f"skipping chibi: {f} absent")
        if "synthetic" in args.cases:
            p = Path(d) / "synthetic-F_Cu.gbr"
            synthetic_gerber(p, args.traces)
            cases[f"synthetic {args.traces} traces"] = [str(p)]
        for name, files in cases.items():
            r = subprocess.run([sys.executable, __file__, "--child", *files], capture_output=True, text=True)
            if r.returncode:
                print(f"{name}: failed\n{r.stderr[-2000:]}")
                continue
            res = json.loads(r.stdout.strip().splitlines()[-1])
            print(f"== {name}: {res['n_paths']} paths, {res['n_moves']} moves, cycle {res['cycle_time_s']:.1f} s")
            print(f"   plan wall {res['plan_wall_s']:.2f} s, with outputs {res['wall_s']:.2f} s "
                  f"(CPU {res['cpu_s']:.2f} s here + {res['children_cpu_s']:.2f} s in child processes, "
                  f"of which system {res['sys_s']:.2f} s), peak RSS {res['peak_rss_mb']:.0f} MB, "
                  f"load {os.getloadavg()[0]:.2f}")
            for k, v in res["stages_s"].items():
                print(f"     {k:<16} {v:7.3f} s")
            if res["coverage"] is not None:
                print(f"   coverage {res['coverage']:.4f}")
            for t in res["travel"]:
                if t:
                    print(f"   travel {t.get('travel_before_mm', 0):.0f} mm -> {t.get('travel_after_mm', 0):.0f} mm"
                          f" (order CPU {t.get('cpu_s', 0):.2f} s, 2-opt rounds {t.get('two_opt_rounds', 0)})")
            for t in res["toolpath_timing"]:
                print("   toolpath parts (wall s): " + ", ".join(f"{k} {v:.3f}" for k, v in t.items()))


if __name__ == "__main__":
    main()
