"""The plain values the board readers produce: a Layer per input file, in mm, file coordinates.

A Gerber layer holds the primitives of its dark area in polarity runs, as recipes made a chunk at
a time (``board.primitives``; their union, dark minus clear in file order, is computed when first
asked for), its pad area, and, separately, the
centrelines of its draws with their widths (needed to follow traces). An
Excellon layer holds drill hits and routed slots. G-code is not a layer: see ``board.gcode``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from .canvas import paint_runs
from .primitives import Primitives, as_primitives, joint_bounds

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


def _one_run(g: BaseGeometry | None) -> tuple:
    """The runs of a dark area given whole: one dark run of it, none when it is empty."""
    if g is None or g.is_empty:
        return ()
    return ((True, Primitives.of([g])),)


@dataclass(init=False, eq=False)
class Layer:
    """One board file's content in mm.

    A Gerber layer's dark area is kept as what the reader drew: ``dark_runs``, a tuple of
    ``(is_dark, primitives)`` in file order (``primitives`` a ``board.primitives.Primitives``:
    the run's flashes, buffered strokes and regions as recipes, made a chunk at a time;
    ``np.asarray(primitives, dtype=object)`` gives them all as polygons); painting the runs in order (dark filled,
    clear erased) gives the dark area. ``dark``, their union, is computed on first access and
    cached (it is the dearest part of a read, and printing does not need it); ``bounds_mm`` and
    ``is_empty`` do not need it unless a run is clear. ``Layer(..., dark=geom)`` still works
    (one dark run of ``geom``). ``pads`` (flashes and regions, clear runs applied) is eager.
    """

    path: str
    kind: str  # gerber | excellon
    role: str  # one of ROLES
    units: str  # the file's own units: "mm" or "inch" (values here are always mm)
    pads: BaseGeometry  # dark area of flashes and regions
    draws: Draws
    n_draws: int
    n_flashes: int
    n_regions: int
    holes: Holes
    slots: Slots
    backend: str
    warnings: list[str]
    dark_runs: tuple = field(repr=False)

    def __init__(self, path: str, kind: str, role: str, units: str, dark: BaseGeometry | None = None,
                 pads: BaseGeometry | None = None, draws: Draws | None = None, n_draws: int = 0,
                 n_flashes: int = 0, n_regions: int = 0, holes: Holes | None = None,
                 slots: Slots | None = None, backend: str = "", warnings: list[str] | None = None,
                 *, dark_runs: tuple | None = None, unions: dict | None = None):
        """``dark`` and/or ``dark_runs`` (when both, they must agree; neither: empty). ``unions``
        maps indices of ``dark_runs`` to their runs' unions already computed (the reader's
        clear runs), reused when ``dark`` is computed."""
        self.path, self.kind, self.role, self.units = path, kind, role, units
        self.pads = shapely.Polygon() if pads is None else pads
        self.draws = Draws() if draws is None else draws
        self.n_draws, self.n_flashes, self.n_regions = n_draws, n_flashes, n_regions
        self.holes = Holes() if holes is None else holes
        self.slots = Slots() if slots is None else slots
        self.backend = backend
        self.warnings = [] if warnings is None else warnings
        if dark_runs is None:
            dark = shapely.Polygon() if dark is None else dark
            dark_runs = _one_run(dark)
        self.dark_runs = tuple((bool(d), as_primitives(g)) for d, g in dark_runs)
        self._dark = dark  # the union, once known
        self._unions = unions or None
        self._box: tuple | None = None  # (box or None,) of the dark area, once known

    @property
    def dark(self) -> BaseGeometry:
        """The dark area (dark runs minus clear runs in file order), computed on first use."""
        g = self._dark
        if g is None:
            g = self._dark = paint_runs(self.dark_runs, self._unions)
            self._unions = None  # only needed for this
        return g

    @dark.setter
    def dark(self, g: BaseGeometry) -> None:
        self._dark, self.dark_runs, self._unions, self._box = g, _one_run(g), None, None

    @property
    def has_clear(self) -> bool:
        return any(not d for d, _ in self.dark_runs)

    def _dark_box(self) -> tuple | None:
        """Bounds of the dark area, or None when it is empty. Without clear runs they are the
        primitives' bounds (a union neither adds nor takes away extreme points), so the union is
        not needed."""
        if self._box is None:
            if self._dark is not None or self.has_clear:
                g = self.dark
                box = None if g.is_empty else tuple(float(v) for v in g.bounds)
            elif self.dark_runs:
                b = joint_bounds(as_primitives(g).bounds for _, g in self.dark_runs)
                box = None if np.isnan(b).any() else tuple(float(v) for v in b)
            else:
                box = None
            self._box = (box,)
        return self._box[0]

    @property
    def bounds_mm(self) -> tuple[float, float, float, float] | None:
        """[xmin, ymin, xmax, ymax] of everything on the layer, or None when it is empty."""
        boxes = []
        box = self._dark_box()
        if box is not None:
            boxes.append(box)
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
