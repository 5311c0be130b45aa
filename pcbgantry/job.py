"""The `plan` pipeline: files -> layers -> toolpaths -> moves -> timed plan, and its outputs.

Each stage is a call into its own module; this one only chains them, keeps the figures each
stage reports, and writes OUTDIR (everything computed first, every file written atomically).
"""

from __future__ import annotations

import gc
import io
import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from . import __version__
from .board.layer import Layer
from .errors import InputError
from .machine import Machine, to_json_dict
from .moves import Placement, check_travel, compute_placement, gcode_to_moves, join_parts, paths_to_moves
from .movetable import KIND_NAMES, Moves
from .figures import import_for_figures, preview_png, profile_png, showcase_move, start_worker
from .parallel import Pending, Worker
from .progress import Progress, null_progress

PLAN_FORMAT = "pcbgantry-plan/1"
MODES = ("print", "isolate")
# 2-opt rounds are bounded by work, not time, so a plan does not depend on the machine's speed:
# at most this many path-rounds (a round costs about the same per path), at least one round.
ORDER_PATH_ROUNDS = 40_000
# Work for the figures worker is pickled to it; above these sizes a child forked at that moment
# (sharing the data copy-on-write) is cheaper.
WORKER_MAX_POINTS = 2_000_000  # path vertices, for the coverage estimate
WORKER_MAX_MOVES = 10_000_000  # moves, for the preview (2.5 M moves pickle to 88 MB)
CSV_CHILD_MIN_ROWS = 300_000  # tables of more rows are formatted in child processes
MOVES_COLUMNS = ["index", "kind", "x0_mm", "y0_mm", "z0_mm", "x1_mm", "y1_mm", "z1_mm", "feed_mm_s", "source"]
_ROLE_ORDER = {"copper_top": 0, "copper_bottom": 1, "other": 2, "drill": 3, "outline": 4}


@dataclass
class PlanOptions:
    mode: str = "print"
    origin: str = "lower-left"
    offset: tuple[float, float] | None = None
    mirror: bool | None = None  # None: mirror bottom layers only
    profile: str = "lookahead"
    blend_s: float | None = None
    jerk_mm_s3: float | None = None
    junction_deviation_mm: float | None = None
    sample_rate_hz: float | None = None
    limit_by_motors: bool = False
    coverage: str = "estimate"  # print coverage/spill: estimate (raster), exact (shapely union), off


@dataclass
class LayerJob:
    """One input as it went through the pipeline."""

    source: object  # Layer or G-code Program
    op: str  # print | isolate | drill | outline | gcode
    placement: Placement
    n_paths: int = 0
    stats: dict = field(default_factory=dict)
    travel: dict = field(default_factory=dict)
    first_move: int = 0
    n_moves: int = 0
    measuring: Pending | None = field(default=None, repr=False)  # stats still being measured


@dataclass
class Job:
    machine: Machine
    options: PlanOptions
    layers: list[LayerJob]
    moves: Moves
    placement: Placement
    plan: object = None  # planner.Plan
    trajectory: object = None
    timings_s: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    limit_report: dict | None = None  # what --limit-by-motors changed
    worker: Worker | None = field(default=None, repr=False)  # draws the figures (see run_plan)

    def collect_measurements(self) -> None:
        """Wait for the layers' measurements still running elsewhere (coverage) into their stats."""
        for lj in self.layers:
            if lj.measuring is not None:
                pending, lj.measuring = lj.measuring, None
                lj.stats.update(pending.result())


def _board_bounds(layers: list[Layer]) -> tuple | None:
    """The outline's bounds, or without one the copper's, or anything's."""
    for roles in (("outline",), ("copper_top", "copper_bottom", "other"), ("drill",)):
        boxes = [l.bounds_mm for l in layers if l.role in roles and l.bounds_mm is not None]
        if boxes:
            b = np.array(boxes)
            return (b[:, 0].min(), b[:, 1].min(), b[:, 2].max(), b[:, 3].max())
    return None


def _op_for(layer: Layer, mode: str) -> str:
    if layer.kind == "excellon" or layer.role == "drill":
        return "drill"
    if layer.role == "outline":
        return "outline"
    return mode


COVERAGE_MODES = {"estimate": "raster", "exact": "exact", "off": False}


