"""Benchmark the dynamics: inverse-dynamics samples/s (three axes, with motors) and direct
simulation speed against real time at a 1 kHz control rate (three axes, servo and stepper).

    python tools/bench_dynamics.py [--samples 2000000] [--seconds 2.0]

Prints figures; the machine may be shared, so the best of a few repeats is reported.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from pcbgantry import dynamics as dyn
from pcbgantry.machine import default_machine


def quintic(T, D, t):
    s = np.clip(t / T, 0.0, 1.0)
    return (D * (10 * s**3 - 15 * s**4 + 6 * s**5), D / T * (30 * s**2 - 60 * s**3 + 30 * s**4),
            D / T**2 * (60 * s - 180 * s**2 + 120 * s**3), D / T**3 * (60 - 360 * s + 360 * s**2))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=2_000_000)
    ap.add_argument("--seconds", type=float, default=2.0, help="simulated seconds for the direct runs")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    m = default_machine()
    print(f"load average: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")

    n = args.samples
    t = np.linspace(0.0, 10.0, n)
    rng = np.random.default_rng(0)
    qd, qdd, qddd = (rng.standard_normal((n, 3)) for _ in range(3))
    dyn.inverse_dynamics(m, t[:16], qd[:16], qdd[:16], qddd[:16])  # build and cache the models
    for motors, label in ((True, "with motors (F, tau, i, V, omega, 3 powers)"), (False, "mechanical only (F, F q')")):
        best = 0.0
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            dyn.inverse_dynamics(m, t, qd, qdd, qddd, motors=motors)
            best = max(best, n / (time.perf_counter() - t0))
        print(f"inverse dynamics, three axes, {label}: {best:.3g} samples/s")
    t0 = time.perf_counter()
    dyn.inverse_dynamics(m, t, qd, qdd, qddd).summary()
    print(f"  summary() of {n} samples: {time.perf_counter() - t0:.3f} s")

    dt = 1e-3
    tt = np.arange(0.0, args.seconds + dt / 2, dt)
    q = np.stack([quintic(args.seconds / 2, d, tt)[0] for d in (0.03, 0.03, 0.004)], axis=1)
    for model in ("servo", "stepper"):
        mm = m
        if model == "servo":
            import dataclasses
            mm = dataclasses.replace(m, axes=tuple(dataclasses.replace(a, motor=dataclasses.replace(a.motor, kind="servo"))
                                                   for a in m.axes))
        dyn.simulate(mm, tt[:10], q[:10], model)
        best = 0.0
        for _ in range(max(1, args.repeats // 2)):
            t0 = time.perf_counter()
            r = dyn.simulate(mm, tt, q, model)
            best = max(best, tt[-1] / (time.perf_counter() - t0))
        err = np.abs(r.q - q).max(axis=0) * 1e3
        print(f"direct simulation, three axes, {model}, 1 kHz: {best:.3g} x real time "
              f"(max tracking error X/Y/Z {err[0]:.4f}/{err[1]:.4f}/{err[2]:.4f} mm, lost steps {int(np.abs(r.lost_steps).max())})")
    sim = dyn.AxisSimulator(m, 0, "stepper", dt)
    best = 0.0
    for _ in range(3):
        t0 = time.perf_counter()
        for x in q[:1000, 0]:
            sim.step(float(x))
        best = max(best, 1.0 / (time.perf_counter() - t0))
    print(f"AxisSimulator.step (one stepper axis, 1 kHz): {best:.3g} x real time")


if __name__ == "__main__":
    main()
