"""Sampling a plan: joint position, velocity, acceleration and jerk at a fixed rate, in SI.

Each move's profile is five polynomial pieces in path length s(t) (``Profile.pieces``); along the
move the machine position is start + u s, and the joints follow through the inverse kinematics
(``kinematics.py``: q1 = X - d, q2 = Y, q3 = Z for the gantry) and its (constant) Jacobian for
the rates. Sampling works in blocks of moves: each piece's first sample index comes from its
start time in closed form (ceil(t0 rate), corrected by one where rounding puts it an ulp off,
so it equals np.searchsorted of the starts into the sample times); then, in blocks of samples,
the path polynomial s, v, a, jerk is evaluated once per sample and each joint is
q = q(move start) + (dq/ds) s and its rates. Temporaries stay in the cache and peak memory is
the output plus a few MB. q, qd, qdd and qddd are (M, 3) views of one (4, 3, M) block.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kinematics as kin
from .errors import InputError


@dataclass
class Trajectory:
    """Samples at ``rate_hz``: t (M,) s; q (M, 3) m; qd m/s; qdd m/s^2; qddd m/s^3 (joints
    q1, q2, q3); ``move`` (M,) the plan row each sample falls in."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    qddd: np.ndarray
    move: np.ndarray
    rate_hz: float
    joint_names: tuple[str, ...] = ("q1", "q2", "q3")

    def __len__(self) -> int:
        return len(self.t)


#: Moves per block and samples per sub-block in ``sample``: the temporaries stay in the cache,
#: and peak memory is the output plus a few MB.
MOVE_BLOCK = 8192
SAMPLE_BLOCK = 16384


def _first_samples(g, rate, m):
    """For times g, the first sample index k with k / rate >= g (k / rate as np.arange(m) / rate
    computes it; the same answer as np.searchsorted(t, g, side="left")), clipped to [0, m]."""
    k = np.multiply(g, rate)
    np.ceil(k, out=k)
    # g * rate is within an ulp, so the ceiling is at most one off either way: fix it up
    # (g >= 0, so k - 1 = -1 never passes the first test)
    k -= (k - 1.0) / rate >= g
    k += k / rate < g
    np.minimum(k, float(m), out=k)
    return k.astype(np.intp)


def _last_live_piece(p):
    """Index of the last piece of positive duration (piece 0 counts as live): samples past the
    plan's end belong to it, not to zero-length pieces after it."""
    for i in range(len(p) - 1, -1, -1):
        d = np.array([p.t_accel[i], p.blend_up[i], p.t_cruise[i], p.blend_down[i], p.t_decel[i]])
        live = np.flatnonzero(d > 0)
        if len(live):
            return 5 * i + int(live[-1])
    return 0


def _piece_coefficients(p, t_start, lo, hi):
    """What sampling needs of the pieces of moves lo .. hi - 1 (``Profile.piece_table``, the
    same numbers), as (hi - lo, 5) arrays: global start time, path position s0, speed v0, a0 / 2
    and j / 6."""
    sl = slice(lo, hi)
    ta, bu, tc, bd = p.t_accel[sl], p.blend_up[sl], p.t_cruise[sl], p.blend_down[sl]
    a, vp, ve, ts = p.accel[sl], p.v_peak[sl], p.v_entry[sl], t_start[sl]
    n = hi - lo
    g, s0, v0, c2, c3 = (np.empty((n, 5)) for _ in range(5))
    t2 = ta + bu                                        # local phase starts, then global
    t3 = t2 + tc
    g[:, 0] = ts
    np.add(ts, ta, out=g[:, 1])
    np.add(ts, t2, out=g[:, 2])
    np.add(ts, t3, out=g[:, 3])
    np.add(ts, t3 + bd, out=g[:, 4])
    v0[:, 0] = ve
    np.subtract(vp, a * bu / 2.0, out=v0[:, 1])
    v0[:, 2] = vp
    v0[:, 3] = vp
    np.subtract(vp, a * bd / 2.0, out=v0[:, 4])
    ah = a / 2.0
    c2[:, 0] = ah
    c2[:, 1] = ah
    c2[:, 2] = 0.0
    c2[:, 3] = 0.0
    np.negative(ah, out=c2[:, 4])
    with np.errstate(divide="ignore", invalid="ignore"):
        j1 = np.where(bu > 0, -a / bu, 0.0)
        j3 = np.where(bd > 0, -a / bd, 0.0)
    c3[:, 0] = 0.0
    np.divide(j1, 6.0, out=c3[:, 1])
    c3[:, 2] = 0.0
    np.divide(j3, 6.0, out=c3[:, 3])
    c3[:, 4] = 0.0
    s0[:, 0] = 0.0
    s0[:, 1] = ve * ta + a * ta * ta / 2.0
    np.add(s0[:, 1], v0[:, 1] * bu + a * bu * bu / 2.0 + j1 * bu * bu * bu / 6.0, out=s0[:, 2])
    np.add(s0[:, 2], vp * tc, out=s0[:, 3])
    np.add(s0[:, 3], vp * bd + j3 * bd * bd * bd / 6.0, out=s0[:, 4])
    return g, s0, v0, c2, c3