def _toolpaths(layer: Layer, op: str, machine: Machine, coverage: str = "estimate"):
    from .toolpath import drill_paths, isolation_paths, outline_paths, print_paths

    t = machine.tool
    if op == "print":
        return print_paths(layer, t.pen_width_mm, coverage=COVERAGE_MODES[coverage], defer_coverage=True)
    if op == "isolate":
        return isolation_paths(layer, t.isolation_tool_diameter_mm, t.isolation_passes, t.isolation_overlap)
    if op == "drill":
        return drill_paths(layer)
    return outline_paths(layer, t.outline_tool_diameter_mm)


def _offload(worker: Worker | None, small: bool, fn, *args, preimport: bool = True) -> Pending:
    """``fn(*args)`` on another core: in the warm worker when the arguments are small enough to
    pickle cheaply, else in a child forked now, which shares them (with ``preimport``
    matplotlib is imported here first, where the child's result is awaited next; else the child
    imports what it needs while this process goes on)."""
    if worker is not None and small:
        return worker.submit(fn, *args)
    if preimport:
        import_for_figures()
    return Pending(fn, *args)


def _placed(paths: list, pl: Placement) -> list:
    """``paths`` as placed on the machine: every path's points in one ``pl.apply``, each path
    then a view of the result (ordering is done on machine coordinates: placed afterwards, the
    same distances would round differently and break grid-aligned ties another way)."""
    from .toolpath.paths import Path

    if not paths:
        return []
    n = np.fromiter((len(p.coords) for p in paths), dtype=np.int64, count=len(paths))
    xy = pl.apply(np.concatenate([p.coords for p in paths]))
    end = np.cumsum(n)
    # no cyclic garbage is made here: collections triggered by the new objects only cost time
    # (60,000 paths: 0.21 s with the collector, 0.12 s without)
    was = gc.isenabled()
    gc.disable()
    try:
        return [Path(xy[a:b], p.op, p.source, p.closed, p.tool_mm)
                for p, a, b in zip(paths, (end - n).tolist(), end.tolist())]
    finally:
        if was:
            gc.enable()


