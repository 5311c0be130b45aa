"""Drilling and board outline cutting.

Drill hits are one-point paths (op "drill"). A routed slot is a two-point path, also op "drill":
the same tool plunges at one end, feeds to the other and retracts, so slots stay in their tool's
group; ``Path.tool_mm`` carries the diameter of both. (A slot's width is the tool's, so its
centreline is the cut; ordering may enter it from either end.)

The board outline is the centreline of the outline layer's draws (or the exterior of its regions)
chained into closed loops; the cut runs outside the board by the tool radius, and inside any
cut-out in it.
"""

from __future__ import annotations

import time

import numpy as np
import shapely

from .paths import Path, Toolpaths, paths_from_lines, rings_of, source_name, total_length, where

QUAD_SEGS = 16
SNAP_MM = 1e-4  # outline end points closer than this are the same point (CAD rounding)


def drill_paths(layer) -> Toolpaths:
    """One path per drill hit, then one two-point path per routed slot, in file order."""
    name = source_name(layer)
    h, s = layer.holes, layer.slots
    hl = h.lines if len(h.lines) == len(h) else np.zeros(len(h), dtype=np.int64)
    sl = s.lines if len(s.lines) == len(s) else np.zeros(len(s), dtype=np.int64)
    paths = [
        Path(xy.reshape(1, 2).astype(float), "drill", where(name, ln) + f" hole {dia:.3f} mm", False, float(dia))
        for xy, dia, ln in zip(np.asarray(h.xy, dtype=float), h.diameters.tolist(), hl.tolist())
    ]
    paths += [
        Path(np.asarray(seg, dtype=float).reshape(2, 2), "drill", where(name, ln) + f" slot {dia:.3f} mm",
             False, float(dia))
        for seg, dia, ln in zip(s.segments, s.diameters.tolist(), sl.tolist())
    ]
    diam = np.r_[h.diameters, s.diameters]
    stats = {
        "n_paths": len(paths),
        "n_holes": len(h),
        "n_slots": len(s),
        "n_tools": int(len(np.unique(np.round(diam, 4)))),
        "tools_mm": sorted({round(float(x), 4) for x in diam}),
        "slot_length_mm": total_length(paths[len(h):]),
    }
    return Toolpaths(paths, stats)


def board_shape(layer) -> tuple[shapely.Geometry, dict]:
    """The board as a polygon from an outline layer: draws chained into closed loops (nested loops
    alternate board / cut-out, even-odd), or the exteriors of its regions.

    Returns (board, figures): open ends and dangling draws are counted, not guessed at.
    """
    info = {"n_loops": 0, "n_open_pieces": 0, "from": "none"}
    d = layer.draws
    loops = np.zeros(0, dtype=object)
    if len(d):
        seg = np.asarray(d.segments, dtype=float)
        lines = shapely.linestrings(seg.reshape(-1, 2), indices=np.repeat(np.arange(len(seg)), 2))
        lines = lines[shapely.length(lines) > 0]
        # snap to a fine grid so ends that CAD rounded apart meet, then node and polygonize
        lines = shapely.set_precision(lines, SNAP_MM)
        lines = lines[~shapely.is_empty(lines)]
        noded = shapely.node(shapely.multilinestrings(lines)) if len(lines) else shapely.MultiLineString()
        faces, cuts, dangles, invalid = shapely.polygonize_full(shapely.get_parts(noded))
        faces = shapely.get_parts(faces)
        loops = shapely.get_exterior_ring(faces) if len(faces) else loops
        info["n_open_pieces"] = int(len(shapely.get_parts(dangles)) + len(shapely.get_parts(cuts))
                                    + len(shapely.get_parts(invalid)))
        info["from"] = "draws"
    board = shapely.Polygon()
    if len(loops):
        # even-odd over face exteriors: a face inside another is a cut-out of it
        polys = shapely.polygons(loops)
        board = polys[0]
        for p in polys[1:]:
            board = board.symmetric_difference(p)
        info["n_loops"] = int(len(loops))
    elif not layer.pads.is_empty:
        ext = shapely.get_exterior_ring(shapely.get_parts(layer.pads))
        board = shapely.union_all(shapely.polygons(ext))
        info["n_loops"] = int(len(ext))
        info["from"] = "regions"
    elif not layer.dark.is_empty:
        ext = shapely.get_exterior_ring(shapely.get_parts(layer.dark))
        board = shapely.union_all(shapely.polygons(ext))
        info["n_loops"] = int(len(ext))
        info["from"] = "dark"
    return board, info


def outline_paths(layer, tool_diameter_mm: float) -> Toolpaths:
    """Closed cuts around the board (outside by the tool radius) and inside its cut-outs.

    Loops are oriented by shapely's orient: the outside cut counter-clockwise, cut-outs clockwise.
    A cut-out smaller than the tool vanishes from the offset and is counted in
    ``n_cutouts_too_small``.
    """
    t0 = time.perf_counter()
    r = float(tool_diameter_mm) / 2
    if r <= 0:
        raise ValueError("tool diameter must be positive")
    board, info = board_shape(layer)
    paths: list[Path] = []
    n_holes_in = int(shapely.get_num_interior_rings(shapely.get_parts(board)).sum()) if not board.is_empty else 0
    n_holes_out = 0
    if not board.is_empty:
        cut = shapely.orient_polygons(shapely.buffer(board, r, quad_segs=QUAD_SEGS))
        n_holes_out = int(shapely.get_num_interior_rings(shapely.get_parts(cut)).sum())
        paths = paths_from_lines(rings_of([cut]), "outline", f"{source_name(layer)} board edge", closed=True)
    stats = {
        "tool_diameter_mm": 2 * r,
        "n_paths": len(paths),
        "board_mm2": float(board.area),
        "board_bounds_mm": [float(v) for v in board.bounds] if not board.is_empty else None,
        "n_cutouts": n_holes_in,
        "n_cutouts_too_small": max(n_holes_in - n_holes_out, 0),
        "outline_length_mm": total_length(paths),
        "time_s": round(time.perf_counter() - t0, 4),
        **info,
    }
    return Toolpaths(paths, stats)
