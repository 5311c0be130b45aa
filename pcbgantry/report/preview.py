"""preview.png: the board (copper as placed on the machine) with the planned paths over it.

Working moves are drawn solid and coloured by planned speed when the job is timed; travel is
dashed grey; drill hits are dots. Line collections keep it fast on boards of 1e5 moves.
"""

from __future__ import annotations

import numpy as np

from ..movetable import CUT, DRILL, PRINT, TRAVEL


def _polygons(geom):
    import shapely

    parts = shapely.get_parts(geom)
    return [p for p in parts if p.geom_type == "Polygon" and not p.is_empty]


def preview_figure(job):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import shapely
    from matplotlib.collections import LineCollection, PatchCollection
    from matplotlib.patches import PathPatch
    from matplotlib.path import Path as MplPath

    from ..board.layer import Layer

    fig, ax = plt.subplots(figsize=(9, 7))
    # Copper, placed as the job placed it.
    colours = {"copper_top": "#d9a441", "copper_bottom": "#6fa8dc", "other": "#c9b37e"}
    for lj in job.layers:
        src = lj.source
        if not isinstance(src, Layer) or src.kind != "gerber" or src.role == "outline" or src.dark.is_empty:
            continue
        placed = shapely.transform(src.dark, lj.placement.apply)
        patches = []
        for poly in _polygons(placed):
            verts, codes = [], []
            for ring in [poly.exterior, *poly.interiors]:
                c = np.asarray(ring.coords)
                verts.append(c)
                codes.append([MplPath.MOVETO] + [MplPath.LINETO] * (len(c) - 2) + [MplPath.CLOSEPOLY])
            patches.append(PathPatch(MplPath(np.concatenate(verts), np.concatenate(codes))))
        if patches:
            ax.add_collection(PatchCollection(patches, facecolor=colours.get(src.role, "#c9b37e"),
                                              edgecolor="none", alpha=0.45, zorder=1))

    mv = job.moves
    if len(mv):
        seg = np.stack([mv.start[:, :2], mv.end[:, :2]], 1)
        travel = mv.kind == TRAVEL
        ax.add_collection(LineCollection(seg[travel], colors="0.55", linewidths=0.5,
                                         linestyles=(0, (3, 3)), zorder=2, label="travel"))
        work = (mv.kind == PRINT) | (mv.kind == CUT)
        plan = job.plan
        if plan is not None and work.any() and hasattr(plan, "v_peak") and len(plan.v_peak) == len(mv):
            speed = np.asarray(plan.v_peak)[work]
            lc = LineCollection(seg[work], array=speed, cmap="viridis", linewidths=0.9, zorder=3)
            ax.add_collection(lc)
            fig.colorbar(lc, ax=ax, label="planned peak speed (mm/s)", shrink=0.8)
        else:
            ax.add_collection(LineCollection(seg[work], colors="#7a1f1f", linewidths=0.9, zorder=3, label="work"))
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