def build_moves(inputs: list, machine: Machine, options: PlanOptions, progress: Progress | None = None,
                timings: dict | None = None, worker: Worker | None = None,
                ) -> tuple[list[LayerJob], Moves, Placement, list[str]]:
    """Toolpaths and placement for every input, then the move table (checked against travel).
    The coverage estimate runs in ``worker`` when given, else in a forked child."""
    from .toolpath import order_paths

    progress = progress or null_progress()
    timings = {} if timings is None else timings
    warnings: list[str] = []
    if options.mode not in MODES:
        raise InputError(f"unknown mode '{options.mode}' (choose {' or '.join(MODES)})")
    if options.coverage not in COVERAGE_MODES:
        raise InputError(f"unknown coverage mode '{options.coverage}' (choose {', '.join(COVERAGE_MODES)})")
    layers = [v for v in inputs if isinstance(v, Layer)]
    programs = [v for v in inputs if not isinstance(v, Layer)]
    for l in layers:
        for w in l.warnings:
            warnings.append(f"{l.path}: {w}")
        if l.is_empty:
            warnings.append(f"{l.path}: empty layer, nothing to do")
    layers = sorted((l for l in layers if not l.is_empty), key=lambda l: _ROLE_ORDER.get(l.role, 2))

    bounds = _board_bounds(layers)
    if bounds is None and programs:
        bs = [p.bounds_mm for p in programs if p.bounds_mm is not None]
        if bs:
            b = np.array(bs)
            bounds = (b[:, 0].min(), b[:, 1].min(), b[:, 3].max(), b[:, 4].max())
    has_top = any(l.role == "copper_top" for l in layers)

    def placement_for(role: str) -> Placement:
        if options.mirror is not None:
            mirror = options.mirror
        else:
            # A bottom layer is mirrored in X; drill and outline follow the side being worked
            # when the job has only the bottom copper.
            mirror = role == "copper_bottom" or (role in ("drill", "outline") and not has_top and
                                                 any(l.role == "copper_bottom" for l in layers))
        return compute_placement(bounds, machine, options.origin, options.offset, mirror)

    jobs: list[LayerJob] = []
    parts: list[Moves] = []
    pos = (machine.axes[0].travel_mm[0], machine.axes[1].travel_mm[0])
    for layer in layers:
        op = _op_for(layer, options.mode)
        pl = placement_for(layer.role)
        t0 = time.perf_counter()
        progress.stage(f"toolpaths {op}")
        tp = _toolpaths(layer, op, machine, options.coverage)
        # the coverage estimate feeds only the summary: it runs on another core meanwhile
        measuring = None
        if tp.measure is not None:
            n_points = sum(len(p.coords) for p in tp.paths)
            measuring = _offload(worker, n_points <= WORKER_MAX_POINTS, tp.measure, preimport=False)
        t1 = time.perf_counter()
        placed = _placed(tp.paths, pl)
        progress.stage(f"ordering {len(placed)} paths")
        # most of 2-opt's gain comes in its first rounds (chibi: 1 round 2418 mm, 10 rounds
        # 2336 mm, converged after 37 rounds 2213 mm, at 0.14, 0.18 and 0.34 s)
        rounds = max(1, ORDER_PATH_ROUNDS // max(len(placed), 1))
        ordered, travel = order_paths(placed, start_xy=pos, time_budget_s=float("inf"), max_rounds=rounds)
        t2 = time.perf_counter()
        mv = paths_to_moves(ordered, machine, Placement(), start_xy=pos)
        t3 = time.perf_counter()
        timings[f"toolpaths:{layer.path}"] = t1 - t0
        timings[f"order:{layer.path}"] = t2 - t1
        timings[f"moves:{layer.path}"] = t3 - t2
        if ordered:
            pos = tuple(ordered[-1].coords[-1])
        jobs.append(LayerJob(layer, op, pl, len(ordered), dict(tp.stats), dict(travel)))
        parts.append(mv)
        jobs[-1].measuring = measuring
    for prog in programs:
        pl = compute_placement(bounds, machine, options.origin, options.offset, bool(options.mirror))
        t0 = time.perf_counter()
        mv = gcode_to_moves(prog, machine, pl)
        timings[f"moves:{prog.path}"] = time.perf_counter() - t0
        for w in prog.warnings:
            warnings.append(f"{prog.path}: {w}")
        jobs.append(LayerJob(prog, "gcode", pl))
        parts.append(mv)
    progress.finish()
    # one continuous motion: from home to the first part, and between parts that do not meet
    moves, first_rows = join_parts(parts, machine)
    for j, mv, first in zip(jobs, parts, first_rows):
        j.first_move, j.n_moves = first, len(mv)
    check_travel(moves, machine)
    main = jobs[0].placement if jobs else compute_placement(bounds, machine, options.origin, options.offset, False)
    return jobs, moves, main, warnings


def run_plan(paths: Sequence[str], machine: Machine, options: PlanOptions, kind: str | None = None,
             gerber_backend: str = "gerbonara", progress: Progress | None = None,
             margin: float | None = None, figures: bool = False, worker: Worker | None = None) -> Job:
    """Everything `pcbgantry plan` computes, in memory (nothing is written). With
    ``options.limit_by_motors`` the plan is re-timed so the motors can follow every move, keeping
    ``margin`` of their available torque. With ``figures`` (the outputs will be rendered) a worker
    process starts at once and imports matplotlib while the board is read; then it forks a second
    lane, which draws a tiny preview (to set up text and Agg) while the first measures the
    coverage (collected into the layers' stats by ``Job.collect_measurements``, which
    ``summary`` calls); in ``render_outputs`` the two draw the figures. A ``worker`` from
    ``figures.start_worker()`` may be given instead (the command line forks it before it
    imports anything heavy)."""
    # forked first, while this process has one thread and before the data is large
    if worker is None and figures:
        worker = start_worker()
    from .inputs import read_inputs
    from .planner import plan_moves

    progress = progress or null_progress()
    timings: dict = {}
    t0 = time.perf_counter()
    inputs = read_inputs(paths, kind=kind, gerber_backend=gerber_backend, progress=progress)
    timings["read"] = time.perf_counter() - t0
    jobs, moves, placement, warnings = build_moves(inputs, machine, options, progress, timings, worker)
    if not len(moves):
        warnings.append("no moves: every input was empty")
    t0 = time.perf_counter()
    progress.stage(f"planning {len(moves)} moves")
    plan = plan_moves(moves, machine, profile=options.profile, blend_s=options.blend_s,
                      jerk_mm_s3=options.jerk_mm_s3, junction_deviation_mm=options.junction_deviation_mm)
    timings["plan"] = time.perf_counter() - t0
    job = Job(machine, options, jobs, moves, placement, plan, None, timings, warnings, worker=worker)
    if worker is None:
        job.collect_measurements()  # else when the summary is made, the worker working meanwhile
    if options.limit_by_motors:
        from .dynamics import DEFAULT_MARGIN, validate_for_dynamics
        from .motor_limits import limit_job_by_motors

        validate_for_dynamics(machine, motors=True)
        t0 = time.perf_counter()
        progress.stage("fitting the motors")
        limit_job_by_motors(job, DEFAULT_MARGIN if margin is None else margin)
        timings["limit_by_motors"] = time.perf_counter() - t0
    if options.sample_rate_hz:
        from .trajectory import sample

        t0 = time.perf_counter()
        progress.stage("sampling trajectory")
        job.trajectory = sample(plan, machine, options.sample_rate_hz)
        timings["sample"] = time.perf_counter() - t0
    progress.finish()
    return job


# ----------------------------------------------------------------------------------------------
# Outputs


def write_moves_csv(fh, moves: Moves) -> None:
    """moves.csv to the binary file ``fh``: index,kind,x0_mm,y0_mm,z0_mm,x1_mm,y1_mm,z1_mm,
    feed_mm_s,source."""
    from .csvformat import Labels, write_csv

    n = len(moves)
    src = Labels(moves.sources, moves.source) if moves.sources else Labels([""], np.zeros(n, np.int64))
    cols = [np.arange(n), Labels(KIND_NAMES, moves.kind), *moves.start.T, *moves.end.T, moves.feed, src]
    # mm to the nanometre, trailing zeros dropped
    write_csv(fh, MOVES_COLUMNS, cols, [0, None] + [6] * 7 + [None], trim_zeros=True)


def moves_csv(moves: Moves) -> bytes:
    """moves.csv as bytes."""
    return _bytes_of(write_moves_csv, moves)


def plan_csv(plan) -> bytes:
    """plan.csv: one row per timed move (index,kind,t_start_s,duration_s,length_mm,...)."""
    return plan.csv_bytes()


def _write_staged(staged, write, data) -> int:
    """``write(fh, data)`` into a StagedFile (from a child: the file is shared); its size."""
    with staged.open() as fh:
        write(fh, data)
        return fh.tell()


def _bytes_of(write, data) -> bytes:
    buf = io.BytesIO()
    write(buf, data)
    return buf.getvalue()


class _Table:
    """A table file's content on its way: formatted here when asked for if small; if large,
    in a child forked now, into its StagedFile when ``staging`` is given (else into bytes)."""

    def __init__(self, name: str, write, data, big: bool, staging):
        self.write, self.data, self.staged, self.pending = write, data, None, None
        if not big:
            return
        if staging is None:
            self.pending = Pending(_bytes_of, write, data)
            return
        self.staged = staging.file(name)
        self.pending = Pending(_write_staged, self.staged, write, data)

    def content(self):
        if self.pending is None:
            return _bytes_of(self.write, self.data)
        value = self.pending.result()
        return self.staged if self.staged is not None else value


def _write_plan_csv(fh, plan) -> None:
    plan.write_csv(fh)


def _lengths_by_kind(moves: Moves) -> dict:
    d = [moves.end[:, c] - moves.start[:, c] for c in range(3)]
    L = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])  # np.linalg.norm(axis=1) is 7x slower
    out = {}
    for code, name in enumerate(KIND_NAMES):
        m = moves.kind == code
        if m.any():
            out[name] = {"count": int(m.sum()), "length_mm": float(L[m].sum())}
    return out


