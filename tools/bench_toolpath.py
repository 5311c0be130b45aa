"""Time the toolpath stages on a corpus layer and on a synthetic board of many traces.

    python tools/bench_toolpath.py [GERBER] [--traces 20000] [--pen 0.2]

Prints wall and CPU seconds per stage (CPU is the fairer figure on a shared machine), coverage
and spill, and travel before/after ordering.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path as FsPath

import _checkout  # noqa: F401, E402 - this checkout first on sys.path
import numpy as np
import shapely

from pcbgantry.board.layer import Draws, Layer
from pcbgantry.toolpath import isolation_paths, order_paths, print_paths

ROOT = FsPath(__file__).resolve().parents[1]
CHIBI = ROOT.parent / "shared" / "corpus" / "kicad-older" / "chibi_2024-F.Cu.gbr"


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
    from pcbgantry.toolpath.printing import measure_coverage

    cov, w, c = timed(measure_coverage, layer.dark, tp.paths, pen)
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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("gerber", nargs="?", default=str(CHIBI))
    ap.add_argument("--traces", type=int, default=20000)
    ap.add_argument("--pen", type=float, default=0.2)
    ap.add_argument("--tool", type=float, default=0.2)
    args = ap.parse_args()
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
