"""The velocity profile of one move: the paper's blended triangle (section 5) and its extensions.

All the maths of timing a move lives here; ``planner.py`` only decides the numbers that go in
(length, entry/exit speed, speed limit, path acceleration, blend) and ``trajectory.py`` only
evaluates the result. Everything is vectorised: a :class:`Profile` holds one row per move.

The paper (section 5, Fig. 5), a rest-to-rest move of length D at path acceleration a with a
blend of half-width h around the middle t_m = t_f / 2, t_a = t_m - h, t_b = t_m + h:

* accelerate, eq. 36:               v = a t                               on [0, t_a]
* parabolic blend, eq. 37 (= 40):   through (t_a, v_b), (t_m, v_mp), (t_b, v_b)   on [t_a, t_b]
  with v_m = a t_m (eq. 38), v_b = a t_a and v_mp = (v_m + v_b) / 2 (eq. 39)
* decelerate, eq. 42:               v = a (t_a + t_b - t)                 on [t_b, t_f]
  (eq. 41 has a sign slip: it must read v = v_b - a (t - t_b), which *is* eq. 42).

The blend is tangent to both lines (slopes +a and -a) because t_m is the midpoint: its
acceleration falls linearly from +a to -a, i.e. constant jerk -a / h. It takes the area a h^2 / 3
off the triangle, so D = a t_m^2 - a h^2 / 3 and t_f = 2 sqrt(D / a + h^2 / 3).

Generalisation (beyond the paper), designed so the rest-to-rest no-cruise case is exactly the
paper's and v is C0 everywhere and a is continuous wherever the paper's is (at the blend ends;
like the paper, a jumps at the start and end of a move):

* The blend is split at its vertex into an *up half* (a falls +a -> 0 over h_up, jerk -a/h_up)
  and a *down half* (a falls 0 -> -a over h_down, jerk -a/h_down). A cruise at the peak speed
  goes between the halves when the peak would pass the speed limit (C1 profile).
* Entry and exit speeds v0, v1 need not be zero. Each side of the vertex is "constant
  acceleration, then half-blend": one side of speed change dv = v_peak - v_side takes
  dv / a + h_s / 2 seconds and covers ``side_distance`` = dv (2 v_side + dv) / (2 a)
  + v_peak h_s / 2 - a h_s^2 / 24.
* A half-blend is never longer than the side allows: h_s <= 2 dv / a (then the side is the
  half-blend alone, a jumps to +a at the start, the paper's beta = h / t_m = 1 case). And when
  the move is only just long enough to change speed from v0 to v1 (the look-ahead passes often
  make it exactly so), the half-blend at the vertex end shrinks to what the length allows, down to
  0 (a pure ramp). So the blend h asked for is an upper bound per move; ``blend_up`` /
  ``blend_down`` say what each move got. A shortened blend has a larger jerk a / h_s than a / h:
  the acceleration limit always holds, a jerk limit holds only in full blends (the paper's
  profile has unbounded jerk at each end of a move anyway).

The peak speed solves a piecewise-quadratic (in x = v_peak - max(v0, v1)) equation in closed form;
the duration is the sum of the five phase durations. Numbers are worked in speed *differences*
so that a short move at high speed keeps full relative precision.

Units: whatever the caller uses consistently (the planner passes mm, mm/s, mm/s^2, s).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Default blend half-width h (s) when neither a blend nor a jerk limit is given. 5 ms is a
#: jerk of a / h = 6e5 mm/s^3 (600 m/s^3) on the default machine's 3000 mm/s^2: soft enough to
#: take the corner off the force and current at every speed peak (the reason for the paper's
#: blend, its Figs. 6-7), stiff enough to cost almost nothing: +1.2 % on a rest-to-rest 1 mm move,
#: a h^2 / (12 v) = 4e-5 s on a move that cruises at 150 mm/s.
DEFAULT_BLEND_S = 0.005

#: Relative slack allowed on |v1^2 - v0^2| <= 2 a D (rounding from the planner's passes); see
#: ``solve`` for the absolute part.
FEASIBILITY_RTOL = 1e-9

N_PHASES = 5  # accelerate, up half-blend, cruise, down half-blend, decelerate
PHASE_NAMES = ("accelerate", "blend", "cruise", "blend", "decelerate")


def blend_from_jerk(accel, jerk):
    """Blend half-width h = a / j for a jerk limit j (the jerk in the blend is a / h); j = inf -> 0."""
    accel = np.asarray(accel, dtype=float)
    jerk = np.asarray(jerk, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        h = np.where(np.isinf(jerk), 0.0, accel / jerk)
    return h


def side_distance(v_side, dv, h_side, accel):
    """Distance of one side of the vertex: constant acceleration a from v_side, then a half-blend
    of h_side (a falls linearly to 0), reaching v_side + dv. Needs h_side <= 2 dv / a.

    = dv (2 v_side + dv) / (2 a) + (v_side + dv) h_side / 2 - a h_side^2 / 24. With v_side = 0,
    dv = v_mp and h_side = h, twice this is the paper's a t_m^2 - a h^2 / 3 (eqs. 36-40)."""
    return dv * (2.0 * v_side + dv) / (2.0 * accel) + (v_side + dv) * h_side / 2.0 \
        - accel * h_side * h_side / 24.0


