"""Sampling a plan: joint position, velocity, acceleration and jerk at a fixed rate, in SI.

Each move's profile is five polynomial pieces in path length s(t) (``Profile.pieces``); along the
move the machine position is start + u s, and the joints follow through the inverse kinematics
(``kinematics.py``: q1 = X - d, q2 = Y, q3 = Z for the gantry) and its Jacobian for the rates.
So each piece is a cubic per joint; sampling finds each sample's piece (the piece start times
are searched into the sorted sample times with np.searchsorted, equivalent to searching every
sample into the starts but O(pieces log samples), then ``np.repeat`` lays the pieces out over
the samples) and evaluates the cubics for all samples at once, one joint at a time. q, qd, qdd
and qddd are (M, 3) views of one (4, 3, M) block.
"""

from __future__ import annotations

import os
import tempfile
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


def sample(plan, machine, rate_hz: float) -> Trajectory:
    """Sample ``plan`` at ``rate_hz`` from t = 0 to its cycle time (samples k / rate_hz)."""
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
    t0, s0, v0, a0, j = p.pieces()
    dur = p.phase_durations().ravel()
    move = np.repeat(np.arange(n), 5)
    gstart = np.repeat(plan.t_start, 5) + t0
    live = dur > 0
    live[0] = True  # the first piece covers t = 0 even in a degenerate plan
    pk = np.flatnonzero(live)
    first = np.searchsorted(t, gstart[pk], side="left")
    first[0] = 0
    np.maximum.accumulate(first, out=first)  # guard against a 1-ulp step back between pieces
    counts = np.diff(first, append=m)
    sel = counts > 0
    pk, counts = pk[sel], counts[sel]
    mv = move[pk]

    # per-piece cubic coefficients per joint (SI): q = c0 + c1 dt + c2 dt^2 + c3 dt^3
    u = plan.u[mv]
    pos_mm = plan.start[mv] + u * s0[pk, None]
    uq = k.joint_rates(u) / 1000.0                      # dq/ds in m per mm of path
    coef = np.empty((13, len(pk)))                      # rows: t0, c0 (3), c1 (3), c2 (3), c3 (3)
    coef[0] = gstart[pk]
    coef[1:4] = (k.inverse(pos_mm) / 1000.0).T
    coef[4:7] = (uq * v0[pk, None]).T
    coef[7:10] = (uq * (a0[pk, None] / 2.0)).T
    coef[10:13] = (uq * (j[pk, None] / 6.0)).T
    piece = np.repeat(np.arange(len(pk)), counts)       # the piece of every sample
    dt = t - coef[0][piece]
    out = np.empty((4, 3, m))                           # q, q', q'', q''' per joint
    for i in range(3):                                  # per joint (3), not per sample
        c0, c1, c2, c3 = (coef[r + i][piece] for r in (1, 4, 7, 10))
        jerk, acc, vel, pos = out[3, i], out[2, i], out[1, i], out[0, i]
        np.multiply(c3, 6.0, out=jerk)
        np.multiply(jerk, dt, out=acc)
        acc += c2
        acc += c2
        np.multiply(c3, dt, out=vel)
        vel *= 3.0
        vel += c2
        vel += c2
        vel *= dt
        vel += c1
        np.multiply(c3, dt, out=pos)
        pos += c2
        pos *= dt
        pos += c1
        pos *= dt
        pos += c0
    q, qd, qdd, qddd = out[0].T, out[1].T, out[2].T, out[3].T
    return Trajectory(t, q, qd, qdd, qddd, mv.astype(np.int32)[piece], rate)


def _columns(traj: Trajectory):
    names, cols = ["t_s"], [traj.t]
    for i, jn in enumerate(traj.joint_names):
        idx = jn[1:] if jn.startswith("q") else str(i + 1)
        names += [f"q{idx}_m", f"qd{idx}_m_s", f"qdd{idx}_m_s2", f"qddd{idx}_m_s3"]
        cols += [traj.q[:, i], traj.qd[:, i], traj.qdd[:, i], traj.qddd[:, i]]
    return names, cols


def _atomic_write(path, write):
    path = os.fspath(path)
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".traj-", dir=d)
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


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
