#!/usr/bin/env python3
"""Benchmark the CAN path: three axes at 500 Hz on python-can's ``virtual`` bus, drives on a thread.

Real time for --seconds (default 60): deadline misses, jitter p50/p99/max (target: p99 below 1 ms),
CPU share of the process, frames per second. Then the same plan in fast (lockstep) mode: speed
against real time (target: at least 10x) for each --window (cycles in flight, 1 = strict lockstep).
CPU time per cycle and context switches per cycle sit beside each figure: on a shared machine the
wall-clock figures follow the load (printed before and after), the CPU time much less.

The process (the streamer and the drive thread) is pinned to one CPU, the last one it may use, by
default (``--cpu N`` picks it, ``--cpu -1`` leaves the process unpinned). With the GIL the two
threads never run Python at the same time, so one CPU loses nothing; on two CPUs each hand-over
wakes the other CPU and resumes on the other CPU's caches. Measured on a 2-CPU VM (window 4):
about 245 us of CPU per cycle with the streamer and the drives on different CPUs, 160 us on one.

    python tools/bench_can.py --seconds 10
    python tools/bench_can.py --seconds 20 --skip-real-time --cpu 1
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
import uuid

import _checkout  # noqa: F401, E402 - this checkout first on sys.path
import can
import numpy as np


from pcbgantry.can.drive import DriveSimulator
from pcbgantry.can.stream import FAST_WINDOW, TrajectorySource, stream
from pcbgantry.machine import default_machine


def plan(seconds: float) -> TrajectorySource:
    """Smooth back-and-forth on all three axes (X 40 mm at 1 Hz, Y 20 mm at 0.7 Hz, Z 1 mm)."""
    t = np.arange(0.0, seconds + 1e-9, 0.001)
    xyz = np.c_[20 * (1 - np.cos(2 * np.pi * t)), 10 * (1 - np.cos(2 * np.pi * 0.7 * t)),
                0.5 * (1 - np.cos(2 * np.pi * 0.25 * t))]
    return TrajectorySource.from_arrays(t, xyz)


def usage() -> tuple[float, int]:
    """CPU seconds of the process (every thread) and its context switches so far."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime, r.ru_nvcsw + r.ru_nivcsw


def run(seconds: float, fast: bool, period_s: float, window: int, motor: str, log: str | None,
        strict: bool, cosim: bool = False, spin_s: float = 0.0005) -> dict:
    machine = default_machine()
    ch = f"bench-{uuid.uuid4().hex}"
    sim_bus = can.Bus(interface="virtual", channel=ch)
    host_bus = can.Bus(interface="virtual", channel=ch)
    # the drives' SYNC watchdog gets the same slack as the host's (real time only: fast mode
    # declares no cycle period, 0x1006 = 0)
    sim = DriveSimulator(sim_bus, (1, 2, 3), machine, motor, **({} if strict else {"sync_timeout_periods": 5000}))
    if not cosim:
        sim.start()
    try:
        (c0, cs0), w0 = usage(), time.perf_counter()
        # A benchmark measures timing, so by default the watchdogs get slack: on a loaded machine a
        # thread can stall for 100s of ms, which the default watchdogs rightly call a dead drive.
        slack = {} if strict else {"heartbeat_timeout_s": 10.0, "feedback_timeout_s": 2.0,
                                   "missing_feedback_cycles": None if fast else 5000}
        s = stream(host_bus, plan(seconds), machine, period_s, log, fast=fast, fast_window=window,
                   on_cycle=sim.service if cosim else None, spin_s=spin_s, **slack)
        (c1, cs1), wall = usage(), time.perf_counter() - w0
        cpu, switches = c1 - c0, cs1 - cs0
    finally:
        sim.stop()
        sim_bus.shutdown()
        host_bus.shutdown()
    frames = s.frames_sent + s.frames_received
    return {
        "mode": ("fast, co-simulated" if cosim else "fast") if fast else "real time",
        "window": window if fast and not cosim else None, "ok": s.ok,
        "reason": s.reason, "cycles": s.cycles, "plan_s": s.plan_s, "wall_s": wall,
        "loop_s": s.loop_s, "speed_vs_real_time": s.speed_vs_real_time,
        "deadline_misses": s.deadline_misses, "jitter_p50_ms": s.jitter_p50_ms,
        "jitter_p99_ms": s.jitter_p99_ms, "jitter_max_ms": s.jitter_max_ms,
        "cpu_share_of_one_core": cpu / wall, "cpu_s": cpu,
        "cpu_us_per_cycle": 1e6 * cpu / s.cycles if s.cycles else None,
        "context_switches_per_cycle": switches / s.cycles if s.cycles else None,
        "spin_ms": None if fast else 1e3 * spin_s, "load_average": os.getloadavg()[0],
        # plan seconds per CPU second: what the speed would be with a whole core to ourselves
        "cpu_bound_speed": s.cycles * period_s / cpu if cpu else None, "frames": frames, "frames_per_s": frames / wall,
        "loop_frames_per_s": frames / s.loop_s if s.loop_s else None,
        "max_following_error_mm": s.max_following_error_mm, "bus_load": [s.bus_load_min, s.bus_load_max],
    }


