"""What toolpaths produce: ordered polylines with an operation, and helpers shared by the stages.

A ``Path`` is one tool-down stretch: the pen or cutter goes down at ``coords[0]``, follows the
polyline and lifts at ``coords[-1]``. A closed loop carries its closing vertex explicitly
(``coords[-1] == coords[0]``), so following the coordinates draws the whole loop; ordering may
rotate where it starts. A drill hit is a single point.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import shapely

OPS = ("print", "isolate", "outline", "drill")


@dataclass
class Path:
    coords: np.ndarray  # (n, 2) mm, file coordinates; (1, 2) for a drill hit
    op: str  # "print" | "isolate" | "outline" | "drill"
    source: str  # what it came from, e.g. "F_Cu.gbr:123 trace" or "pad fill"
    closed: bool = False  # a closed loop (the start may be rotated by ordering)
    tool_mm: float = 0.0  # drill or slot diameter for op "drill"; 0 when the caller's tool applies

    @property
    def length_mm(self) -> float:
        if len(self.coords) < 2:
            return 0.0
        return float(np.hypot(*np.diff(self.coords, axis=0).T).sum())


@dataclass
class Toolpaths:
    paths: list[Path]
    stats: dict = field(default_factory=dict)  # JSON-ready figures
    # figures measured on request (e.g. print coverage): a function returning more stats, which
    # the caller may run while it goes on with the paths
    measure: Callable[[], dict] | None = None

    def __len__(self) -> int:
        return len(self.paths)

    @property
    def length_mm(self) -> float:
        return total_length(self.paths)


def total_length(paths: list[Path]) -> float:
    """Tool-down length of all paths, mm."""
    if not paths:
        return 0.0
    c = [p.coords for p in paths if len(p.coords) > 1]
    if not c:
        return 0.0
    xy = np.concatenate(c)
    d = np.diff(xy, axis=0)
    d = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])  # (np.hypot is several times slower)
    # drop the jumps between one path's end and the next path's start
    ends = np.cumsum([len(a) for a in c])[:-1] - 1
    d[ends] = 0.0
    return float(d.sum())


def source_name(layer) -> str:
    return os.path.basename(layer.path) if getattr(layer, "path", "") else "layer"


def where(name: str, line: int) -> str:
    return f"{name}:{int(line)}" if line else name


def rings_of(geoms) -> np.ndarray:
    """All rings (exteriors and interiors) of the polygons in ``geoms``, as an array of LinearRings."""
    g = np.asarray(geoms, dtype=object).ravel()
    if len(g) == 0:
        return np.zeros(0, dtype=object)
    parts = shapely.get_parts(g)
    parts = parts[shapely.get_type_id(parts) == 3]  # polygons only; a buffer can leave nothing else
    parts = parts[~shapely.is_empty(parts)]
    if len(parts) == 0:
        return np.zeros(0, dtype=object)
    return shapely.get_rings(parts)


def paths_from_lines(lines, op: str, sources, closed: bool | None = None) -> list[Path]:
    """One Path per linestring/ring in ``lines``; ``sources`` a string or one per line.

    ``closed=None`` takes it from the geometry (a ring, or a line ending where it starts).
    """
    lines = np.asarray(lines, dtype=object).ravel()
    if len(lines) == 0:
        return []
    xy, idx = shapely.get_coordinates(lines, return_index=True)
    if len(xy) == 0:
        return []
    counts = np.bincount(idx, minlength=len(lines))
    ends = np.cumsum(counts)
    starts = ends - counts
    if closed is None:
        x, y = xy[:, 0], xy[:, 1]
        a, b = starts.clip(max=len(xy) - 1), (ends - 1).clip(min=0)
        flags = (counts > 2) & (x[a] == x[b]) & (y[a] == y[b])
    else:
        flags = np.full(len(lines), closed)
    if isinstance(sources, str):
        sources = [sources] * len(lines)
    # slices of one array (np.split costs several times more per piece)
    return [
        Path(xy[s:e], op, src, f) for s, e, src, f in zip(starts.tolist(), ends.tolist(), sources, flags.tolist())
        if e - s >= 2
    ]


def as_lines(paths: list[Path]) -> np.ndarray:
    """The paths as shapely linestrings (a single point becomes a zero-length line)."""
    if not paths:
        return np.zeros(0, dtype=object)
    coords = [p.coords if len(p.coords) > 1 else np.repeat(p.coords, 2, axis=0) for p in paths]
    idx = np.repeat(np.arange(len(coords)), [len(c) for c in coords])
    return shapely.linestrings(np.concatenate(coords), indices=idx)