def sample(plan, machine, rate_hz: float) -> Trajectory:
    """Sample ``plan`` at ``rate_hz`` from t = 0 to its cycle time (samples k / rate_hz).

    Sample k belongs to the last piece (of positive duration) starting at or before k / rate_hz.
    Worked in blocks of ``MOVE_BLOCK`` moves: per block the pieces (``Profile.piece_table``) and
    each piece's first sample (from the rate, in closed form); then per ``SAMPLE_BLOCK`` samples
    the path polynomial s(t) and its rates once, and each joint as q = q(start) + (dq/ds) s
    (the gantry's joints are linear in the machine position)."""
    rate = float(rate_hz)
    if not (np.isfinite(rate) and rate > 0):
        raise InputError(f"sample rate {rate_hz} Hz: must be a positive number")
    k = kin.for_machine(machine, unit="mm")
    n = len(plan)
    T = plan.cycle_time
    m = int(np.floor(T * rate * (1 + 1e-15))) + 1 if n else 0
    t = np.arange(m, dtype=float) / rate
    if m == 0:
        z = np.zeros((0, 3))
        return Trajectory(t, z, z.copy(), z.copy(), z.copy(), np.zeros(0, np.int32), rate)

    p = plan.profile
    t_start = plan.t_start
    last_live = _last_live_piece(p)
    # dq/ds per unit machine direction, (3 directions, 3 joints): joint_rates is linear (a
    # constant Jacobian, as for the gantry), so one call on the unit vectors gives it
    rates = k.joint_rates(np.eye(3)) / 1000.0           # m of joint per mm of path
    out = np.empty((4, 3, m))                           # q and its 3 derivatives, per joint
    move_out = np.empty(m, dtype=np.int32)
    carry = 0                                           # running max of first-sample indices
    move_of_piece = np.repeat(np.arange(MOVE_BLOCK), 5)
    for lo in range(0, n, MOVE_BLOCK):
        hi = min(lo + MOVE_BLOCK, n)
        g, s0, v0, c2, c3 = _piece_coefficients(p, t_start, lo, hi)
        first = np.empty(5 * (hi - lo) + 1, dtype=np.intp)
        first[:-1] = _first_samples(g.ravel(), rate, m)
        first[-1] = _first_samples(t_start[hi:hi + 1], rate, m)[0] if hi < n else m
        if lo == 0:
            first[0] = 0
        if 5 * hi > last_live:                          # nothing after the last live piece
            first[max(last_live + 1 - 5 * lo, 0):] = m
        np.maximum.accumulate(first, out=first)         # guard against a 1-ulp step back
        np.maximum(first, carry, out=first)
        carry = int(first[-1])
        if first[0] == first[-1]:
            continue
        g, s0, v0, c2, c3 = g.ravel(), s0.ravel(), v0.ravel(), c2.ravel(), c3.ravel()
        # per move: joint position at the move's start (m) and dq/ds (m per mm of path)
        q_start = (k.inverse(plan.start[lo:hi]) / 1000.0).T.copy()
        ub = plan.u[lo:hi]
        uq = np.zeros((3, hi - lo))
        for i in range(3):
            for c in range(3):
                if rates[c, i] != 0.0:
                    uq[i] += ub[:, c] * rates[c, i]
        for c0 in range(int(first[0]), int(first[-1]), SAMPLE_BLOCK):
            c1 = min(c0 + SAMPLE_BLOCK, int(first[-1]))
            # pieces pl .. ph - 1 hold samples c0 .. c1 - 1
            pl = int(np.searchsorted(first, c0, side="right")) - 1
            ph = int(np.searchsorted(first, c1, side="left"))
            w = c1 - c0
            if ph - pl > w // 16:      # few samples per piece: count piece starts, cumsum
                starts = np.clip(first[pl + 1:ph], c0, c1)
                starts -= c0
                pc = np.bincount(starts, minlength=w + 1)[:w]
                np.cumsum(pc, out=pc)
                pc += pl
                mc = move_of_piece.take(pc)             # the move (in the block) of each sample
                np.add(mc, lo, out=move_out[c0:c1], casting="unsafe")

                def per_piece(x):
                    return x.take(pc)

                def per_move(x):
                    return x.take(mc)
            else:                      # many: lay the pieces out (np.repeat is fast on runs)
                cnt = np.diff(np.clip(first[pl:ph + 1], c0, c1))
                mvp = move_of_piece[pl:ph]
                move_out[c0:c1] = np.repeat(mvp + lo, cnt)

                def per_piece(x):
                    return np.repeat(x[pl:ph], cnt)

                def per_move(x):
                    return np.repeat(x.take(mvp), cnt)
            dt = t[c0:c1] - per_piece(g)
            jk = per_piece(c3)
            ak = per_piece(c2)
            vk = per_piece(v0)
            # s = s0 + v0 dt + a0 dt^2 / 2 + j dt^3 / 6 and its derivatives
            sv = jk * dt
            sv += ak
            sv *= dt
            sv += vk
            sv *= dt
            sv += per_piece(s0)                         # s (path position from the move's start)
            j3dt = jk * (3.0 * dt)
            vel = j3dt + ak
            vel += ak                                   # a0 + j dt / 2 (= 2 c2 + 3 c3 dt)
            acc = vel + j3dt                            # a0 + j dt
            vel *= dt
            vel += vk                                   # v
            jk *= 6.0                                   # jerk
            for i in range(3):                          # per joint (3), not per sample
                ui = per_move(uq[i])
                np.multiply(ui, sv, out=out[0, i, c0:c1])
                out[0, i, c0:c1] += per_move(q_start[i])
                np.multiply(ui, vel, out=out[1, i, c0:c1])
                np.multiply(ui, acc, out=out[2, i, c0:c1])
                np.multiply(ui, jk, out=out[3, i, c0:c1])
    q, qd, qdd, qddd = out[0].T, out[1].T, out[2].T, out[3].T
    return Trajectory(t, q, qd, qdd, qddd, move_out, rate)