def clock_floor(seconds: float, period_s: float, spin_s: float) -> dict:
    """The machine's own jitter, measured beside the stream: the streamer's wait (sleep, then spin
    ``spin_s`` to each absolute deadline) with nothing to do in between. What this shows the
    stream cannot beat; on a VM it is the hypervisor's share (steal time)."""
    n = max(1, int(seconds / period_s))
    late = np.empty(n)
    t0 = time.perf_counter() + 0.01
    for k in range(n):
        deadline = t0 + k * period_s
        rest = deadline - time.perf_counter() - spin_s
        if rest > 0:
            time.sleep(rest)
        while time.perf_counter() < deadline:
            pass
        late[k] = time.perf_counter() - deadline
    return {"p50_ms": 1e3 * float(np.percentile(late, 50)), "p99_ms": 1e3 * float(np.percentile(late, 99)),
            "max_ms": 1e3 * float(late.max()), "over_1ms": int((late > 1e-3).sum()), "n": n}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60.0, help="real-time plan length (default 60 s)")
    ap.add_argument("--fast-seconds", type=float, default=None, help="fast-mode plan length (default: --seconds)")
    ap.add_argument("--period", type=float, default=0.002, help="cycle period in s (default 0.002 = 500 Hz)")
    ap.add_argument("--window", type=int, action="append",
                    help=f"fast-mode cycles in flight (repeatable; default 1 and {FAST_WINDOW}, the streamer's default)")
    ap.add_argument("--spin", type=float, default=0.5, metavar="MS",
                    help="real time: spin on the clock this long before each deadline (default 0.5 ms; 0 = sleep only)")
    ap.add_argument("--motor", default="servo", help="axis model of the simulated drives (servo, stepper, auto)")
    ap.add_argument("--log", default=None, help="also log every frame of the real-time run to this file")
    ap.add_argument("--skip-real-time", action="store_true")
    ap.add_argument("--strict", action="store_true", help="keep the streamer's default watchdogs")
    ap.add_argument("--no-cosim", action="store_true", help="skip the co-simulated fast run (drives without a thread)")
    ap.add_argument("--cpu", type=int, default=None, metavar="N",
                    help="pin the process (streamer and drive thread) to CPU N (Linux; default the last "
                         "CPU it may use; -1: not pinned)")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    a = ap.parse_args(argv)
    if a.cpu is None and hasattr(os, "sched_getaffinity"):
        a.cpu = max(os.sched_getaffinity(0))
    if a.cpu is not None and a.cpu < 0:
        a.cpu = None
    if a.cpu is not None:
        os.sched_setaffinity(0, {a.cpu})  # threads started from here on inherit it
    results = []
    print(f"pcbgantry CAN bench: 3 axes, {1 / a.period:g} Hz, virtual bus, {os.cpu_count()} CPUs"
          f"{f', pinned to CPU {a.cpu}' if a.cpu is not None else ''}, "
          f"load average {os.getloadavg()[0]:.2f}", file=sys.stderr)
    floor = None
    if not a.skip_real_time:
        floor = clock_floor(min(a.seconds, 10.0), a.period, a.spin / 1e3)
        results.append(run(a.seconds, False, a.period, 1, a.motor, a.log, a.strict, spin_s=a.spin / 1e3))
    for w in a.window or [1, FAST_WINDOW]:
        results.append(run(a.fast_seconds or a.seconds, True, a.period, w, a.motor, None, a.strict))
    if not a.no_cosim:
        results.append(run(a.fast_seconds or a.seconds, True, a.period, 1, a.motor, None, a.strict, cosim=True))
    if a.json:
        print(json.dumps({"clock_floor": floor, "pinned_cpu": a.cpu, "runs": results}, indent=2))
        return 0 if all(r["ok"] for r in results) else 1
    print(f"load average after: {os.getloadavg()[0]:.2f}", file=sys.stderr)
    if floor is not None:
        print(f"clock floor (sleep then spin to {floor['n']} deadlines, nothing else): p50 {floor['p50_ms']:.3f} ms, "
              f"p99 {floor['p99_ms']:.3f} ms, max {floor['max_ms']:.3f} ms, {floor['over_1ms']} over 1 ms")
    for r in results:
        head = r["mode"] + (f" (window {r['window']})" if r["window"] else "") + (
            f" (spin {r['spin_ms']:g} ms)" if r["spin_ms"] is not None else "")
        print(f"{head}: {'ok' if r['ok'] else 'STOPPED: ' + str(r['reason'])}")
        print(f"  cycles {r['cycles']} over a {r['plan_s']:g} s plan: cycle loop {r['loop_s']:.2f} s, "
              f"{r['wall_s']:.2f} s with setup ({r['speed_vs_real_time']:.2f}x real time)")
        if r["mode"] == "real time":
            print(f"  deadline misses {r['deadline_misses']}, jitter p50 {r['jitter_p50_ms']:.3f} ms, "
                  f"p99 {r['jitter_p99_ms']:.3f} ms, max {r['jitter_max_ms']:.3f} ms (target p99 < 1 ms)")
        else:
            print(f"  speed {r['speed_vs_real_time']:.1f}x real time (target >= 10x); CPU-bound "
                  f"{r['cpu_bound_speed']:.1f}x (plan time per CPU second)")
        print(f"  CPU {100 * r['cpu_share_of_one_core']:.0f}% of one core, {r['cpu_us_per_cycle']:.0f} us per cycle, "
              f"{r['context_switches_per_cycle']:.2f} context switches per cycle, load average {r['load_average']:.2f}")
        print(f"  {r['frames_per_s']:.0f} frames/s, "
              f"bus load {100 * r['bus_load'][0]:.0f}-{100 * r['bus_load'][1]:.0f}%, max following error "
              + ", ".join(f"{e:.4f}" for e in r["max_following_error_mm"]) + " mm")
    return 0 if all(r["ok"] for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
