#!/usr/bin/env python3
"""Benchmark the look-ahead planner and trajectory sampling on synthetic programs.

Programs of N moves made of zigzags (fill-like print passes) and arcs split into chords by
GRBL's chord rule, built with numpy (no parsing). Prints, per size: planning rate (moves/s,
excluding building the moves), sampling rate (samples/s), peak memory of each (tracemalloc, which
numpy reports its buffers to), and Ruckig's per-move calculate() rate on the same moves (one
axis along the move, the plan's v_entry/v_exit/v_limit/a, no jerk limit) in the same run.

    python tools/bench_planner.py [--sizes 100000 1000000] [--samples 3000000] [--ruckig 100000]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
import tracemalloc

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from pcbgantry.machine import default_machine  # noqa: E402
from pcbgantry.movetable import PRINT, Moves  # noqa: E402
from pcbgantry.planner import plan_moves  # noqa: E402
from pcbgantry.trajectory import sample  # noqa: E402


def synthetic_program(n: int, seed: int = 0) -> Moves:
    """About half zigzag rows (10 mm, 0.2 mm pitch), half arcs (r 0.5-5 mm) cut into chords."""
    rng = np.random.default_rng(seed)
    pts = []
    radius = []
    count = 0
    x0 = 0.0
    while count < n:
        # a zigzag block of 200 rows
        rows = 200
        y = np.arange(rows) * 0.2
        xs = np.where(np.arange(rows) % 2 == 0, 0.0, 10.0)
        zig = np.empty((2 * rows, 3))
        zig[0::2, 0], zig[1::2, 0] = x0 + xs, x0 + 10.0 - xs
        zig[0::2, 1] = zig[1::2, 1] = y
        zig[:, 2] = 10.0
        pts.append(zig)
        radius.append(np.full(2 * rows, np.inf))
        count += 2 * rows
        # an arc of random radius, split by GRBL's chord tolerance 0.002 mm
        r = rng.uniform(0.5, 5.0)
        theta = 2 * math.pi
        seg = max(int(math.floor(theta * r / 2 / math.sqrt(0.002 * (2 * r - 0.002)))), 8)
        a = np.linspace(0, theta, seg + 1)
        arc = np.c_[x0 + 5 + r * np.cos(a), 20 + r * np.sin(a), np.full(seg + 1, 10.0)]
        pts.append(arc)
        radius.append(np.full(seg + 1, r))
        count += seg + 1
        x0 = (x0 + 15.0) % 250.0
    p = np.concatenate(pts)[: n + 1]
    r = np.concatenate(radius)[1: n + 1]
    n = len(p) - 1
    return Moves(p[:-1].copy(), p[1:].copy(), np.full(n, PRINT, np.int8), np.full(n, 150.0),
                 np.zeros(n, np.int32), r, np.zeros(n), ["synthetic"])


def best_of(f, repeat):
    best = math.inf
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = f()
        best = min(best, time.perf_counter() - t0)
    return best, out


def peak_mb(f):
    tracemalloc.start()
    tracemalloc.reset_peak()
    f()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak / 1e6


def ruckig_rate(plan, limit):
    try:
        import ruckig
    except ImportError:
        return None, 0
    otg, inp, tr = ruckig.Ruckig(1), ruckig.InputParameter(1), ruckig.Trajectory(1)
    inp.max_jerk = [float("inf")]
    inp.current_position = [0.0]
    idx = np.arange(min(limit, len(plan)))
    L = plan.length[idx].tolist()
    v0, v1 = plan.v_entry[idx].tolist(), plan.v_exit[idx].tolist()
    vl, a = plan.v_limit[idx].tolist(), plan.a[idx].tolist()
    t0 = time.perf_counter()
    for i in range(len(idx)):
        inp.target_position = [L[i] * (1 + 1e-12)]
        inp.current_velocity = [v0[i]]
        inp.target_velocity = [v1[i]]
        inp.max_velocity = [vl[i]]
        inp.max_acceleration = [a[i]]
        otg.calculate(inp, tr)
    return len(idx) / (time.perf_counter() - t0), len(idx)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[100_000, 1_000_000])
    ap.add_argument("--samples", type=int, default=3_000_000, help="samples per sampling run")
    ap.add_argument("--ruckig", type=int, default=100_000, help="moves timed with Ruckig per size")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    m = default_machine()
    print(f"pcbgantry planner benchmark (numpy {np.__version__}, {os.cpu_count()} cpus, "
          f"load {os.getloadavg()[0]:.1f})")
    for n in args.sizes:
        mv = synthetic_program(n)
        t_plan, plan = best_of(lambda: plan_moves(mv, m), args.repeat)
        mem_plan = peak_mb(lambda: plan_moves(mv, m))
        rate_hz = args.samples / plan.cycle_time
        t_samp, traj = best_of(lambda: sample(plan, m, rate_hz), args.repeat)
        n_samp = len(traj)
        del traj
        mem_samp = peak_mb(lambda: sample(plan, m, rate_hz))
        rk_rate, rk_n = ruckig_rate(plan, args.ruckig)
        print(f"\n{len(mv):,} moves (zigzags + arcs), cycle time {plan.cycle_time:.1f} s")
        print(f"  look-ahead planning : {len(mv) / t_plan:12,.0f} moves/s   ({t_plan * 1e3:.1f} ms, "
              f"peak {mem_plan:.0f} MB)")
        print(f"  trajectory sampling : {n_samp / t_samp:12,.0f} samples/s ({n_samp:,} samples at "
              f"{rate_hz:.0f} Hz in {t_samp * 1e3:.1f} ms, peak {mem_samp:.0f} MB)")
        if rk_rate:
            print(f"  ruckig calculate()  : {rk_rate:12,.0f} moves/s   (per move, on the first {rk_n:,} moves)")
        print(f"  planner / ruckig    : {len(mv) / t_plan / rk_rate:12.1f} x" if rk_rate else "")
    # dense sampling: many samples per piece (the per-sample cost, not the per-piece set-up)
    sub = synthetic_program(10_000)
    plan = plan_moves(sub, m)
    rate_hz = args.samples / plan.cycle_time
    t_samp, traj = best_of(lambda: sample(plan, m, rate_hz), args.repeat)
    print(f"\ndense sampling, {len(sub):,} moves at {rate_hz:.0f} Hz: {len(traj) / t_samp:12,.0f} samples/s "
          f"({len(traj):,} samples in {t_samp * 1e3:.1f} ms)")


if __name__ == "__main__":
    main()