def _side(v_side, dv, h, accel):
    """side_distance with the half-blend min(h, 2 dv / a) (the largest that fits the side)."""
    hs = np.minimum(h, 2.0 * dv / accel)
    return side_distance(v_side, dv, hs, accel)


@dataclass
class Profile:
    """Profiles of N moves (arrays of shape (N,)).

    Phases, in order: accelerate at +a for ``t_accel``; up half-blend ``blend_up`` (a: +a -> 0);
    cruise at ``v_peak`` for ``t_cruise``; down half-blend ``blend_down`` (a: 0 -> -a);
    decelerate at -a for ``t_decel``. ``dv_up = v_peak - v_entry`` and ``dv_down = v_peak -
    v_exit`` are kept separately (exactly) for precision.
    """

    length: np.ndarray
    v_entry: np.ndarray
    v_peak: np.ndarray
    v_exit: np.ndarray
    accel: np.ndarray
    blend_up: np.ndarray
    blend_down: np.ndarray
    t_accel: np.ndarray
    t_cruise: np.ndarray
    t_decel: np.ndarray
    dv_up: np.ndarray
    dv_down: np.ndarray

    def __len__(self) -> int:
        return len(self.length)

    @property
    def duration(self) -> np.ndarray:
        """Closed-form duration: the sum of the five phases."""
        return self.t_accel + self.blend_up + self.t_cruise + self.blend_down + self.t_decel

    def phase_durations(self) -> np.ndarray:
        """(N, 5) durations of accelerate, up half-blend, cruise, down half-blend, decelerate."""
        return np.stack([self.t_accel, self.blend_up, self.t_cruise, self.blend_down, self.t_decel], axis=1)

    def phase_starts(self) -> np.ndarray:
        """(N, 5) start time of each phase, local to the move (t = 0 at the move's start).
        The paper's t_a is column 1, its t_b column 4 (when there is no cruise)."""
        d = self.phase_durations()
        s = np.zeros_like(d)
        np.cumsum(d[:, :-1], axis=1, out=s[:, 1:])
        return s

    def pieces(self):
        """The profile as polynomial pieces, 5 per move (move i's pieces are rows 5 i .. 5 i + 4).

        Returns (t0, s0, v0, a0, j) arrays of shape (5 N,): on piece k, for local time t in
        [t0, t0 + duration), with dt = t - t0, s = s0 + v0 dt + a0 dt^2 / 2 + j dt^3 / 6,
        v = v0 + a0 dt + j dt^2 / 2, a = a0 + j dt, jerk = j."""
        return tuple(x.ravel() for x in self.piece_table(0, len(self)))

    def piece_table(self, lo, hi):
        """``pieces`` of moves lo .. hi - 1 as (hi - lo, 5) arrays (t0, s0, v0, a0, j), built a
        column (phase) at a time (most of the 5 x 5 entries are 0 or a copy)."""
        sl = slice(lo, hi)
        ta, bu, tc, bd = self.t_accel[sl], self.blend_up[sl], self.t_cruise[sl], self.blend_down[sl]
        a, vp, ve = self.accel[sl], self.v_peak[sl], self.v_entry[sl]
        n = len(ta)
        t0 = np.empty((n, N_PHASES))
        s0 = np.empty((n, N_PHASES))
        vel = np.empty((n, N_PHASES))
        acc = np.empty((n, N_PHASES))
        jerk = np.zeros((n, N_PHASES))
        t0[:, 0] = 0.0                                            # phase starts (local)
        t0[:, 1] = ta
        np.add(ta, bu, out=t0[:, 2])
        np.add(t0[:, 2], tc, out=t0[:, 3])
        np.add(t0[:, 3], bd, out=t0[:, 4])
        vel[:, 0] = ve                                            # eq. 36 (from v0)
        vel[:, 1] = vp - a * bu / 2.0                             # v_b of eq. 39 (side form)
        vel[:, 2] = vp                                            # v_mp, eq. 39 (or the cruise)
        vel[:, 3] = vp
        vel[:, 4] = vp - a * bd / 2.0                             # v_b again, start of eq. 42
        acc[:, 0] = a
        acc[:, 1] = a
        acc[:, 2] = 0.0
        acc[:, 3] = 0.0
        np.negative(a, out=acc[:, 4])
        with np.errstate(divide="ignore", invalid="ignore"):
            jerk[:, 1] = np.where(bu > 0, -a / bu, 0.0)           # eq. 37: jerk -a/h
            jerk[:, 3] = np.where(bd > 0, -a / bd, 0.0)
        # distance covered by each phase (exact integrals of the pieces), summed into starts
        s0[:, 0] = 0.0
        s0[:, 1] = ve * ta + a * ta * ta / 2.0
        d1 = vel[:, 1] * bu + a * bu * bu / 2.0 + jerk[:, 1] * bu * bu * bu / 6.0
        np.add(s0[:, 1], d1, out=s0[:, 2])
        np.add(s0[:, 2], vp * tc, out=s0[:, 3])
        d3 = vp * bd + jerk[:, 3] * bd * bd * bd / 6.0
        np.add(s0[:, 3], d3, out=s0[:, 4])
        return t0, s0, vel, acc, jerk

    def evaluate(self, index, t, pieces=None):
        """Path position s, velocity v, acceleration a and jerk at local times ``t`` of moves
        ``index`` (arrays of one shape; t is clipped to [0, duration]). Returns (s, v, a, j)."""
        index = np.asarray(index, dtype=np.intp)
        t = np.asarray(t, dtype=float)
        t0, s0, v0, a0, j = pieces if pieces is not None else self.pieces()
        starts = t0.reshape(-1, N_PHASES)[index]  # (..., 5)
        t = np.clip(t, 0.0, self.duration[index])
        phase = (t[..., None] >= starts[..., 1:]).sum(axis=-1)
        k = index * N_PHASES + phase
        dt = t - t0[k]
        jk, ak, vk = j[k], a0[k], v0[k]
        s = s0[k] + dt * (vk + dt * (ak / 2.0 + dt * jk / 6.0))
        v = vk + dt * (ak + dt * jk / 2.0)
        a = ak + dt * jk
        return s, v, a, jk.copy()


