"""Isolation milling, as pcb2gcode and FlatCAM do it: buffer the copper by the tool radius and
follow the outlines (exteriors and interiors); further passes step outwards by
d * (1 - overlap), so pass k runs at r + k * d * (1 - overlap) from the copper.
"""

from __future__ import annotations

import time

import shapely

from .paths import Toolpaths, paths_from_lines, rings_of, source_name, total_length

QUAD_SEGS = 16  # a cutter's path around a pad: 64 segments per circle
SIMPLIFY_MM = 1e-3  # drop offset vertices within 1 um of the path


def isolation_paths(layer, tool_diameter_mm: float, passes: int = 1, overlap: float = 0.5) -> Toolpaths:
    """Closed isolation loops around ``layer.dark``, pass 0 (nearest the copper) first.

    Loops are oriented exterior counter-clockwise, interiors clockwise (shapely's orient).
    ``stats["n_merged"]`` counts copper islands that the tool cannot separate (their gap is
    narrower than the tool, so one loop goes round several of them).
    """
    d = float(tool_diameter_mm)
    if d <= 0:
        raise ValueError("tool diameter must be positive")
    if passes < 1:
        raise ValueError("passes must be at least 1")
    if not 0 <= overlap < 1:
        raise ValueError("overlap must be in [0, 1)")
    t0 = time.perf_counter()
    name = source_name(layer)
    r = d / 2
    step = d * (1 - overlap)
    copper = layer.dark
    islands = shapely.get_parts(copper)
    n_islands = int((~shapely.is_empty(islands)).sum()) if not copper.is_empty else 0
    paths, per_pass = [], []
    n_first = 0
    if n_islands:
        # buffer each island (vectorised) and union once: cheaper than buffering the whole
        # layer; later passes grow the union (r + k*step from the copper, by composition)
        area = shapely.union_all(shapely.buffer(islands, r, quad_segs=QUAD_SEGS))
        n_first = len(shapely.get_parts(area))
        for k in range(passes):
            if k:
                area = shapely.buffer(area, step, quad_segs=QUAD_SEGS)
            ring = rings_of([shapely.orient_polygons(area)])
            ring = shapely.simplify(ring, SIMPLIFY_MM, preserve_topology=False)
            src = f"{name} isolation pass {k + 1} at {r + k * step:.3f} mm"
            new = paths_from_lines(ring, "isolate", src, closed=True)
            per_pass.append(len(new))
            paths += new
    stats = {
        "tool_diameter_mm": d,
        "passes": int(passes),
        "overlap": float(overlap),
        "pass_offsets_mm": [round(r + k * step, 6) for k in range(passes)],
        "n_paths": len(paths),
        "n_paths_per_pass": per_pass,
        "n_copper_islands": n_islands,
        "n_merged": max(n_islands - n_first, 0),
        "isolation_length_mm": total_length(paths),
        "time_s": round(time.perf_counter() - t0, 4),
    }
    return Toolpaths(paths, stats)
