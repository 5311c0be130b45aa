"""A polarity run's primitives kept as recipes and made a chunk at a time.

A big copper layer has hundreds of thousands of primitives (flashes, buffered strokes, regions)
of tens of vertices each: held as shapely geometries they take several times the memory of the
file (GEOS keeps 24 bytes a vertex and about 300 a polygon). A run keeps instead what makes them:
each aperture's template and its flash positions, each stroke's centreline and radius, the
regions themselves. Whoever paints the run (the pad area, the dark area, the coverage raster)
asks for ``chunks()``: the primitives of ``CHUNK`` items at a time, spatially compact (each
piece's items in strips across the board, snaking), so a chunk's union meets only its
neighbourhood of what was painted before it. ``np.asarray(run, dtype=object)`` still gives all
of them at once.
"""

from __future__ import annotations

import functools
import math
from typing import Callable, Iterator

import numpy as np
import shapely

# A run of at most WHOLE primitives is made and unioned in one piece, as it always was (the same
# polygons, vertex for vertex); a bigger one CHUNK at a time.
WHOLE = 20_000
CHUNK = 2_000  # primitives made (and unioned) at once: peak memory grows with it (10 MB copper: 2,000 297 MB, 5,000 356 MB, 20,000 601 MB), time does not

_NO_BOX = np.full(4, np.nan)


def spatial_order(xy: np.ndarray, chunk: int = CHUNK) -> np.ndarray | None:
    """An order of the points ``xy`` (k, 2) in which runs of ``chunk`` consecutive points are
    compact: strips across x, about ``chunk`` points by as many strips deep, each strip walked
    in y (alternately up and down). None (file order) for a piece made whole (WHOLE)."""
    k = len(xy)
    if k <= WHOLE:
        return None
    x = xy[:, 0]
    x0, x1 = float(x.min()), float(x.max())
    n_strips = max(1, int(round(math.sqrt(k / chunk))))
    w = (x1 - x0) / n_strips
    if not w > 0:
        return np.argsort(xy[:, 1], kind="stable")
    strip = np.minimum(((x - x0) / w).astype(np.int64), n_strips - 1)
    y = np.where(strip % 2 == 0, xy[:, 1], -xy[:, 1])
    return np.lexsort((y, strip))


def take(geoms: np.ndarray, i: np.ndarray) -> np.ndarray:
    """``geoms[i]``: the recipe of primitives held as they are (regions, a given area)."""
    return geoms[i]


class _Piece:
    """``n`` primitives made by ``make(index)`` (an int array into the piece's items), with
    their joint bounds."""

    def __init__(self, make: Callable[[np.ndarray], np.ndarray], n: int, bounds, order: np.ndarray | None,
                 exact: bool):
        self.make, self.n, self._box = make, n, np.asarray(bounds, dtype=float)
        self.order = np.arange(n) if order is None else order
        # a box from the recipe is exact for moved templates, hulls and regions (adding an offset
        # to every vertex keeps their minimum); a stroke's (centreline and radius) holds its
        # polygon within the chord tolerance: a small piece of strokes is made once for the
        # exact box and kept, a big one keeps the recipe's box
        self._exact = exact or n > WHOLE
        self._made: np.ndarray | None = None

    @property
    def bounds(self) -> np.ndarray:
        if not self._exact:
            self._made = self.make(self.order)
            self._box, self._exact = shapely.total_bounds(self._made), True
        return self._box

    def all(self) -> np.ndarray:
        return self._made if self._made is not None else self.make(self.order)

    def chunks(self, size: int) -> Iterator[np.ndarray]:
        if self._made is not None:
            yield from (self._made[a:a + size] for a in range(0, self.n, size))
            return
        for a in range(0, self.n, size):
            yield self.make(self.order[a:a + size])


class Primitives:
    """One polarity run's primitives as recipes: its pads (flashes and regions) first, then
    its strokes, as the builder adds them. ``len`` is their number, ``n_pads`` the pads',
    ``bounds`` their joint box (NaN when there are none)."""

    def __init__(self):
        self._pads: list[_Piece] = []
        self._strokes: list[_Piece] = []

    @classmethod
    def of(cls, geoms) -> "Primitives":
        """Primitives that are the geometries given (a run built by hand, or a whole dark area)."""
        g = np.asarray(geoms, dtype=object).reshape(-1)
        p = cls()
        if len(g):
            p.add_pads(functools.partial(take, g), len(g), shapely.total_bounds(g))
        return p

    def add_pads(self, make, n: int, bounds, order=None) -> None:
        """``n`` pads made by ``make(index)``; ``bounds`` their exact joint box."""
        if n:
            self._pads.append(_Piece(make, n, bounds, order, exact=True))

    def add_strokes(self, make, n: int, bounds, order=None, exact: bool = True) -> None:
        """``n`` strokes made by ``make(index)``; ``bounds`` their joint box, exact or (not
        ``exact``) holding them."""
        if n:
            self._strokes.append(_Piece(make, n, bounds, order, exact))

    def __len__(self) -> int:
        return self.n_pads + sum(p.n for p in self._strokes)

    @property
    def n_pads(self) -> int:
        return sum(p.n for p in self._pads)

    @property
    def has_strokes(self) -> bool:
        return bool(self._strokes)

    @property
    def bounds(self) -> np.ndarray:
        return joint_bounds(p.bounds for p in self._pads + self._strokes)

    def chunks(self, size: int = CHUNK, pads_only: bool = False) -> Iterator[np.ndarray]:
        """The primitives, ``size`` at a time (object arrays of Polygon/MultiPolygon); a run of
        at most WHOLE of them in one array, pads first, as it always was unioned."""
        pieces = self._pads if pads_only else self._pads + self._strokes
        if sum(p.n for p in pieces) <= WHOLE:
            if pieces:
                yield np.concatenate([p.all() for p in pieces])
            return
        for piece in pieces:
            yield from piece.chunks(size)

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        parts = list(self.chunks(max(len(self), 1)))
        out = np.empty(sum(len(p) for p in parts), dtype=object)
        if parts:
            out[:] = np.concatenate(parts)
        return out


def as_primitives(geoms) -> Primitives:
    """``geoms`` if it is Primitives, else Primitives of the geometries given."""
    return geoms if isinstance(geoms, Primitives) else Primitives.of(geoms)


def joint_bounds(boxes) -> np.ndarray:
    """The box of boxes (k, 4), NaN ones left out; NaN when none is left."""
    b = np.asarray(list(boxes), dtype=float).reshape(-1, 4)
    b = b[np.isfinite(b).all(axis=1)]
    if not len(b):
        return _NO_BOX.copy()
    return np.array([b[:, 0].min(), b[:, 1].min(), b[:, 2].max(), b[:, 3].max()])