#: Moves per block in ``solve``: the temporaries of one block stay in the CPU cache (about
#: 3x faster per operation than on whole 1e6-row arrays, and far less memory).
CHUNK = 16384


def solve(length, v_entry, v_exit, v_max, accel, blend, hold=None) -> Profile:
    """Profiles of moves of ``length`` from ``v_entry`` to ``v_exit`` with speed limit ``v_max``,
    path acceleration ``accel`` and blend half-width (upper bound) ``blend`` (all broadcast).

    ``hold`` (s) adds a stop of that time as a zero-speed cruise (DWELL rows: length 0, v = 0).
    Needs 0 <= v_entry, v_exit <= v_max, accel > 0, blend >= 0 and |v_exit^2 - v_entry^2| <= 2 a
    length (to ``FEASIBILITY_RTOL``); raises ValueError otherwise.

    Worked in blocks of ``CHUNK`` moves (elementwise, so the result does not depend on it).
    """
    L, v0, v1, vmax, a, h = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in
                                                   (length, v_entry, v_exit, v_max, accel, blend)))
    # L and a are kept in the Profile: copies, as before; the others are only read
    L, a = (np.array(x, dtype=float).ravel() for x in (L, a))
    v0, v1, vmax, h = (np.ascontiguousarray(x, dtype=float).ravel() for x in (v0, v1, vmax, h))
    with np.errstate(invalid="ignore"):
        if not (np.isfinite(L).all() and (L >= 0).all()):
            raise ValueError("profile: lengths must be finite and >= 0")
        if not ((a > 0).all() and np.isfinite(a).all()):
            raise ValueError("profile: accelerations must be finite and > 0")
        if not ((h >= 0).all() and np.isfinite(h).all()):
            raise ValueError("profile: blends must be finite and >= 0")
        if not ((v0 >= 0).all() and (v1 >= 0).all() and np.isfinite(v0).all() and np.isfinite(v1).all()):
            raise ValueError("profile: entry and exit speeds must be finite and >= 0")
        if not (vmax > 0).all():   # NaN fails too
            raise ValueError("profile: speed limits must be > 0")
        vtol = vmax + 1e-12 * vmax
        if np.any(v0 > vtol) or np.any(v1 > vtol):
            raise ValueError("profile: entry/exit speed above the speed limit")
    n = len(L)
    out = [np.empty(n) for _ in range(10)]   # v0, v_peak, v1, hu, hd, t_acc, t_cruise, t_dec, dv_up, dv_dn
    for lo in range(0, n, CHUNK):
        hi = min(lo + CHUNK, n)
        _solve_block(L[lo:hi], v0[lo:hi], v1[lo:hi], vmax[lo:hi], a[lo:hi], h[lo:hi],
                     [o[lo:hi] for o in out], lo)
    v0, v_peak, v1, hu, hd, t_acc, t_cruise, t_dec, dv_up, dv_dn = out
    if hold is not None:
        hold = np.broadcast_to(np.asarray(hold, dtype=float), L.shape)
        if not (np.all(np.isfinite(hold)) and np.all(hold >= 0)):
            raise ValueError("profile: hold times must be finite and >= 0")
        if np.any((hold > 0) & ((L > 0) | (v0 > 0) | (v1 > 0))):
            raise ValueError("profile: a hold needs a zero-length move at rest")
        t_cruise += hold
    return Profile(L, v0, v_peak, v1, a, hu, hd, t_acc, t_cruise, t_dec, dv_up, dv_dn)


