"""preview.png: the board (copper as placed on the machine) with the planned paths over it.

Working moves are drawn solid and coloured by planned speed when the job is timed; travel is
dashed grey; drill hits are dots. Line collections keep it fast on boards of 1e5 moves.
"""

from __future__ import annotations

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


def preview_figure(job):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import shapely
    from matplotlib.patches import PathPatch
    from ..board.layer import Layer

    fig, ax = plt.subplots(figsize=(9, 7))
    # Copper, placed as the job placed it.
    colours = {"copper_top": "#d9a441", "copper_bottom": "#6fa8dc", "other": "#c9b37e"}
    for lj in job.layers:
        src = lj.source
        if not isinstance(src, Layer) or src.kind != "gerber" or src.role == "outline" or src.dark.is_empty:
            continue
        placed = shapely.transform(src.dark, lj.placement.apply)
        path = _compound_path(placed)
        if path is not None:
            # add_artist, not add_patch: the limits come from the moves, and add_patch's limit
            # update walks every vertex in Python.
            ax.add_artist(PathPatch(path, facecolor=colours.get(src.role, "#c9b37e"), edgecolor="none",
                                    alpha=0.45, zorder=1))

    mv = job.moves
    if len(mv):
        travel = mv.kind == TRAVEL
        ax.plot(*_polyline(mv.start[travel], mv.end[travel]), color="0.55", lw=0.5, ls=(0, (3, 3)),
                zorder=2, label="travel")
        work = (mv.kind == PRINT) | (mv.kind == CUT)
        plan = job.plan
        if plan is not None and work.any() and len(plan.v_peak) == len(mv):
            # Speed classes, each one line: a LineCollection builds a Path per segment (seconds
            # on 1e5 moves); this stays well under one.
            speed = np.asarray(plan.v_peak)[work]
            top = max(float(speed.max()), 1e-9)
            cmap = plt.get_cmap("viridis")
            edges = np.linspace(0, top, SPEED_CLASSES + 1)
            cls = np.clip(np.searchsorted(edges, speed, side="right") - 1, 0, SPEED_CLASSES - 1)
            s0, e0 = mv.start[work], mv.end[work]
            for c in np.unique(cls):
                sel = cls == c
                ax.plot(*_polyline(s0[sel], e0[sel]), color=cmap((c + 0.5) / SPEED_CLASSES), lw=0.9, zorder=3)
            sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0, top))
            fig.colorbar(sm, ax=ax, label="planned peak speed (mm/s)", shrink=0.8)
        else:
            ax.plot(*_polyline(mv.start[work], mv.end[work]), color="#7a1f1f", lw=0.9, zorder=3, label="work")
        drill = mv.kind == DRILL
        if drill.any():
            ax.plot(mv.start[drill, 0], mv.start[drill, 1], "o", ms=3, mfc="none", mec="k", zorder=4, label="drill")
        pts = np.concatenate([mv.start[:, :2], mv.end[:, :2]])
        lo, hi = pts.min(0), pts.max(0)
        pad = 0.03 * max(hi[0] - lo[0], hi[1] - lo[1], 1.0)
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("machine X (mm)")
    ax.set_ylabel("machine Y (mm)")
    title = f"{len(mv)} moves"
    if job.plan is not None:
        title += f", cycle time {job.plan.cycle_time:.2f} s ({job.options.profile})"
    ax.set_title(title)
    ax.grid(True, lw=0.3, alpha=0.5)
    return fig
