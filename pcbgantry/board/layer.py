"""The plain values the board readers produce: a Layer per input file, in mm, file coordinates.

A Gerber layer holds shapely geometry of its dark area (dark minus clear, applied in file order)
and, separately, the centrelines of its draws with their widths (needed to follow traces). An
Excellon layer holds drill hits and routed slots. G-code is not a layer: see ``board.gcode``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

KINDS = ("gerber", "excellon", "gcode")
ROLES = ("copper_top", "copper_bottom", "outline", "drill", "other")


@dataclass
class Draws:
    """Centreline segments of the draws (D01 with a stroking aperture), arcs already flattened.

    ``segments[i] = [[x0, y0], [x1, y1]]`` in mm; ``widths[i]`` the aperture width (a circle's
    diameter, a rectangle's smaller side); ``dark[i]`` the polarity; ``lines[i]`` the source line
    in the file (0 when the backend does not say). Consecutive segments of one stroke share end
    points exactly, so toolpaths can chain them into polylines.
    """

    segments: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 2)))
    widths: np.ndarray = field(default_factory=lambda: np.zeros(0))
    dark: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    lines: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def __len__(self) -> int:
        return len(self.widths)


@dataclass
class Holes:
    """Drill hits: centres (N, 2) mm, diameters (N,) mm, source lines (N,)."""

    xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    diameters: np.ndarray = field(default_factory=lambda: np.zeros(0))
    lines: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def __len__(self) -> int:
        return len(self.diameters)


@dataclass
class Slots:
    """Routed slots (G85, or G00/G01 in route mode): (N, 2, 2) ends in mm, diameters, source lines."""

    segments: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 2)))
    diameters: np.ndarray = field(default_factory=lambda: np.zeros(0))
    lines: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def __len__(self) -> int:
        return len(self.diameters)


@dataclass
class Layer:
    path: str
    kind: str  # gerber | excellon
    role: str  # one of ROLES
    units: str  # the file's own units: "mm" or "inch" (values here are always mm)
    dark: BaseGeometry = field(default_factory=shapely.Polygon)  # dark area, mm
    pads: BaseGeometry = field(default_factory=shapely.Polygon)  # dark area of flashes and regions
    draws: Draws = field(default_factory=Draws)
    n_draws: int = 0
    n_flashes: int = 0
    n_regions: int = 0
    holes: Holes = field(default_factory=Holes)
    slots: Slots = field(default_factory=Slots)
    backend: str = ""
    warnings: list[str] = field(default_factory=list)

    @property
    def bounds_mm(self) -> tuple[float, float, float, float] | None:
        """[xmin, ymin, xmax, ymax] of everything on the layer, or None when it is empty."""
        boxes = []
        if not self.dark.is_empty:
            boxes.append(self.dark.bounds)
        if len(self.draws):
            s = self.draws.segments.reshape(-1, 2)
            w = self.draws.widths.max() / 2
            boxes.append((s[:, 0].min() - w, s[:, 1].min() - w, s[:, 0].max() + w, s[:, 1].max() + w))
        if len(self.holes):
            r = self.holes.diameters / 2
            xy = self.holes.xy
            boxes.append(((xy[:, 0] - r).min(), (xy[:, 1] - r).min(), (xy[:, 0] + r).max(), (xy[:, 1] + r).max()))
        if len(self.slots):
            s = self.slots.segments.reshape(-1, 2)
            r = self.slots.diameters.max() / 2
            boxes.append((s[:, 0].min() - r, s[:, 1].min() - r, s[:, 0].max() + r, s[:, 1].max() + r))
        if not boxes:
            return None
        b = np.array(boxes)
        return (float(b[:, 0].min()), float(b[:, 1].min()), float(b[:, 2].max()), float(b[:, 3].max()))

    @property
    def is_empty(self) -> bool:
        return self.bounds_mm is None