def summary(job: Job) -> dict:
    job.collect_measurements()
    moves = job.moves
    if len(moves):
        # column by column: a reduction along axis 0 of an (n, 3) array is 8x slower in numpy
        cols = [(moves.start[:, c], moves.end[:, c]) for c in range(3)]
        bounds = {"min_mm": [float(min(a.min(), b.min())) for a, b in cols],
                  "max_mm": [float(max(a.max(), b.max())) for a, b in cols]}
    else:
        bounds = None
    layers = []
    for lj in job.layers:
        d = {"path": lj.source.path, "op": lj.op, "placement": lj.placement.as_json(),
             "first_move": lj.first_move, "n_moves": lj.n_moves}
        if isinstance(lj.source, Layer):
            d["role"] = lj.source.role
            d["n_paths"] = lj.n_paths
            d["toolpaths"] = lj.stats
            d["travel"] = lj.travel
        layers.append(d)
    travel_before = sum(l.travel.get("travel_before_mm", 0.0) for l in job.layers)
    travel_after = sum(l.travel.get("travel_after_mm", 0.0) for l in job.layers)
    s = {
        "format": PLAN_FORMAT,
        "pcbgantry_version": __version__,
        "machine": job.machine.name,
        "mode": job.options.mode,
        "profile": job.options.profile,
        "placement": job.placement.as_json(),
        "n_moves": len(moves),
        "moves_by_kind": _lengths_by_kind(moves),
        "travel_ordering": {"before_mm": travel_before, "after_mm": travel_after},
        "bounds": bounds,
        "layers": layers,
        "warnings": job.warnings,
    }
    cov = [l.stats for l in job.layers if l.op == "print" and "coverage" in l.stats]
    if cov:
        copper = sum(c.get("copper_mm2", 0.0) for c in cov)
        s["coverage"] = {
            "coverage": sum(c["coverage"] * c.get("copper_mm2", 0.0) for c in cov) / copper if copper else 0.0,
            "spill": sum(c.get("spill_fraction", 0.0) * c.get("copper_mm2", 0.0) for c in cov) / copper if copper else 0.0,
            "n_narrow_skipped": int(sum(c.get("n_narrow_skipped", 0) for c in cov)),
        }
    if job.plan is not None:
        s["cycle_time_s"] = float(job.plan.cycle_time)
        s["time_by_kind_s"] = {k: float(v) for k, v in job.plan.time_by_kind().items()}
        s["n_dropped_zero_length"] = int(getattr(job.plan, "n_dropped_zero_length", 0))
    if job.limit_report is not None:
        s["limit_by_motors"] = job.limit_report
    s["timings_s"] = {k: round(v, 6) for k, v in job.timings_s.items()}
    s["machine_parameters"] = to_json_dict(job.machine)
    return s


