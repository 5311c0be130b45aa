"""Time the toolpath stages on a corpus layer and on a synthetic board of many traces.

    python tools/bench_toolpath.py [GERBER] [--traces 20000] [--pen 0.2]
    python tools/bench_toolpath.py --order FILE... [--reps 5]
    python tools/bench_toolpath.py --print [GERBER...] [--traces 20000] [--reps 5]

Prints wall and CPU seconds per stage (CPU is the fairer figure on a shared machine), coverage
and spill, and travel before/after ordering. ``--order`` times only the ordering, of the very
paths ``pcbgantry plan`` orders for FILE (run once on a machine of 1000 mm travel, as
bench_plan.py does) with the plan's 2-opt budget, split into its stages, with the entry-point
neighbour query against scipy's cKDTree for comparison. ``--print`` times only ``print_paths``
and its coverage estimate (medians of ``--reps`` runs, split by print_paths' own stage timing)
on GERBER (default chibi) and on bench_plan.py's synthetic board of ``--traces`` traces, read
from Gerber as ``pcbgantry plan`` reads it (its dark union not computed).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path as FsPath

import _checkout  # noqa: F401, E402 - this checkout first on sys.path
import numpy as np
import shapely

from pcbgantry.board.layer import Draws, Layer
from pcbgantry.toolpath import isolation_paths, order_paths, print_paths

ROOT = FsPath(__file__).resolve().parents[1]
CHIBI = ROOT / "tests" / "data" / "corpus" / "kicad-older" / "chibi_2024-F.Cu.gbr"


def synthetic_board(n_traces: int, seed: int = 1) -> Layer:
    """n_traces two-segment traces of 0.2-0.5 mm, one per 1.5 x 1.5 mm cell of a grid (so they do
    not merge into one blob, as on a real board), with a 0.5 mm round pad at each end."""
    rng = np.random.default_rng(seed)
    cols = int(np.ceil(np.sqrt(n_traces)))
    k = np.arange(n_traces)
    a = np.c_[k % cols, k // cols] * 1.5 + rng.random((n_traces, 2)) * 0.2
    b = a + [0.6, 0.3] + rng.random((n_traces, 2)) * 0.2
    c = b + [0.0, 0.6]
    segs = np.stack([np.stack([a, b], 1), np.stack([b, c], 1)], 1).reshape(-1, 2, 2)
    w = np.repeat(rng.choice([0.2, 0.25, 0.3, 0.5], n_traces), 2)
    lines = shapely.linestrings(np.stack([a, b, c], 1).reshape(-1, 2), indices=np.repeat(np.arange(n_traces), 3))
    pads = shapely.union_all(shapely.buffer(shapely.points(np.r_[a, c]), 0.25))
    dark = shapely.union_all(np.r_[shapely.buffer(lines, w[::2] / 2), [pads]])
    d = Draws(segs, w, np.ones(len(w), bool), np.arange(1, len(w) + 1))
    return Layer(path=f"synthetic-{n_traces}.gbr", kind="gerber", role="copper_top", units="mm",
                 dark=dark, pads=pads, draws=d, n_draws=len(w))


def timed(f, *a, **k):
    t, c = time.perf_counter(), time.process_time()
    r = f(*a, **k)
    return r, time.perf_counter() - t, time.process_time() - c


def bench(layer: Layer, pen: float, tool: float) -> dict:
    out = {"file": layer.path, "n_draws": len(layer.draws)}
    tp, w, c = timed(print_paths, layer, pen, coverage=False)
    out["print_s"] = (round(w, 3), round(c, 3))
    out.update({k: tp.stats[k] for k in ("n_paths", "print_length_mm", "n_narrow_skipped")})
    _, w, c = timed(print_paths, layer, pen)
    out["print_with_raster_coverage_s"] = (round(w, 3), round(c, 3))
    from pcbgantry.toolpath.coverage import measure_coverage

    cov, w, c = timed(measure_coverage, layer.dark_runs, tp.paths, pen)
    out["coverage_raster"] = {k: cov[k] for k in ("coverage", "spill_fraction", "spill_mm2", "copper_mm2")}
    out["coverage_raster_s"] = (round(w, 3), round(c, 3))
    iso, w, c = timed(isolation_paths, layer, tool)
    out["isolate_s"] = (round(w, 3), round(c, 3))
    out["isolate_paths"] = len(iso.paths)
    (_, st), w, c = timed(order_paths, tp.paths)
    out["order_s"] = (round(w, 3), round(c, 3))
    out["order"] = {k: st[k] for k in ("n_paths", "travel_before_mm", "travel_nn_mm", "travel_after_mm",
                                       "two_opt_rounds")}
    return out


def plan_orderings(files: list[str]) -> list[tuple]:
    """(paths, start, keyword arguments) of every order_paths call ``pcbgantry plan`` makes."""
    import pcbgantry.toolpath as tp
    from pcbgantry.pipeline.plan import PlanOptions, run_plan
    from pcbgantry.machine import default_machine, from_dict

    m = from_dict({"axes": {"x": {"travel_mm": [0.0, 1000.0]}, "y": {"travel_mm": [0.0, 1000.0]}}},
                  base=default_machine())
    calls, real = [], tp.order_paths

    def spy(paths, start_xy=(0.0, 0.0), **kw):
        calls.append((paths, start_xy, kw))
        return real(paths, start_xy=start_xy, **kw)

    tp.order_paths = spy  # build_moves imports it from the package when it runs
    try:
        run_plan(files, m, PlanOptions())
    finally:
        tp.order_paths = real
    return calls


def bench_order(files: list[str], reps: int) -> None:
    from pcbgantry.toolpath import order as O
    from pcbgantry.toolpath.knn import knn

    for paths, start, kw in plan_orderings(files):
        runs = []
        for _ in range(reps):
            (_, st), w, c = timed(order_paths, paths, start_xy=start, **kw)
            runs.append((c, w, st))
        c, w, st = min(runs, key=lambda r: r[0])
        f = O._Flat(paths)
        xy, owner, vert, first, last = O._entry_points(f)
        kl = min(8 + -(-len(xy) // len(paths)), len(xy))
        stages = {"flat": timed(O._Flat, paths)[2], "entry_points": timed(O._entry_points, f)[2]}
        nb, _, stages["knn"] = timed(O._neighbour_lists, xy, owner, first, last)
        _, _, stages["greedy"] = timed(O._nearest_neighbour, xy, owner, first, last, f.loop,
                                       np.asarray(start, float), nb)
        out = {"n_paths": len(paths), "n_entry_points": len(xy), "k": kl,
               "order_cpu_s_min": round(c, 3), "order_wall_s_at_min": round(w, 3),
               "order_cpu_s_all": [round(r[0], 3) for r in runs],
               "stages_cpu_s": {k: round(v, 3) for k, v in stages.items()},
               "load_avg_1min": round(os.getloadavg()[0], 2)}
        out.update({k: st[k] for k in ("travel_before_mm", "travel_nn_mm", "travel_after_mm",
                                       "two_opt_rounds", "two_opt_moves")})
        from scipy.spatial import cKDTree  # for comparison only (after the timings above)

        out["knn_cpu_s"] = round(min(timed(knn, xy, kl)[2] for _ in range(3)), 3)
        out["ckdtree_cpu_s"] = round(min(timed(lambda: cKDTree(xy).query(xy, kl))[2]
                                         for _ in range(3)), 3)
        print(json.dumps(out, indent=1))


def bench_print(files: list[str], n_traces: int, pen: float, reps: int) -> None:
    import tempfile

    import bench_plan
    from pcbgantry.board.gerber import read_gerber

    files = list(files)
    if n_traces:
        tmp = FsPath(tempfile.mkdtemp()) / f"synthetic-{n_traces}.gbr"
        bench_plan.synthetic_gerber(tmp, n_traces)
        files.append(str(tmp))
    for f in files:
        layer = read_gerber(f)
        runs = []
        for _ in range(reps):
            tp, w, c = timed(print_paths, layer, pen, defer_coverage=True)
            m, mw, mc = timed(tp.measure)
            runs.append((w, c, mw, mc, tp.stats["timing"]))
        med = lambda i: round(float(np.median([r[i] for r in runs])), 3)  # noqa: E731
        stages = {k: round(float(np.median([r[4][k] for r in runs])), 3) for k in runs[0][4]}
        out = {"file": os.path.basename(f), "print_wall_s": med(0), "print_cpu_s": med(1),
               "coverage_wall_s": med(2), "coverage_cpu_s": med(3), "stages_wall_s": stages,
               "print_cpu_s_all": [round(r[1], 3) for r in runs],
               "load_avg_1min": round(os.getloadavg()[0], 2)}
        out.update({k: tp.stats[k] for k in ("n_paths", "n_trace_paths", "n_fill_paths", "print_length_mm",
                                             "n_narrow_skipped")})
        out.update({k: m[k] for k in ("coverage", "spill_fraction", "raster_mm")})
        print(json.dumps(out, indent=1))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("gerber", nargs="*", default=[str(CHIBI)])
    ap.add_argument("--traces", type=int, default=20000)
    ap.add_argument("--pen", type=float, default=0.2)
    ap.add_argument("--tool", type=float, default=0.2)
    ap.add_argument("--order", action="store_true", help="time the ordering of the plan's paths only")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--print", action="store_true", help="time print_paths and its coverage estimate only")
    args = ap.parse_args()
    if args.print:
        bench_print(args.gerber, args.traces, args.pen, args.reps)
        return
    if args.order:
        bench_order(args.gerber, args.reps)
        return
    args.gerber = args.gerber[0]
    from pcbgantry.board.gerber import read_gerber

    layer, w, c = timed(read_gerber, args.gerber)
    r = bench(layer, args.pen, args.tool)
    r["read_s"] = (round(w, 3), round(c, 3))
    print(json.dumps(r, indent=1))
    if args.traces:
        layer, w, c = timed(synthetic_board, args.traces)
        r = bench(layer, args.pen, args.tool)
        r["build_s"] = (round(w, 3), round(c, 3))
        print(json.dumps(r, indent=1))


if __name__ == "__main__":
    main()
