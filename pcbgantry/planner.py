"""Timing a move table: limits per move, junction speeds, backward and forward passes.

``plan_moves(moves, machine)`` gives every move its entry, peak and exit speed and its profile
(``profile.py``, the paper's blended triangle, section 5, with a cruise and entry/exit speeds),
and every move its start time. Two modes:

* ``rest``: every move starts and ends at rest, as in the paper.
* ``lookahead`` (default): each junction gets the largest speed its corner allows (GRBL's
  junction deviation, v^2 = a delta sin(theta/2) / (1 - sin(theta/2)), with Klipper's cap that
  the corner circle touches neither move beyond its midpoint, v^2 <= L a tan(theta/2) / 2), then
  a backward pass (each move can stop, or reach the next junction speed) and a forward pass (each
  move can reach its exit speed from its entry speed).

Per move, with unit direction u (machine X, Y, Z): the speed limit is
min(feed, min_i v_i / |u_i|, sqrt(a r) on arcs) and the path acceleration a = min_i a_i / |u_i|,
so no axis passes its limits (Z-only moves get Z's limits this way). Junctions where the move
kind changes (print -> retract, travel -> plunge, ...) and both sides of a DWELL row are stops.

The passes are recurrences ``e_i^2 = min(cap_i^2, e_{i+1}^2 + 2 a_i L_i)``; unrolled,
``e_i^2 = min_{k >= i} (cap_k^2 + 2 S_k) - 2 S_i`` with the prefix sums S_k = sum_{j<k} a_j L_j:
a reversed cumulative minimum, no loop per move. The forward pass is
``x_i^2 = 2 S_i + min_{k <= i} (e_k^2 - 2 S_k)``. They run in extended precision (numpy
longdouble) so a short move deep in a long program keeps its own a L to ~1e-12 relative.

Bad input (decided here, tested in tests/test_planner.py):
* non-finite coordinates, a feed that is NaN, zero or negative (an infinite feed means "axis
  limits only"), a non-positive arc radius, a negative or NaN dwell, a DWELL row that moves:
  InputError naming the move's source (``moves.source_of(i)``) as its path;
* non-positive or non-finite axis limits, a negative jerk limit, an explicit negative/NaN
  ``blend_s`` or ``junction_deviation_mm``, a non-positive ``jerk_mm_s3``: InputError;
* a blend longer than a move allows is clamped per move (``profile.py``: the largest half-blend
  the move has room for; the plan's ``blend`` column says what each move got);
* moves of length <= ZERO_LENGTH_MM (1e-9 mm, far below a microstep) that are not DWELL rows are
  dropped and counted (``Plan.n_dropped_zero_length``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import profile as prof
from .errors import InputError
from .movetable import DWELL, KIND_NAMES, Moves

ZERO_LENGTH_MM = 1e-9
DEFAULT_JUNCTION_DEVIATION_MM = 0.01  # GRBL's default
MODES = ("lookahead", "rest")

TABLE_COLUMNS = ("index", "kind", "t_start_s", "duration_s", "length_mm", "v_entry_mm_s",
                 "v_peak_mm_s", "v_exit_mm_s", "a_mm_s2", "v_limit_mm_s", "blend_s")


@dataclass
class Plan:
    """A timed move table (N kept moves; mm, s). Arrays of shape (N,) unless noted.

    ``index`` is each move's row in the input Moves; ``u`` (N, 3) its unit direction (0 for
    DWELL rows); ``blend`` the blend half-width it got (mean of the up and down halves, s);
    ``blend_asked`` the half-width asked for; ``junction_cap`` (N + 1,) the speed cap of each
    junction (0 = program start, N = end) before the passes; ``profile`` the full profile.
    """

    index: np.ndarray
    kind: np.ndarray
    start: np.ndarray
    end: np.ndarray
    u: np.ndarray
    t_start: np.ndarray
    duration: np.ndarray
    length: np.ndarray
    v_entry: np.ndarray
    v_peak: np.ndarray
    v_exit: np.ndarray
    a: np.ndarray
    v_limit: np.ndarray
    blend: np.ndarray
    blend_asked: np.ndarray
    junction_cap: np.ndarray
    profile: prof.Profile
    mode: str = "lookahead"
    n_dropped_zero_length: int = 0
    source: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int32))
    sources: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.index)

    @property
    def cycle_time(self) -> float:
        """Total planned time (s): the exact sum of the moves' closed-form durations."""
        return float(self.t_start[-1] + self.duration[-1]) if len(self) else 0.0

    @property
    def t_end(self) -> np.ndarray:
        return self.t_start + self.duration

    def table(self) -> dict[str, np.ndarray]:
        """Columns for plan.csv, in the order of ``TABLE_COLUMNS`` (kind as its name)."""
        return {
            "index": self.index,
            "kind": np.asarray(KIND_NAMES, dtype=object)[self.kind.astype(np.intp)],
            "t_start_s": self.t_start,
            "duration_s": self.duration,
            "length_mm": self.length,
            "v_entry_mm_s": self.v_entry,
            "v_peak_mm_s": self.v_peak,
            "v_exit_mm_s": self.v_exit,
            "a_mm_s2": self.a,
            "v_limit_mm_s": self.v_limit,
            "blend_s": self.blend,
        }

    def csv_text(self) -> str:
        """``table()`` as CSV text (plan.csv)."""
        from .outputs import csv_text

        cols = self.table()
        return csv_text(TABLE_COLUMNS, [cols[c] for c in TABLE_COLUMNS],
                        ["%d", None] + ["%.12g"] * (len(TABLE_COLUMNS) - 2))

    def to_csv(self, path) -> None:
        """Write ``table()`` as CSV (via a temporary name, then os.replace)."""
        from .outputs import write_text_atomic

        write_text_atomic(path, self.csv_text())

    def time_by_kind(self) -> dict[str, float]:
        """Planned time per move kind (s), for the kinds present."""
        t = np.bincount(self.kind.astype(np.intp), weights=self.duration, minlength=len(KIND_NAMES))
        present = np.bincount(self.kind.astype(np.intp), minlength=len(KIND_NAMES)) > 0
        return {KIND_NAMES[k]: float(t[k]) for k in range(len(KIND_NAMES)) if present[k]}

    def source_of(self, i: int) -> str:
        return self.sources[int(self.source[i])] if len(self.sources) else ""