def _solve_block(L, v0, v1, vmax, a, h, out, offset):
    """``solve`` on one block (validated input); writes the ten output columns into ``out``."""
    o_v0, o_vp, o_v1, o_hu, o_hd, o_ta, o_tc, o_td, o_du, o_dd = out
    v0 = np.minimum(v0, vmax, out=o_v0)
    v1 = np.minimum(v1, vmax, out=o_v1)

    vmx = np.maximum(v0, v1)
    vmn = np.minimum(v0, v1)
    g = vmx - vmn                      # the speed change the move must make at least
    g_up = vmx - v0                    # exact: one of g_up, g_dn is 0, the other is g
    g_dn = vmx - v1
    a2 = 2.0 * a
    ah2 = a * h / 2.0
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # pure ramp distance (v_max^2 - v_min^2) / (2 a), and the excess the move has beyond it
        ramp = g * (vmn + vmx) / a2
        excess = L - ramp
        # rounding slack: FEASIBILITY_RTOL of the length plus what a few ulps of the speeds are
        # worth in distance (two close speeds in float64 fix their difference only to ~ulp(v))
        slack = FEASIBILITY_RTOL * L + 16.0 * np.finfo(float).eps * vmx * vmx / a
        if np.any(excess < -slack):
            bad = int(np.flatnonzero(excess < -slack)[0])
            raise ValueError(f"profile: move {bad + offset} cannot change speed from {v0[bad]:g} to "
                             f"{v1[bad]:g} over {L[bad]:g} at acceleration {a[bad]:g}")
        # within the slack the move is a pure ramp at a: the limit holds, the distance covered is
        # the ramp's (longer than L by at most the slack, a sub-nanometre end-point error)
        excess = np.maximum(excess, 0.0, out=excess)

        # -- regime 0: the length barely allows the speed change: the vertex sits at the end of
        # the ramp (x = 0) and the half-blend there shrinks to fit: solve
        # (a / 24) h'^2 - (v_max / 2) h' + excess = 0 for its smaller root.
        # (one of g_up, g_dn is 0 and its side is exactly 0: the other side, from vmn, is F0)
        F0 = _side(vmn, g, h, a)
        regime0 = L < F0
        root = np.sqrt(np.maximum(vmx * vmx / 4.0 - a * excess / 6.0, 0.0))
        den = vmx / 2.0 + root
        pos = den > 0
        h_ramp = np.where(pos, 2.0 * excess / np.where(pos, den, 1.0), 0.0)
        h_ramp = np.minimum(h_ramp, np.minimum(h, 2.0 * g / a))

        # -- cruise: the peak reaches v_max; each half-blend as long as its side allows
        du = vmax - v0
        dd = vmax - v1
        finite = np.isfinite(vmax)
        all_finite = finite.all()
        du_f = du if all_finite else np.where(finite, du, 0.0)
        dd_f = dd if all_finite else np.where(finite, dd, 0.0)
        need = _side(v0, du_f, h, a) + _side(v1, dd_f, h, a)
        cruise = (L >= need) & ~regime0
        if not all_finite:
            cruise &= finite
        t_cruise = np.where(cruise, (L - need) / (vmax if all_finite else np.where(finite, vmax, 1.0)), 0.0)

        # -- otherwise the peak v_peak = vmx + x solves F(x) = L, F piecewise quadratic in x:
        # each side is "full" (its half-blend is h) once g_s + x >= a h / 2, else "short"
        # (the side is a half-blend of 2 (g_s + x) / a alone). One side starts at vmn and must
        # gain g (the "low" side), the other at vmx (gains 0; the "high" side): the low side is
        # full from x_lo = max(a h / 2 - g, 0), the high side from x_hi = a h / 2 >= x_lo. With
        # a side full: A x^2 + B x + C, A = 1 / (2 a), B = vmx / a + h / 2, C = g_s (v_s + vmx)
        # / (2 a) + vmx h / 2 - a h^2 / 24; short: A = 4 / (3 a), B = 2 (4 vmx - v_s) / (3 a),
        # C = 2 g_s (v_s + 2 vmx) / (3 a). Summed, for (low, high) full / full, full / short,
        # short / short, and F at the two break points:
        #   F(x_hi) = ramp + 2 vmx h + 2 a h^2 / 3
        #   F(x_lo) = ramp + vmx h / 2 - a h^2 / 24 + x_lo (11 x_lo / (6 a) + 3 vmx / a + h / 2)
        x_lo = np.maximum(ah2 - g, 0.0)
        vh = vmx * h
        ahh = a * h * h
        both_full = L >= ramp + (2.0 * vh + ahh * (2.0 / 3.0))
        vmx_a = vmx / a
        c_tf = vh / 2.0 - ahh / 24.0
        lo_full = both_full | (L >= ramp + (c_tf + x_lo * ((11.0 / 6.0) * x_lo / a + 3.0 * vmx_a + h / 2.0)))
        A = np.where(both_full, 1.0 / a, np.where(lo_full, (11.0 / 6.0) / a, (8.0 / 3.0) / a))
        B = np.where(both_full, 2.0 * vmx_a + h,
                     np.where(lo_full, 3.0 * vmx_a + h / 2.0, (2.0 / 3.0) * (7.0 * vmx - vmn) / a))
        C = np.where(both_full, ramp + (vh - ahh / 12.0),
                     np.where(lo_full, ramp + c_tf, (2.0 / 3.0) * g * (vmn + 2.0 * vmx) / a))
        R = np.maximum(L - C, 0.0)
        den = B + np.sqrt(B * B + 4.0 * A * R)
        pos = den > 0
        x = np.where(pos, 2.0 * R / np.where(pos, den, 1.0), 0.0)
        x = np.clip(x, 0.0, (vmax - vmx) if all_finite else np.where(finite, vmax - vmx, np.inf))

        quad = ~(regime0 | cruise)
        o_du[...] = np.where(cruise, du_f, np.where(quad, g_up + x, g_up))
        o_dd[...] = np.where(cruise, dd_f, np.where(quad, g_dn + x, g_dn))
        o_vp[...] = np.where(cruise, vmax, np.where(quad, vmx + x, vmx))
        o_hu[...] = np.where(regime0, np.where(g_up > 0, h_ramp, 0.0), np.minimum(h, 2.0 * o_du / a))
        o_hd[...] = np.where(regime0, np.where(g_dn > 0, h_ramp, 0.0), np.minimum(h, 2.0 * o_dd / a))
        np.maximum(o_du / a - o_hu / 2.0, 0.0, out=o_ta)
        np.maximum(o_dd / a - o_hd / 2.0, 0.0, out=o_td)
        np.copyto(o_tc, t_cruise)


