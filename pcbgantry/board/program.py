"""A G-code program as the reader hands it on: a motion table in mm (``Program``) and its row kinds."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

RAPID, LINE, ARC_CW, ARC_CCW, DWELL = range(5)
KIND_NAMES = ("rapid", "line", "arc_cw", "arc_ccw", "dwell")
FULL_CIRCLE_TOL_MM = 1e-9  # an arc whose end is this close to its start is a full circle



@dataclass
class Program:
    """A G-code program as a motion table, all in mm, seconds and absolute work coordinates.

    Row ``i`` goes from ``start[i]`` to ``end[i]``; ``start[i] == end[i-1]``. Arc rows (ARC_CW,
    ARC_CCW, plane XY) have their centre in ``centre``; Z may change along an arc (helix).
    A coordinate is NaN while the program has not given that axis yet (where the tool is).
    """

    path: str
    units: str  # the file's units: "mm" or "inch" (G21/G20; mm when unset)
    kind: np.ndarray  # (N,) int8, RAPID..DWELL
    start: np.ndarray  # (N,3) mm
    end: np.ndarray  # (N,3) mm
    centre: np.ndarray  # (N,2) mm, nan for non-arcs
    feed: np.ndarray  # (N,) mm/s, nan for rapids and dwells
    dwell: np.ndarray  # (N,) s for DWELL rows, 0 elsewhere
    line: np.ndarray  # (N,) int, source line (1-based)
    drill: np.ndarray  # (N,) bool, feed stroke of a canned drill cycle
    n_lines: int
    warnings: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.kind)

    def sweep(self) -> np.ndarray:
        """Signed sweep angle of each arc row in radians (CCW positive), nan for other rows.

        A full circle (end equals start within 1e-9 mm) sweeps 2*pi.
        """
        out = np.full(len(self.kind), np.nan)
        arc = (self.kind == ARC_CW) | (self.kind == ARC_CCW)
        if not arc.any():
            return out
        c = self.centre[arc]
        a = self.start[arc, :2] - c
        b = self.end[arc, :2] - c
        # atan2 of cross and dot stays accurate for tiny angles on huge radii
        ang = np.arctan2(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0], (a * b).sum(axis=1))
        ccw = self.kind[arc] == ARC_CCW
        ang = np.where(ccw, np.mod(ang, 2 * np.pi), -np.mod(-ang, 2 * np.pi))
        closed = np.hypot(*(self.end[arc, :2] - self.start[arc, :2]).T) <= FULL_CIRCLE_TOL_MM
        ang = np.where(closed, np.where(ccw, 2 * np.pi, -2 * np.pi), ang)
        out[arc] = ang
        return out

    def radius(self) -> np.ndarray:
        """Arc radius of each arc row (mean of start and end radius), nan for other rows."""
        r0 = np.hypot(*(self.start[:, :2] - self.centre).T)
        r1 = np.hypot(*(self.end[:, :2] - self.centre).T)
        return (r0 + r1) / 2

    def lengths(self) -> np.ndarray:
        """Path length of each row in mm; arcs exact, including the Z of a helix. NaN for a row
        from where the tool is to a given coordinate (an axis unknown at its start, known at its
        end); an axis unknown at both ends does not move."""
        d = self.end - self.start
        d[np.isnan(self.start) & np.isnan(self.end)] = 0.0
        out = np.sqrt((d * d).sum(axis=1))
        arc = (self.kind == ARC_CW) | (self.kind == ARC_CCW)
        if arc.any():
            planar = self.radius()[arc] * np.abs(self.sweep()[arc])
            out[arc] = np.hypot(planar, d[arc, 2])
        out[self.kind == DWELL] = 0.0
        return out

    def _bounds(self, rows: np.ndarray) -> tuple[float, ...] | None:
        if not rows.any():
            return None
        pts = [self.start[rows], self.end[rows]]
        arc = rows & ((self.kind == ARC_CW) | (self.kind == ARC_CCW))
        if arc.any():
            # an arc reaches past its ends where it crosses an axis direction of its centre
            c = self.centre[arc]
            r = self.radius()[arc]
            s = self.sweep()[arc]
            a0 = np.arctan2(self.start[arc, 1] - c[:, 1], self.start[arc, 0] - c[:, 0])
            z = np.minimum(self.start[arc, 2], self.end[arc, 2])
            for k in range(4):
                q = k * np.pi / 2
                into = np.where(s >= 0, np.mod(q - a0, 2 * np.pi), np.mod(a0 - q, 2 * np.pi))
                hit = into <= np.abs(s)
                if hit.any():
                    p = np.column_stack([c[hit, 0] + r[hit] * math.cos(q), c[hit, 1] + r[hit] * math.sin(q), z[hit]])
                    pts.append(p)
        p = np.concatenate(pts)
        # over the known coordinates; None when X or Y is never given, Z NaN when Z is never given
        lo, hi = np.fmin.reduce(p, axis=0), np.fmax.reduce(p, axis=0)
        if np.isnan(lo[:2]).any():
            return None
        return (float(lo[0]), float(lo[1]), float(lo[2]), float(hi[0]), float(hi[1]), float(hi[2]))

    @property
    def bounds_mm(self) -> tuple[float, ...] | None:
        """(xmin, ymin, zmin, xmax, ymax, zmax) of all motion incl. rapids and arc bulges, over the
        coordinates the program gives (not where the tool is before it gives them), or None."""
        return self._bounds(self.kind != DWELL)

    @property
    def feed_bounds_mm(self) -> tuple[float, ...] | None:
        """As ``bounds_mm`` but over feed moves (lines and arcs) only: where the tool works."""
        return self._bounds((self.kind == LINE) | (self.kind == ARC_CW) | (self.kind == ARC_CCW))

    def feed_length(self) -> float:
        """Total length of feed moves (lines and arcs) in mm, of those whose length is known."""
        feedrows = (self.kind == LINE) | (self.kind == ARC_CW) | (self.kind == ARC_CCW)
        return float(np.nansum(self.lengths()[feedrows]))
