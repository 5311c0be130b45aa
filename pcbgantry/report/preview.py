"""preview.png: the board (copper as placed on the machine) with the planned paths over it.

Working moves are drawn solid and coloured by planned speed when the job is timed; travel is
dashed grey; drill hits are dots. Line collections keep it fast on boards of 1e5 moves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..movetable import CUT, DRILL, PRINT, TRAVEL


SPEED_CLASSES = 12


def _polyline(start, end):
    """x and y of segments as one NaN-separated polyline (one matplotlib line for them all):
    a segment that starts where the one before it ended continues its run, so a path of many
    moves is one run of points, not three points (two ends and a NaN) per move."""
    n = len(start)
    if n == 0:
        return np.zeros(0), np.zeros(0)
    brk = np.ones(n, dtype=bool)  # segment i starts a new run
    brk[1:] = np.any(start[1:, :2] != end[:-1, :2], axis=1)
    counts = 1 + 2 * brk.astype(np.int64)  # its end; where it breaks also a NaN and its start
    counts[0] -= 1  # no NaN before the first run
    last = np.cumsum(counts) - 1  # where each segment's end goes
    xy = np.full((int(last[-1]) + 1, 2), np.nan)
    xy[last] = end[:, :2]
    b = np.flatnonzero(brk)
    xy[last[b] - 1] = start[b, :2]
    return xy[:, 0], xy[:, 1]


def _compound_path(geom):
    """Every ring of ``geom`` in one matplotlib path (even-odd fill makes the holes), built from
    shapely's coordinate arrays without a Python loop per ring."""
    import shapely
    from matplotlib.path import Path as MplPath

    rings = shapely.get_rings(shapely.get_parts(geom))
    if not len(rings):
        return None
    coords, ring_of = shapely.get_coordinates(rings, return_index=True)
    codes = np.full(len(coords), MplPath.LINETO, dtype=MplPath.code_type)
    first = np.r_[True, ring_of[1:] != ring_of[:-1]]
    codes[first] = MplPath.MOVETO
    last = np.r_[ring_of[1:] != ring_of[:-1], True]
    codes[last] = MplPath.CLOSEPOLY
    return MplPath(coords, codes)


@dataclass
class PreviewData:
    """What preview.png shows, as plain values (small enough to send to another process)."""

    copper: list  # (role, shapely geometry as placed on the machine)
    start: np.ndarray  # (N, 3) move starts, machine mm
    end: np.ndarray  # (N, 3)
    kind: np.ndarray  # (N,) move kinds
    speed: np.ndarray | None  # (N,) planned peak speed (mm/s) where the job is timed
    title: str


def preview_data(job) -> PreviewData:
    """The preview of a Job: copper placed as the job placed it, moves, planned speeds."""
    import shapely

    from ..board.layer import Layer

    copper = []
    for lj in job.layers:
        src = lj.source
        if not isinstance(src, Layer) or src.kind != "gerber" or src.role == "outline" or src.dark.is_empty:
            continue
        copper.append((src.role, shapely.transform(src.dark, lj.placement.apply)))
    mv, plan = job.moves, job.plan
    speed = np.asarray(plan.v_peak) if plan is not None and len(plan.v_peak) == len(mv) else None
    title = f"{len(mv)} moves"
    if plan is not None:
        title += f", cycle time {plan.cycle_time:.2f} s ({job.options.profile})"
    return PreviewData(copper, np.asarray(mv.start), np.asarray(mv.end), np.asarray(mv.kind), speed, title)


def preview_figure(data):
    """The preview figure of ``data`` (a PreviewData, or a Job)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import PathPatch

    if not isinstance(data, PreviewData):
        data = preview_data(data)
    fig, ax = plt.subplots(figsize=(9, 7))
    # set margins (saved without bbox "tight", which would draw every segment twice)
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.07, top=0.95)
    colours = {"copper_top": "#d9a441", "copper_bottom": "#6fa8dc", "other": "#c9b37e"}
    for role, placed in data.copper:
        path = _compound_path(placed)
        if path is not None:
            # add_artist, not add_patch: the limits come from the moves, and add_patch's limit
            # update walks every vertex in Python.
            ax.add_artist(PathPatch(path, facecolor=colours.get(role, "#c9b37e"), edgecolor="none",
                                    alpha=0.45, zorder=1))

    kind, start, end = data.kind, data.start, data.end
    if len(kind):
        travel = kind == TRAVEL
        ax.plot(*_polyline(start[travel], end[travel]), color="0.55", lw=0.5, ls=(0, (3, 3)),
                zorder=2, label="travel")
        work = (kind == PRINT) | (kind == CUT)
        if data.speed is not None and work.any():
            # Speed classes, each one line: a LineCollection builds a Path per segment (seconds
            # on 1e5 moves); this stays well under one.
            speed = data.speed[work]
            top = max(float(speed.max()), 1e-9)
            cmap = plt.get_cmap("viridis")
            edges = np.linspace(0, top, SPEED_CLASSES + 1)
            cls = np.clip(np.searchsorted(edges, speed, side="right") - 1, 0, SPEED_CLASSES - 1)
            s0, e0 = start[work], end[work]
            for c in np.unique(cls):
                sel = cls == c
                ax.plot(*_polyline(s0[sel], e0[sel]), color=cmap((c + 0.5) / SPEED_CLASSES), lw=0.9, zorder=3)
            sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0, top))
            fig.colorbar(sm, ax=ax, label="planned peak speed (mm/s)", shrink=0.8)
        else:
            ax.plot(*_polyline(start[work], end[work]), color="#7a1f1f", lw=0.9, zorder=3, label="work")
        drill = kind == DRILL
        if drill.any():
            ax.plot(start[drill, 0], start[drill, 1], "o", ms=3, mfc="none", mec="k", zorder=4, label="drill")
        pts = np.concatenate([start[:, :2], end[:, :2]])
        lo, hi = pts.min(0), pts.max(0)
        pad = 0.03 * max(hi[0] - lo[0], hi[1] - lo[1], 1.0)
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("machine X (mm)")
    ax.set_ylabel("machine Y (mm)")
    ax.set_title(data.title)
    ax.grid(True, lw=0.3, alpha=0.5)
    return fig
