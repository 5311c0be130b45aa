"""Sampling a plan: joint position, velocity, acceleration and jerk at a fixed rate, in SI.

Each move's profile is five polynomial pieces in path length s(t) (``Profile.pieces``); along the
move the machine position is start + u s, and the joints follow through the inverse kinematics
(``kinematics.py``: q1 = X - d, q2 = Y, q3 = Z for the gantry) and its (constant) Jacobian for
the rates. Sampling works in blocks of moves: each move's and each piece's first sample index
comes from its start time in closed form (ceil(t0 rate), checked exactly where t0 rate is within
a few ulps of an integer, so it equals np.searchsorted of the starts into the sample times); the
pieces are stored phase by phase (contiguous columns). Then, in blocks of samples, the piece of
each sample comes from a cumulative count of piece starts (np.repeat where pieces hold many
samples), one gather fetches its coefficients, the path polynomial s, v, a, jerk is evaluated
once per sample and all joints in one broadcast product q = q(move start) + (dq/ds) s and its
rates. Temporaries are reused from block to block and peak memory is the output plus a few MB.
q, qd, qdd, qddd are (M, 3) views of one (4, 3, M) block, allocated zeroed (calloc: the kernel
zeroes it lazily), so the rates of a joint that no move of a block moves are left unwritten.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .parallel import both, cores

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


class _Work:
    """The scratch arrays of ``sample``, allocated once per call and reused by every block (fresh
    temporaries of a block's size cost a page fault per 4 KiB on first touch)."""

    def __init__(self, n_moves):
        b = min(MOVE_BLOCK, n_moves)
        self.table = np.empty(25 * b)                    # (5, 5, b): g, s0, v0, c2, c3 by phase
        self.first = np.empty(5 * b, dtype=np.intp)      # first sample of each piece, by phase
        self.fm = np.empty(b + 1, dtype=np.intp)         # first sample of each move
        self.joint = np.empty((6, b))                    # per move: dq/ds (3), q at start (3)
        self.f = np.empty((2, 4 * b))                    # float scratch
        self.mask = np.empty(4 * b, dtype=bool)
        w = SAMPLE_BLOCK
        self.coef = np.empty((5, w))                     # per sample: dt, s0, v0, c2, c3
        self.path = np.empty((4, w))                     # per sample: s, v, a, jerk
        self.jq = np.empty((6, w))                       # per sample: its move's ``joint``
        self.tmp = np.empty(w)
        self.piece = np.empty(w, dtype=np.intp)
        self.move = np.empty(w, dtype=np.intp)


def _first_samples(g, rate, m, out, ws):
    """For times g (any shape, at most 4 * MOVE_BLOCK), the first sample index k with
    k / rate >= g (k / rate as np.arange(m) / rate computes it; the same answer as
    np.searchsorted(t, g, side="left")), clipped to [0, m], into ``out`` (intp, g's shape)."""
    n = g.size
    x, c = ws.f[0, :n].reshape(g.shape), ws.f[1, :n].reshape(g.shape)
    near = ws.mask[:n].reshape(g.shape)
    np.multiply(g, rate, out=x)
    np.ceil(x, out=c)
    # the ceiling of x = g * rate is the answer unless x lies within a few ulps of an integer
    # (the rounding of g * rate and of k / rate can then put it one off either way): flag
    # |x - c + 1/2| > 1/2 - tol and check those exactly
    x -= c
    x += 0.5
    np.abs(x, out=x)
    np.greater(x, 0.5 - 8.0 * np.finfo(float).eps * (m + 2.0), out=near)
    if near.any():
        i = np.flatnonzero(near)
        gi = np.ravel(g)[i]
        ci = c.reshape(-1)[i]
        ci -= (ci - 1.0) / rate >= gi            # (g >= 0: k - 1 = -1 never passes)
        ci += ci / rate < gi
        c.reshape(-1)[i] = ci
    np.minimum(c, float(m), out=c)
    np.copyto(out, c, casting="unsafe")
    return out


def _last_live_piece(p):
    """Index of the last piece of positive duration (piece 0 counts as live): samples past the
    plan's end belong to it, not to zero-length pieces after it."""
    for i in range(len(p) - 1, -1, -1):
        d = np.array([p.t_accel[i], p.blend_up[i], p.t_cruise[i], p.blend_down[i], p.t_decel[i]])
        live = np.flatnonzero(d > 0)
        if len(live):
            return 5 * i + int(live[-1])
    return 0


def sample(plan, machine, rate_hz: float) -> Trajectory:
    """Sample ``plan`` at ``rate_hz`` from t = 0 to its cycle time (samples k / rate_hz).

    Sample k belongs to the move starting last at or before k / rate_hz, and in it to the last
    piece (of positive duration) starting at or before k / rate_hz. Worked in blocks of
    ``MOVE_BLOCK`` moves: per block the first sample of each move and, for the moves that get
    one, their pieces (``Profile.sampling_table``, stored phase by phase) and each piece's first
    sample, in closed form from the rate; then per ``SAMPLE_BLOCK`` samples the piece of each
    sample (a cumulative count of piece starts; or, where pieces hold many samples, laid out by
    np.repeat), one gather of its coefficients, the path polynomial s(t) and its rates once, and
    the twelve joint outputs in one broadcast product q = q(start) + (dq/ds) s (the gantry's
    joints are linear in the machine position)."""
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
    live_move, live_phase = divmod(_last_live_piece(p), 5)
    # dq/ds per unit machine direction, (3 directions, 3 joints): joint_rates is linear (a
    # constant Jacobian, as for the gantry), so one call on the unit vectors gives it
    rates = k.joint_rates(np.eye(3)) / 1000.0           # m of joint per mm of path
    # q and its 3 derivatives, per joint; zeroed lazily by the kernel (calloc): rates of a joint
    # that a block's moves leave at rest (the head's, on a job at one height) are not written
    out = np.zeros((4, 3, m))
    move_out = np.empty(m, dtype=np.int32)
    ctx = (t, t_start, rate, m, n, p, plan, k, rates, live_move, live_phase, out, move_out)
    # the moves split in two halves on two threads (numpy releases the GIL in its loops; the
    # halves write disjoint samples); the second half starts from the first one's last sample
    split = (n // 2 // MOVE_BLOCK) * MOVE_BLOCK if n >= 4 * MOVE_BLOCK and cores() >= 2 else n
    if split < n:
        ws = _Work(MOVE_BLOCK)
        g = t_start[:split + 1]
        head = np.empty(len(g), dtype=np.intp)
        for b in range(0, len(g), MOVE_BLOCK):  # _first_samples works a block at a time
            _first_samples(g[b:b + MOVE_BLOCK], rate, m, head[b:b + MOVE_BLOCK], ws)
        carry = int(min(head.max(), m)) if split <= live_move else m
        both(lambda: _sample_moves(ctx, 0, split, 0), lambda: _sample_moves(ctx, split, n, carry))
    else:
        _sample_moves(ctx, 0, n, 0)
    q, qd, qdd, qddd = out[0].T, out[1].T, out[2].T, out[3].T
    return Trajectory(t, q, qd, qdd, qddd, move_out, rate)


def _sample_moves(ctx, lo0: int, hi0: int, carry: int) -> None:
    """``sample``'s work on moves lo0 .. hi0 - 1 (whole MOVE_BLOCKs but the last), their samples
    starting at ``carry`` (the first sample of move lo0 given the moves before it)."""
    t, t_start, rate, m, n, p, plan, k, rates, live_move, live_phase, out, move_out = ctx
    ws = _Work(hi0 - lo0)
    for lo in range(lo0, hi0, MOVE_BLOCK):
        hi = min(lo + MOVE_BLOCK, hi0)
        nb = hi - lo
        # first sample of each move (and of the next block), nondecreasing; none after the
        # last live move
        fm = ws.fm[:nb + 1]
        _first_samples(t_start[lo:hi + 1], rate, m, fm[:len(t_start[lo:hi + 1])], ws)
        if hi == n:
            fm[-1] = m
        fm[0] = max(fm[0], carry)
        np.maximum.accumulate(fm, out=fm)
        if hi > live_move:
            fm[max(live_move + 1 - lo, 0):] = m
        carry = int(fm[-1])
        # the moves of the block that get a sample (move 0 and the last live move always): only
        # their pieces are worked out
        has = np.greater(fm[1:], fm[:-1], out=ws.mask[:nb])
        if lo == 0:
            has[0] = True
        if lo <= live_move < hi:
            has[live_move - lo] = True
        nsel = int(np.count_nonzero(has))
        if nsel == 0 or fm[0] == fm[-1]:
            continue
        if nsel > nb // 2:
            sel, ns, fms = slice(lo, hi), nb, fm
        else:
            sel = np.flatnonzero(has) + lo
            ns, fms = nsel, np.append(fm[sel - lo], fm[-1])
        # pieces phase by phase: table[q, ph, i] is quantity q of piece ph of move i
        table = ws.table[:25 * ns].reshape(5, 5, ns)
        p.sampling_table(sel, t_start, table.transpose(0, 2, 1), ws.f[0, :ns], ws.f[1, :ns])
        first = ws.first[:5 * ns].reshape(5, ns)
        first[0] = fms[:-1]                             # a move's piece 0 starts with it
        _first_samples(table[0, 1:], rate, m, first[1:], ws)
        np.minimum(first[1:], fms[1:], out=first[1:])   # (guard: none after the next move's)
        if lo <= live_move < hi:                        # nothing after the last live piece
            pos = live_move - lo if isinstance(sel, slice) else int(np.searchsorted(sel, live_move))
            first[live_phase + 1:, pos] = m
        # per move: dq/ds (m per mm of path) and the joint position at the move's start (m)
        joint = ws.joint[:, :ns]
        ub = plan.u[sel]
        joint[:3] = 0.0
        for i in range(3):
            for c in range(3):
                if rates[c, i] != 0.0:
                    joint[i] += ub[:, c] * rates[c, i]
        np.divide(k.inverse(plan.start[sel]).T, 1000.0, out=joint[3:])
        still = [i for i in range(3) if not joint[i].any()]
        _sample_block(t, fms, first.reshape(-1), table.reshape(5, -1), joint, ws,
                      lo if isinstance(sel, slice) else sel, out, move_out, still)


def _sample_block(t, fm, first, coef, joint, ws, moves, out, move_out, still=()):
    """The samples fm[0] .. fm[-1] - 1 of one block of ns moves, SAMPLE_BLOCK at a time. Move i
    holds samples fm[i] .. fm[i + 1] - 1; its piece ph is column ph * ns + i of ``first`` (its
    first sample) and of ``coef`` (5 rows: g, s0, v0, c2, c3); ``joint`` (6, ns) the moves'
    dq/ds and start q; ``moves`` the plan row of the block's move 0 (an int), or of each of its
    moves (an array); ``still`` the joints that no move of the block moves (their rates stay 0)."""
    ns = len(fm) - 1
    for c0 in range(int(fm[0]), int(fm[-1]), SAMPLE_BLOCK):
        c1 = min(c0 + SAMPLE_BLOCK, int(fm[-1]))
        w = c1 - c0
        # moves ml .. mh - 1 hold samples c0 .. c1 - 1 (fm[ml] <= c0 < fm[ml + 1], fm[mh - 1] <
        # c1 <= fm[mh])
        ml = int(np.searchsorted(fm, c0, side="right")) - 1
        mh = int(np.searchsorted(fm, c1, side="left"))
        if w < 20 * (mh - ml):     # under 4 samples per piece: count piece starts, cumsum
            st = np.subtract(first.reshape(5, ns)[:, ml:mh], c0)
            np.clip(st, 0, w, out=st)
            pc = np.cumsum(np.bincount(st.reshape(-1), minlength=w + 1)[:w], out=ws.piece[:w])
            pc += 5 * ml - 1                            # the piece in time order: 5 i + ph
            mc = np.floor_divide(pc, 5, out=ws.move[:w])
            idx = np.multiply(pc, ns, out=pc)           # its column ph ns + i
            idx -= np.multiply(mc, 5 * ns - 1, out=ws.tmp[:w].view(np.intp))
            c = np.take(coef, idx, axis=1, mode="clip", out=ws.coef[:, :w])
            jq = np.take(joint, mc, axis=1, mode="clip", out=ws.jq[:, :w])
            if isinstance(moves, int):
                np.add(mc, moves, out=move_out[c0:c1], casting="unsafe")
            else:
                np.copyto(move_out[c0:c1], moves.take(mc, mode="clip"), casting="unsafe")
        else:                      # many: lay the pieces out (np.repeat is fast on runs)
            cols = (np.arange(ml, mh)[:, None] + np.arange(0, 5 * ns, ns)).reshape(-1)
            bounds = np.append(first.take(cols), fm[mh])
            cnt = np.diff(np.clip(bounds, c0, c1))
            c = np.repeat(coef.take(cols, axis=1), cnt, axis=1)
            cm = np.diff(np.clip(fm[ml:mh + 1], c0, c1))
            jq = np.repeat(joint[:, ml:mh], cm, axis=1)
            mv = np.arange(ml + moves, mh + moves) if isinstance(moves, int) else moves[ml:mh]
            move_out[c0:c1] = np.repeat(mv, cm)
        dt, s0, v0, c2, c3 = c
        np.subtract(t[c0:c1], dt, out=dt)               # dt = t - g
        # s = s0 + v0 dt + a0 dt^2 / 2 + j dt^3 / 6 and its derivatives (Profile.pieces)
        path = ws.path[:, :w]
        sv, vel, acc, jerk = path
        np.multiply(c3, dt, out=sv)
        sv += c2
        sv *= dt
        sv += v0
        sv *= dt
        sv += s0                                        # s (path position from the move's start)
        j3dt = np.multiply(dt, 3.0, out=ws.tmp[:w])
        j3dt *= c3
        np.add(j3dt, c2, out=vel)
        vel += c2                                       # a0 + j dt / 2 (= 2 c2 + 3 c3 dt)
        np.add(vel, j3dt, out=acc)                      # a0 + j dt
        vel *= dt
        vel += v0                                       # v
        np.multiply(c3, 6.0, out=jerk)                  # jerk
        # all 12 outputs at once: (s, v, a, jerk) x dq/ds of each joint, then + q at the start
        blk = out[:, :, c0:c1]
        if still:
            for i in range(3):
                if i in still:
                    np.copyto(blk[0, i], jq[3 + i])
                else:
                    np.multiply(path, jq[i], out=blk[:, i])
                    blk[0, i] += jq[3 + i]
        else:
            np.multiply(path[:, None, :], jq[None, :3, :], out=blk)
            blk[0] += jq[3:]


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