def rest_to_rest(length, v_max, accel, blend) -> Profile:
    """The paper's case: every move starts and ends at rest."""
    z = np.zeros_like(np.asarray(length, dtype=float))
    return solve(length, z, z, v_max, accel, blend)


# ----------------------------------------------------------------------------------------------
# The paper's equations as printed (eq. 41 corrected), for checking the general profile against.


def paper_times(length, accel, blend):
    """(t_a, t_m, t_b, t_f) of the paper's rest-to-rest blended triangle of half-width h:
    D = a t_m^2 - a h^2 / 3 gives t_m = sqrt(D / a + h^2 / 3); t_a = t_m - h, t_b = t_m + h."""
    t_m = np.sqrt(np.asarray(length, float) / accel + np.asarray(blend, float) ** 2 / 3.0)
    return t_m - blend, t_m, t_m + blend, 2.0 * t_m


def paper_velocity(t, accel, t_a, t_b, form: str = "37"):
    """The paper's velocity: eq. 36 on [0, t_a], eq. 37 (``form='37'``) or eq. 40 (``'40'``) on
    [t_a, t_b], eq. 42 (eq. 41 with its sign fixed) on [t_b, t_f]; 0 outside."""
    t = np.asarray(t, dtype=float)
    a = accel
    t_m = (t_a + t_b) / 2.0
    v_m = a * t_m                       # eq. 38
    v_b = a * t_a                       # eq. 39
    v_mp = (v_m + v_b) / 2.0            # eq. 39
    v36 = a * t                         # eq. 36
    if form == "37":                    # eq. 37: the parabola through the three control points
        vab = (-(t - t_m) * (t - t_a - t_b + t_m) * v_b + v_mp * (t - t_b) * (t - t_a)) \
            / ((t_b - t_m) * (t_a - t_m))
    elif form == "40":                  # eq. 40: its simplification
        vab = -a * (((-t - t_b + 2.0 * t_m) * t_a + t * (t - t_b)) / (2.0 * t_b - 2.0 * t_m))
    else:
        raise ValueError(form)
    v42 = -(-t_a + t - t_b) * a         # eq. 42 (= v_b - a (t - t_b), eq. 41 corrected)
    t_f = t_a + t_b
    return np.where(t < 0, 0.0, np.where(t <= t_a, v36, np.where(t <= t_b, vab,
                    np.where(t <= t_f, v42, 0.0))))