def _columns(traj: Trajectory):
    names, cols = ["t_s"], [traj.t]
    for i, jn in enumerate(traj.joint_names):
        idx = jn[1:] if jn.startswith("q") else str(i + 1)
        names += [f"q{idx}_m", f"qd{idx}_m_s", f"qdd{idx}_m_s2", f"qddd{idx}_m_s3"]
        cols += [traj.q[:, i], traj.qd[:, i], traj.qdd[:, i], traj.qddd[:, i]]
    return names, cols


def _atomic_write(path, write):
    from .outputs import write_with

    write_with(path, write)


def save_npz(traj: Trajectory, path) -> None:
    """Write the trajectory as .npz (unit-suffixed names), via a temporary name and os.replace."""
    names, cols = _columns(traj)
    arrays = dict(zip(names, cols))
    arrays["move"] = traj.move
    arrays["rate_hz"] = np.array(traj.rate_hz)
    _atomic_write(path, lambda fh: np.savez(fh, **arrays))


def to_csv(traj: Trajectory, path) -> None:
    """Write the trajectory as CSV: t_s, q1_m, qd1_m_s, qdd1_m_s2, qddd1_m_s3, q2_m, ..."""
    names, cols = _columns(traj)
    data = np.column_stack(cols) if len(traj) else np.zeros((0, len(names)))

    def write(fh):
        fh.write((",".join(names) + "\n").encode())
        np.savetxt(fh, data, fmt="%.10g", delimiter=",")

    _atomic_write(path, write)


def load_npz(path) -> Trajectory:
    """Read back what ``save_npz`` wrote."""
    with np.load(path) as z:
        q = np.column_stack([z[f"q{i}_m"] for i in (1, 2, 3)])
        qd = np.column_stack([z[f"qd{i}_m_s"] for i in (1, 2, 3)])
        qdd = np.column_stack([z[f"qdd{i}_m_s2"] for i in (1, 2, 3)])
        qddd = np.column_stack([z[f"qddd{i}_m_s3"] for i in (1, 2, 3)])
        return Trajectory(z["t_s"], q, qd, qdd, qddd, z["move"], float(z["rate_hz"]))