# ----------------------------------------------------------------------------------------------
# Limits per move


def axis_limits(machine):
    """(v_max, a_max, jerk_max) per axis as arrays (mm/s, mm/s^2, mm/s^3; jerk 0 -> inf)."""
    v = np.array([ax.v_max_mm_s for ax in machine.axes], dtype=float)
    a = np.array([ax.a_max_mm_s2 for ax in machine.axes], dtype=float)
    j = np.array([ax.jerk_max_mm_s3 for ax in machine.axes], dtype=float)
    for arr, what in ((v, "v_max_mm_s"), (a, "a_max_mm_s2")):
        for ax, x in zip(machine.axes, arr):
            if not (np.isfinite(x) and x > 0):
                raise InputError(f"machine axis {ax.name}: {what} = {x}: must be a positive finite number")
    for ax, x in zip(machine.axes, j):
        if not (np.isfinite(x) and x >= 0):
            raise InputError(f"machine axis {ax.name}: jerk_max_mm_s3 = {x}: must be finite and >= 0")
    return v, a, np.where(j > 0, j, np.inf)


def project_limit(absu, limit):
    """min_i limit_i / |u_i| for rows of |u| (inf where the move uses no limited axis)."""
    absu = np.asarray(absu, dtype=float)
    lim = np.broadcast_to(np.asarray(limit, dtype=float), absu.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        # the max over the (few) columns, one column at a time (a reduce along a short axis is slow)
        m = absu[:, 0] / lim[:, 0]
        for i in range(1, absu.shape[1]):
            np.maximum(m, absu[:, i] / lim[:, i], out=m)
        return np.divide(1.0, m, out=m)


def _blocks(n, size=None):
    """(lo, hi) row ranges of ``prof.CHUNK`` rows covering range(n)."""
    size = size or prof.CHUNK
    return [(lo, min(lo + size, n)) for lo in range(0, n, size)]


def _first_bad(mask, moves, idx, message):
    i = int(idx[np.flatnonzero(mask)[0]])
    raise InputError(f"move {i}: " + message(i), path=moves.source_of(i) or None)


# ----------------------------------------------------------------------------------------------
# Junctions


def junction_caps_v2(u, a, L, v_limit, kind, junction_deviation_mm):
    """Squared speed caps of the N + 1 junctions of N moves (0 and N are the program's ends).

    Interior junction between moves i-1 and i (GRBL / Klipper junction deviation):
    cos(theta) = -u_{i-1} . u_i, R = sin(theta/2) / (1 - sin(theta/2)),
    v^2 <= R delta min(a_{i-1}, a_i), and (Klipper) v^2 <= L a tan(theta/2) / 2 for each move,
    and v <= both moves' speed limits. Kind changes and DWELL rows are stops."""
    n = len(L)
    c2 = np.zeros(n + 1)
    if n < 2:
        return c2
    for lo, hi in _blocks(n - 1):   # junctions lo + 1 .. hi, between moves lo .. hi
        c2[lo + 1:hi + 1] = _junction_block(u[lo:hi + 1], a[lo:hi + 1], L[lo:hi + 1],
                                            v_limit[lo:hi + 1], kind[lo:hi + 1], junction_deviation_mm)
    return c2


def _junction_block(u, a, L, v_limit, kind, junction_deviation_mm):
    up, un = u[:-1], u[1:]
    cos_t = -np.einsum("ij,ij->i", up, un)
    sin_d2 = np.sqrt(np.maximum(0.5 * (1.0 - cos_t), 0.0))
    cos_d2 = np.sqrt(np.maximum(0.5 * (1.0 + cos_t), 0.0))
    one_minus = 1.0 - sin_d2
    cap = np.minimum(v_limit[:-1], v_limit[1:]) ** 2
    corner = (one_minus > 0) & (cos_d2 > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        R = sin_d2 / one_minus
        jd = R * junction_deviation_mm * np.minimum(a[:-1], a[1:])
        quarter_tan = 0.25 * sin_d2 / cos_d2
        cent_p = 2.0 * L[:-1] * a[:-1] * quarter_tan
        cent_n = 2.0 * L[1:] * a[1:] * quarter_tan
        cap = np.where(corner, np.minimum(cap, np.minimum(jd, np.minimum(cent_p, cent_n))), cap)
    stop = (kind[:-1] != kind[1:]) | (kind[:-1] == DWELL) | (kind[1:] == DWELL)
    cap[stop] = 0.0
    return cap


def passes_v2(c2, a, L):
    """Backward then forward pass over squared junction speeds (N + 1 of them), vectorised.

    backward: e_i^2 = min_{k >= i} (c_k^2 + 2 S_k) - 2 S_i   (a reversed cumulative minimum)
    forward:  x_i^2 = 2 S_i + min_{k <= i} (e_k^2 - 2 S_k)   (a cumulative minimum)
    with 2 S_k = sum_{j < k} 2 a_j L_j, each term 2 a_j L_j rounded to float64 (to 1e-16 of
    itself, as exact as a_j and L_j are), the sums, minima and differences in extended precision
    (so S_k - S_i keeps the precision of the terms between i and k however long the program).

    Worked in blocks (carrying the running sum and minima across them), so the temporaries stay
    in the cache; the numbers are those of the whole-array form (the same operations in the same
    order: cumsum and the running minima are sequential anyway)."""
    ld = np.longdouble
    n1 = len(c2)
    S = np.empty(n1, dtype=ld)
    S[0] = 0
    for lo, hi in _blocks(n1 - 1):      # S[lo] is final: prepend it to the block's terms
        blk = S[lo:hi + 1]
        # the terms 2 a L in float64 (as exact as a and L are), summed in extended precision
        blk[1:] = 2.0 * a[lo:hi] * L[lo:hi]
        np.cumsum(blk, out=blk)
    f = np.empty(n1, dtype=ld)          # e - S, e from the backward pass
    carry = ld(np.inf)
    for lo, hi in reversed(_blocks(n1)):
        Sb = S[lo:hi]
        m = np.minimum.accumulate((c2[lo:hi].astype(ld) + Sb)[::-1])[::-1]
        np.minimum(m, carry, out=m)
        carry = m[0]
        m -= Sb                          # e
        np.subtract(m, Sb, out=f[lo:hi])
    out = np.empty(n1)
    carry = ld(np.inf)
    for lo, hi in _blocks(n1):
        m = np.minimum.accumulate(f[lo:hi])
        np.minimum(m, carry, out=m)
        carry = m[-1]
        m += S[lo:hi]                    # x (S + min, addition commutes exactly)
        np.maximum(m, 0, out=m)
        out[lo:hi] = m
    return out


# ----------------------------------------------------------------------------------------------


def _blend_per_move(a, absu, machine, blend_s, jerk_mm_s3, j_axis):
    if blend_s is not None:
        b = float(blend_s)
        if not (np.isfinite(b) and b >= 0):
            raise InputError(f"blend = {blend_s} s: must be finite and >= 0")
        return np.full(len(a), b)
    if jerk_mm_s3 is not None:
        j = np.broadcast_to(np.asarray(jerk_mm_s3, dtype=float), (3,))
        if not np.all(j > 0) or np.any(np.isnan(j)):
            raise InputError(f"jerk = {jerk_mm_s3} mm/s^3: must be positive")
        return prof.blend_from_jerk(a, project_limit(absu, j))
    mb = float(machine.planner.blend_s)
    if np.isfinite(mb) and mb >= 0:
        return np.full(len(a), mb)
    if np.any(np.isfinite(j_axis)):
        return prof.blend_from_jerk(a, project_limit(absu, j_axis))
    return np.full(len(a), prof.DEFAULT_BLEND_S)


def plan_moves(moves: Moves, machine, profile: str = "lookahead", blend_s: float | None = None,
               jerk_mm_s3=None, junction_deviation_mm: float | None = None,
               accel_cap_mm_s2=None) -> Plan:
    """Time ``moves`` on ``machine``; see the module docstring.

    profile: "lookahead" (default) or "rest" (the paper: every move rest to rest).
    blend_s: blend half-width h (s) for every move (0 = pure triangle/trapezoid). Default: the
        machine's ``planner.blend_s`` if >= 0, else h = a / j from the axes' jerk limits if any
        are set, else ``profile.DEFAULT_BLEND_S``.
    jerk_mm_s3: jerk limit per axis (scalar for all three, or three values), projected on each
        move like the other limits; sets h = a / j (overrides the machine, not ``blend_s``).
    junction_deviation_mm: default the machine's ``planner.junction_deviation_mm`` (0.01 mm).
    accel_cap_mm_s2: optional per-move cap (N,) on the path acceleration, e.g. what the motors
        can deliver (``motor_limits``); inf where there is none.
    """
    if profile not in MODES:
        raise ValueError(f"profile {profile!r}: expected one of {MODES}")
    v_ax, a_ax, j_ax = axis_limits(machine)
    jd = machine.planner.junction_deviation_mm if junction_deviation_mm is None else junction_deviation_mm
    jd = float(jd)
    if not (np.isfinite(jd) and jd >= 0):
        raise InputError(f"junction deviation = {jd} mm: must be finite and >= 0")

    n_all = len(moves)
    start = np.asarray(moves.start, dtype=float).reshape(-1, 3)
    end = np.asarray(moves.end, dtype=float).reshape(-1, 3)
    kind = np.asarray(moves.kind).astype(np.int8)
    all_idx = np.arange(n_all)
    if n_all and not (np.isfinite(start).all() and np.isfinite(end).all()):
        bad = ~(np.all(np.isfinite(start), axis=1) & np.all(np.isfinite(end), axis=1))
        _first_bad(bad, moves, all_idx, lambda i: "coordinates must be finite numbers")
    if n_all:
        bad = (kind < 0) | (kind >= len(KIND_NAMES))
        if bad.any():
            _first_bad(bad, moves, all_idx, lambda i: f"unknown move kind {kind[i]}")
    delta = end - start
    L_all = np.sqrt(np.einsum("ij,ij->i", delta, delta))
    is_dwell = kind == DWELL
    dwell_all = np.asarray(moves.dwell, dtype=float) if len(moves.dwell) else np.zeros(n_all)
    if is_dwell.any():
        bad = is_dwell & ~(np.isfinite(dwell_all) & (dwell_all >= 0))
        if bad.any():
            _first_bad(bad, moves, all_idx, lambda i: f"dwell {dwell_all[i]} s: must be finite and >= 0")
        bad = is_dwell & (L_all > ZERO_LENGTH_MM)
        if bad.any():
            _first_bad(bad, moves, all_idx, lambda i: f"a dwell row must not move ({L_all[i]:g} mm)")
    zero = (L_all <= ZERO_LENGTH_MM) & ~is_dwell
    n_dropped = int(np.count_nonzero(zero))
    feed = np.asarray(moves.feed, dtype=float)
    radius = np.asarray(moves.arc_radius, dtype=float) if len(moves.arc_radius) else np.full(n_all, np.inf)
    any_dwell = bool(is_dwell.any())
    if n_dropped:
        keep = np.flatnonzero(~zero)
        kind = kind[keep]
        is_dwell = is_dwell[keep]
        start, end, delta = start[keep], end[keep], delta[keep]
        L_all, dwell_all, feed, radius = L_all[keep], dwell_all[keep], feed[keep], radius[keep]
    else:                  # nothing dropped: no gathers (copies where the plan keeps the array)
        keep = all_idx
        start, end = start.copy(), end.copy()
    if any_dwell:
        L = np.where(is_dwell, 0.0, L_all)
        dwell = np.where(is_dwell, dwell_all, 0.0)
    else:
        L, dwell = L_all, None
    work = ~is_dwell
    bad = work & ~(feed > 0)   # catches NaN too
    if bad.any():
        _first_bad(bad, moves, keep, lambda i: f"feed {moves.feed[i]} mm/s: must be a positive number")
    bad = work & ~(radius > 0)
    if bad.any():
        _first_bad(bad, moves, keep, lambda i: f"arc radius {moves.arc_radius[i]} mm: must be positive")

    n = len(keep)
    cap = None if accel_cap_mm_s2 is None else np.asarray(accel_cap_mm_s2, dtype=float)[keep]
    if cap is not None and not np.all(cap > 0):
        raise InputError("acceleration caps must be positive")
    if n == 0:
        _blend_per_move(np.zeros(0), np.zeros((0, 3)), machine, blend_s, jerk_mm_s3, j_ax)  # validates
    # limits per move, in blocks (elementwise; the temporaries stay in the cache)
    u = np.empty((n, 3))
    a = np.empty(n)         # path acceleration (0 on DWELL rows)
    a_s = np.empty(n)       # ... and 1 on DWELL rows (dummy, for the profile)
    v_limit = np.empty(n)   # speed limit (0 on DWELL rows)
    v_lim_s = np.empty(n)   # ... and 1 on DWELL rows
    h = np.empty(n)
    for lo, hi in _blocks(n):
        wk = work[lo:hi]
        all_work = not any_dwell or bool(wk.all())
        Lb = L[lo:hi]
        with np.errstate(divide="ignore", invalid="ignore"):
            if all_work:
                ub = np.divide(delta[lo:hi], Lb[:, None], out=u[lo:hi])
            else:
                ub = u[lo:hi]
                ub[...] = np.where(wk[:, None], delta[lo:hi] / np.where(Lb > 0, Lb, 1.0)[:, None], 0.0)
            absu = np.abs(ub)
            ab = project_limit(absu, a_ax)
            if cap is not None:
                ab = np.minimum(ab, cap[lo:hi])
            v_axis = project_limit(absu, v_ax)
            if not all_work:
                ab[~wk] = 0.0
            v_arc = np.sqrt(ab * radius[lo:hi])
        vl = np.minimum(np.minimum(feed[lo:hi], v_axis), v_arc)
        if all_work:
            a[lo:hi] = a_s[lo:hi] = ab
            v_limit[lo:hi] = v_lim_s[lo:hi] = vl
            h[lo:hi] = _blend_per_move(ab, absu, machine, blend_s, jerk_mm_s3, j_ax)
        else:
            a[lo:hi] = ab
            a_s[lo:hi] = np.where(wk, ab, 1.0)
            v_limit[lo:hi] = np.where(wk, vl, 0.0)
            v_lim_s[lo:hi] = np.where(wk, vl, 1.0)
            h[lo:hi] = np.where(wk, _blend_per_move(a_s[lo:hi], absu, machine, blend_s, jerk_mm_s3, j_ax), 0.0)

    if profile == "rest" or n == 0:
        c2 = np.zeros(n + 1)
    else:
        c2 = junction_caps_v2(u, a, L, v_limit, kind, jd)
    vj = passes_v2(c2, a, L) if n else np.zeros(1)
    np.sqrt(vj, out=vj)

    # dwell rows: a zero-length stop held for its dwell time (dummy limits, never used)
    p = prof.solve(L, vj[:-1], vj[1:], v_lim_s, a_s, h, hold=dwell)
    duration = p.duration
    t_start = np.zeros(n)
    if n > 1:
        np.cumsum(duration[:-1], out=t_start[1:])
    src = np.asarray(moves.source)[keep] if len(moves.source) else np.zeros(n, dtype=np.int32)
    blend = p.blend_up + p.blend_down
    blend /= 2.0
    return Plan(
        index=keep, kind=kind, start=start, end=end, u=u, t_start=t_start, duration=duration,
        length=L, v_entry=p.v_entry, v_peak=np.where(work, p.v_peak, 0.0) if any_dwell else p.v_peak.copy(),
        v_exit=p.v_exit, a=a, v_limit=v_limit, blend=blend, blend_asked=h,
        junction_cap=np.sqrt(c2), profile=p, mode=profile, n_dropped_zero_length=n_dropped,
        source=src, sources=moves.sources,
    )
