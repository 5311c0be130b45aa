"""The `report` pipeline: a timed plan -> sampled trajectory -> loads (bond-graph inverse dynamics)
-> feasibility verdict -> the figures, tables and files of a report.

A report starts from board files (the whole `plan` pipeline runs first) or from a directory that
`pcbgantry plan` wrote (its moves are read back and re-timed with the options it records, and the
cycle time is checked against the one it recorded).
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError
from .job import MOVES_COLUMNS, PLAN_FORMAT, Job, PlanOptions, summary as plan_summary
from .machine import Machine
from .movetable import KIND_CODES, KIND_NAMES, Moves
from .progress import Progress, null_progress

DEFAULT_RATE_HZ = 1000.0


@dataclass
class Analysis:
    job: Job
    trajectory: object  # trajectory.Trajectory
    loads: object  # dynamics.Loads
    feasibility: object  # dynamics.Feasibility
    motors: bool
    margin: float
    limit_report: dict | None = None
    timings_s: dict = field(default_factory=dict)

    def infeasible_moves(self) -> list[dict]:
        """The infeasible moves, worst first: move index, kind, source, worst torque ratio."""
        f = self.feasibility
        if f is None or f.ok:
            return []
        plan = self.job.plan
        row = self.trajectory.move[f.infeasible_samples]
        ratio = f.ratio[f.infeasible_samples].max(axis=1)
        axis = f.ratio[f.infeasible_samples].argmax(axis=1)
        order = np.argsort(-ratio, kind="stable")
        seen: dict[int, dict] = {}
        for k in order:
            r = int(row[k])
            if r in seen:
                continue
            mi = int(plan.index[r])
            seen[r] = {"move": mi, "kind": KIND_NAMES[int(plan.kind[r])],
                       "source": self.job.moves.source_of(mi), "axis": "XYZ"[int(axis[k])],
                       "torque_ratio": float(ratio[k]), "t_s": float(self.trajectory.t[f.infeasible_samples[k]])}
        return list(seen.values())

    def axis_summary(self) -> list[dict]:
        s = self.loads.summary()
        if self.feasibility is not None:
            for k, d in enumerate(s):
                bad_rows = np.unique(self.trajectory.move[self.feasibility.infeasible_samples[
                    self.feasibility.ratio[self.feasibility.infeasible_samples, k] > 1]])
                d["feasible"] = bool(bad_rows.size == 0)
                d["infeasible_moves"] = int(bad_rows.size)
                d["worst_torque_ratio"] = float(self.feasibility.ratio[:, k].max()) if len(self.feasibility.ratio) else 0.0
        return s


# ----------------------------------------------------------------------------------------------
# Reading a plan directory back


def read_moves_csv(path: str) -> Moves:
    """moves.csv (as `plan` writes it) back to a move table."""
    import csv

    start, end, kind, feed, src = [], [], [], [], []
    sources: dict[str, int] = {}
    try:
        with open(path, newline="") as fh:
            rd = csv.reader(fh)
            header = next(rd, None)
            if header != MOVES_COLUMNS:
                raise InputError(f"not a pcbgantry moves.csv (header {header})", path, 1)
            for lineno, row in enumerate(rd, start=2):
                try:
                    k = KIND_CODES[row[1]]
                    nums = [float(v) for v in row[2:9]]
                except (KeyError, ValueError, IndexError):
                    raise InputError(f"bad row {row[:3]}...", path, lineno) from None
                start.append(nums[0:3])
                end.append(nums[3:6])
                kind.append(k)
                feed.append(nums[6])
                s = row[9] if len(row) > 9 else ""
                src.append(sources.setdefault(s, len(sources)))
    except FileNotFoundError:
        raise InputError("no moves.csv in the plan directory", path) from None
    n = len(kind)
    return Moves(np.array(start, float).reshape(n, 3), np.array(end, float).reshape(n, 3),
                 np.array(kind, np.int8), np.array(feed, float), np.array(src, np.int32),
                 np.full(n, np.inf), np.zeros(n), list(sources))


def is_plan_dir(path: str) -> bool:
    return os.path.isdir(path) and os.path.exists(os.path.join(path, "summary.json"))


def load_plan_dir(path: str, machine: Machine, options: PlanOptions | None = None) -> Job:
    """A directory `pcbgantry plan` wrote, re-timed with the options it records.

    A directory from another program or another version of the plan format is an InputError.
    Arc radii and dwell times are not in moves.csv, so re-timing uses chords only: the recorded
    cycle time is the check that nothing changed.
    """
    from .planner import plan_moves

    spath = os.path.join(path, "summary.json")
    try:
        with open(spath) as fh:
            s = json.load(fh)
    except (OSError, ValueError) as e:
        raise InputError(f"cannot read the plan summary ({e})", spath) from None
    fmt = s.get("format") if isinstance(s, dict) else None
    if fmt != PLAN_FORMAT:
        raise InputError(f"plan directory format {fmt!r}, this pcbgantry reads {PLAN_FORMAT!r}: "
                         f"re-run `pcbgantry plan` on the board files", spath)
    moves = read_moves_csv(os.path.join(path, "moves.csv"))
    opts = options or PlanOptions(mode=s.get("mode", "print"), profile=s.get("profile", "lookahead"))
    plan = plan_moves(moves, machine, profile=opts.profile, blend_s=opts.blend_s, jerk_mm_s3=opts.jerk_mm_s3,
                      junction_deviation_mm=opts.junction_deviation_mm)
    from .moves import Placement

    pl = s.get("placement", {})
    placement = Placement(tuple(pl.get("offset_mm", (0.0, 0.0))), bool(pl.get("mirror_x", False)))
    job = Job(machine, opts, [], moves, placement, plan)
    recorded = s.get("cycle_time_s")
    if recorded is not None and machine.name == s.get("machine") and opts.profile == s.get("profile"):
        if not math.isclose(plan.cycle_time, recorded, rel_tol=1e-6, abs_tol=1e-9):
            job.warnings.append(f"re-timed cycle {plan.cycle_time:.6f} s differs from the recorded "
                                f"{recorded:.6f} s (different machine file or planner options)")
    return job


# ----------------------------------------------------------------------------------------------
# Analysis


def analyse(job: Job, rate_hz: float = DEFAULT_RATE_HZ, motors: bool = True, margin: float | None = None,
            progress: Progress | None = None) -> Analysis:
    """Sample the plan, compute the loads along it and the feasibility verdict."""
    from .dynamics import DEFAULT_MARGIN, check_feasibility, inverse_dynamics, validate_for_dynamics
    from .trajectory import sample

    progress = progress or null_progress()
    margin = DEFAULT_MARGIN if margin is None else margin
    validate_for_dynamics(job.machine, motors=motors)
    timings = {}
    t0 = time.perf_counter()
    progress.stage("sampling trajectory")
    traj = job.trajectory if (job.trajectory is not None and job.trajectory.rate_hz == rate_hz) else sample(job.plan, job.machine, rate_hz)
    timings["sample"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    progress.stage("inverse dynamics")
    loads = inverse_dynamics(job.machine, traj.t, traj.qd, traj.qdd, traj.qddd, motors=motors)
    timings["dynamics"] = time.perf_counter() - t0
    feas = None
    if motors:
        t0 = time.perf_counter()
        progress.stage("feasibility")
        feas = check_feasibility(job.machine, loads, traj.move, margin)
        timings["feasibility"] = time.perf_counter() - t0
    progress.finish()
    return Analysis(job, traj, loads, feas, motors, margin, timings_s=timings)


def dynamics_columns(a: Analysis) -> tuple[list[str], list[np.ndarray]]:
    """The dynamics.csv columns, with units: t, q, q', q'' (mm), force and mechanical power, and
    with motors torque, current, voltage and electrical power."""
    tr, L = a.trajectory, a.loads
    names, cols = ["t_s"], [tr.t]
    for key, arr, scale, unit in (("q", tr.q, 1e3, "mm"), ("qd", tr.qd, 1e3, "mm_s"), ("qdd", tr.qdd, 1e3, "mm_s2")):
        for k in range(3):
            names.append(f"{key}{k + 1}_{unit}")
            cols.append(arr[:, k] * scale)
    for key, arr, unit in (("F", L.force_N, "N"), ("P", L.power_mech_W, "W")):
        for k in range(3):
            names.append(f"{key}{k + 1}_{unit}")
            cols.append(arr[:, k])
    if L.motors:
        for key, arr, unit in (("tau", L.torque_Nm, "Nm"), ("i", L.current_A, "A"), ("V", L.voltage_V, "V"),
                               ("Pe", L.power_elec_W, "W")):
            for k in range(3):
                names.append(f"{key}{k + 1}_{unit}")
                cols.append(arr[:, k])
    return names, cols


def write_dynamics(a: Analysis, path: str, fmt: str = "csv") -> None:
    from .outputs import write_bytes_atomic

    names, cols = dynamics_columns(a)
    if fmt == "npz":
        import io

        buf = io.BytesIO()
        np.savez(buf, **dict(zip(names, cols)))
        write_bytes_atomic(path, buf.getvalue())
        return
    import io

    buf = io.StringIO()
    data = np.column_stack(cols) if len(cols[0]) else np.zeros((0, len(names)))
    np.savetxt(buf, data, delimiter=",", header=",".join(names), comments="", fmt="%.9g")
    write_bytes_atomic(path, buf.getvalue().encode())


def report_summary(a: Analysis) -> dict:
    s = plan_summary(a.job)
    # Per axis: peak_force_N, rms_force_N, peak_power_W, energy_mech_J, energy_elec_J, ...,
    # feasible, infeasible_moves (a contract, like the plan's keys).
    s["axes"] = a.axis_summary()
    s["dynamics"] = {
        "sample_rate_hz": float(a.trajectory.rate_hz),
        "n_samples": int(len(a.trajectory)),
        "motors": a.motors,
        "margin": a.margin,
    }
    if a.feasibility is not None:
        bad = a.infeasible_moves()
        s["feasible"] = not bad
        s["infeasible_moves"] = len(bad)
        s["worst_moves"] = bad[:20]
    s["timings_s"].update({k: round(v, 6) for k, v in a.timings_s.items()})
    return s


def report_files(a: Analysis, fmt: str = "csv") -> list[tuple[str, object]]:
    """Every file of the report's OUTDIR: report.html, dynamics.csv (or .npz), summary.json and
    the plan's own moves.csv and plan.csv."""
    from .job import moves_csv, plan_csv
    from .outputs import json_text
    from .report.page import render_html

    if fmt not in ("csv", "npz"):
        raise InputError(f"unknown dynamics format '{fmt}' (csv or npz)")
    s = report_summary(a)
    return [
        ("moves.csv", moves_csv(a.job.moves)),
        ("plan.csv", plan_csv(a.job.plan)),
        (f"dynamics.{fmt}", lambda path: write_dynamics(a, str(path), fmt)),
        ("report.html", render_html(a, s)),
        ("summary.json", json_text(s)),
    ]