def render_outputs(job: Job, csv_trajectory: bool = False, outdir=None) -> list[tuple[str, object]]:
    """Every file of OUTDIR: (name, content), content being text, bytes, a writer taking the
    path (large arrays are written by their own module, also atomically) or, given ``outdir``,
    a StagedFile already written there under a temporary name (``outputs.write_all`` renames
    it into place; if this fails, nothing is left)."""
    from .outputs import Staging

    staging = Staging(outdir) if outdir is not None else None
    try:
        return _render_outputs(job, csv_trajectory, staging)
    except BaseException:
        if staging is not None:
            staging.discard()
        raise


def _render_outputs(job: Job, csv_trajectory: bool, staging) -> list[tuple[str, object]]:
    from .outputs import json_text
    from .report.preview import preview_data

    # Large tables are formatted in children forked first (into their files in OUTDIR, or into
    # memory files), then the figures are sent to the worker, which draws them meanwhile; small
    # tables are formatted here while the figures are drawn.
    big = len(job.moves) > CSV_CHILD_MIN_ROWS
    tables = [("moves.csv", _Table("moves.csv", write_moves_csv, job.moves, big, staging))]
    if job.plan is not None:
        tables.append(("plan.csv", _Table("plan.csv", _write_plan_csv, job.plan, big, staging)))
    worker, job.worker = job.worker, None
    preview = _offload(worker, len(job.moves) <= WORKER_MAX_MOVES, preview_png, preview_data(job))
    profile = None
    if job.plan is not None and len(job.moves):
        profile = _offload(worker, True, profile_png, job.plan.take([showcase_move(job.plan)]))
    # small tables formatted here, then the summary (it waits for the coverage estimate), all
    # while the figures are drawn and large tables written elsewhere
    content = {name: t.content() for name, t in tables if t.pending is None}
    summary_text = json_text(summary(job))
    content.update((name, t.content()) for name, t in tables if t.pending is not None)
    files: list[tuple[str, object]] = [(name, content[name]) for name, _ in tables]
    files.append(("preview.png", preview.result()))
    if profile is not None and (png := profile.result()) is not None:
        files.append(("profile.png", png))
    if job.trajectory is not None:
        from .trajectory import save_npz, to_csv

        traj = job.trajectory
        files.append(("trajectory.npz", lambda path: save_npz(traj, path)))
        if csv_trajectory:
            files.append(("trajectory.csv", lambda path: to_csv(traj, path)))
    files.append(("summary.json", summary_text))
    if worker is not None:
        worker.close()
    return files
