"""Order paths to cut tool-up travel: nearest neighbour over path ends, then 2-opt.

Travel is the straight tool-up distance from ``start_xy`` to the first path's entry and from each
path's exit to the next one's entry (no return home). An open path may be entered at either end
(it is then reversed); a closed loop may be entered at any of its vertices (it is then rotated,
and exits where it entered).

Nearest neighbour queries a k-d tree (scipy cKDTree) of all entry points for the k nearest and
takes the first still unvisited, widening k when all are taken and rebuilding the tree on the
unvisited points when half of it is used: O(n log n) in practice. 2-opt then reverses stretches
of the tour (each reversed path flips its direction) using neighbour lists, scoring all candidate
moves at once with numpy and applying the best non-overlapping ones per round, until no move
improves or the time budget is spent.
"""

from __future__ import annotations

import time
import numpy as np
from scipy.spatial import cKDTree

from .paths import Path


class _Flat:
    """All paths' coordinates in one array: path i is xy[off[i]:off[i] + n[i]]; ``m`` counts a
    closed loop's distinct vertices (without a repeated closing one)."""

    def __init__(self, paths: list[Path]):
        self.n = np.fromiter((len(p.coords) for p in paths), dtype=np.int64, count=len(paths))
        self.off = np.r_[0, np.cumsum(self.n)[:-1]].astype(np.int64)
        self.xy = (np.concatenate([np.asarray(p.coords, dtype=float).reshape(-1, 2) for p in paths])
                   if paths else np.zeros((0, 2)))
        self.loop = np.fromiter((p.closed for p in paths), dtype=bool, count=len(paths)) & (self.n > 2)
        self.entry = self.xy[self.off]
        self.exit = self.xy[self.off + self.n - 1]
        self.m = self.n - (self.loop & np.all(self.entry == self.exit, axis=1))


def _ends(paths: list[Path]) -> tuple[np.ndarray, np.ndarray]:
    f = _Flat(paths)
    return f.entry, f.exit


def travel_mm(paths: list[Path], start_xy=(0.0, 0.0)) -> float:
    """Tool-up travel following ``paths`` in the given order and direction."""
    if not paths:
        return 0.0
    entry, exit_ = _ends(paths)
    frm = np.vstack([np.asarray(start_xy, dtype=float).reshape(1, 2), exit_[:-1]])
    return float(np.hypot(*(entry - frm).T).sum())


LOOP_SAMPLES = 8  # at most this many entry candidates per closed loop for the greedy pass
# ... and about one per LOOP_SAMPLE_MM of its perimeter (a small loop, e.g. a pad ring, gets one:
# entering it anywhere costs at most its size, and every loop's entry vertex is re-picked after
# 2-opt among all its vertices)
LOOP_SAMPLE_MM = 2.0


def _entry_points(f: _Flat):
    """Candidate entry points: both ends of an open path, some vertices of a loop.

    Returns (xy, path index, vertex index; -1 = the far end of an open path, i.e. reversed),
    grouped by path, and each path's [first, last) range in them. Vectorised over all paths.
    """
    n = len(f.n)
    counts = np.minimum(f.n, 2)
    if f.loop.any():
        li = np.flatnonzero(f.loop)
        m = f.m[li]
        seg = np.hypot(*np.diff(f.xy, axis=0).T)
        cs = np.r_[0.0, np.cumsum(seg)]
        perim = cs[f.off[li] + f.n[li] - 1] - cs[f.off[li]]
        s = np.clip(np.ceil(perim / LOOP_SAMPLE_MM - 1e-9).astype(np.int64), 1, LOOP_SAMPLES)
        counts[li] = np.minimum(s, m)
    first = np.r_[0, np.cumsum(counts)[:-1]].astype(np.int64)
    owner = np.repeat(np.arange(n), counts)
    j = np.arange(len(owner)) - first[owner]  # rank of the point within its path
    vert = j.copy()
    far = ~f.loop[owner] & (j == 1)
    vert[far] = -1
    lp = f.loop[owner]
    if lp.any():
        o = owner[lp]
        c = counts[o]
        vert[lp] = np.where(c > 1, (j[lp] * (f.m[o] - 1)) // np.maximum(c - 1, 1), 0)
    idx = f.off[owner] + np.where(far, f.n[owner] - 1, vert)
    return f.xy[idx], owner, vert, first, first + counts


def _with_coords(p: Path, coords: np.ndarray) -> Path:
    """A copy of ``p`` (every field) with other coordinates; cheaper than dataclasses.replace."""
    q = object.__new__(type(p))
    q.__dict__.update(p.__dict__)
    q.coords = coords
    return q


def _nearest_neighbour(xy, owner, first, last, is_loop, start, k_list: int = 8) -> np.ndarray:
    """Greedy tour: indices into ``xy`` of the entry point chosen for each path, in visiting order.

    Where a path is left is itself one of the points, so each point's ``k_list`` nearest are
    found once for all (one vectorised query) and a step scans that list; only when all of them
    are taken does it query a tree of the unvisited points (rebuilt when half of it is taken).
    """
    n_paths, n_pts = len(first), len(xy)
    per_path = int((last - first).max())
    kl = min(k_list + per_path, n_pts)
    nb = cKDTree(xy).query(xy, kl)[1].reshape(n_pts, kl)
    nb[owner[nb] == owner[:, None]] = n_pts  # a path's own points never lead on: point at a dead slot
    nbr = nb.tolist()
    alive = bytearray(b"\x01") * n_pts + b"\x00"
    owner_l, first_l, last_l = owner.tolist(), first.tolist(), last.tolist()
    loop_l = is_loop.tolist()
    ids = np.arange(n_pts)  # fallback tree index -> point index
    tree = None
    dead_in_tree = 0
    chosen = [0] * n_paths
    here = -1  # the point where the tool is (-1: the start)
    for step in range(n_paths):
        hit = -1
        if here >= 0:
            for q in nbr[here]:
                if alive[q]:
                    hit = q
                    break
        if hit < 0:
            if tree is None or dead_in_tree * 2 > len(ids):
                ids = np.flatnonzero(np.frombuffer(bytes(alive[:n_pts]), dtype=np.uint8))
                tree = cKDTree(xy[ids])
                dead_in_tree = 0
            cur = xy[here] if here >= 0 else start
            k = 8
            while hit < 0:
                kk = min(k, len(ids))
                idx = np.atleast_1d(tree.query(cur, kk)[1])
                for t in idx.tolist():
                    if t < len(ids) and alive[ids[t]]:
                        hit = int(ids[t])
                        break
                if kk >= len(ids) and hit < 0:
                    raise RuntimeError("nearest neighbour lost track of unvisited points")
                k *= 4
        p = owner_l[hit]
        chosen[step] = hit
        a, b = first_l[p], last_l[p]
        alive[a:b] = bytes(b - a)
        dead_in_tree += b - a
        # an open path entered at one end leaves at the other; a loop or a hit where it entered
        here = hit if (loop_l[p] or b - a == 1) else a + b - 1 - hit
    return np.array(chosen, dtype=np.int64)


def _two_opt(A, B, order, flip, neighbours, deadline, max_rounds):
    """2-opt over positions 1..n (position 0 is the start, fixed). A/B: entry/exit per position.

    Move (i, j), i < j: reverse positions i+1..j; the edges B_i->A_{i+1} and B_j->A_{j+1} become
    B_i->B_j and A_{i+1}->A_{j+1} (no edge after the last position). Candidates come from one
    neighbour query over all path ends (and the start), made once: a round keeps the pairs whose
    ends are, in the current directions, both exits (B-B) or both entries (A-A).
    Returns rounds and moves applied.
    """
    n = len(A) - 1
    rounds = moves = 0
    if n < 2:
        return rounds, moves
    # ends of path at position 1..n: point 2*k is A, 2*k+1 is B, k = index of the path (pid)
    pid = np.arange(n)  # path ids are the initial positions - 1
    ends = np.empty((2 * n, 2))
    ends[0::2], ends[1::2] = A[1:], B[1:]
    kq = min(neighbours + 1, 2 * n)
    tree = cKDTree(ends)
    nb = tree.query(ends, kq)[1].reshape(2 * n, kq)
    nb0 = np.atleast_1d(tree.query(A[0], min(neighbours, 2 * n))[1])  # the start's neighbours
    path_at = np.r_[-1, pid]  # position -> path id
    rev = np.zeros(n, dtype=bool)  # path id -> currently reversed against its initial direction
    while rounds < max_rounds and (rounds == 0 or time.process_time() < deadline):
        rounds += 1
        pos = np.empty(n, dtype=np.int64)
        pos[path_at[1:]] = np.arange(1, n + 1)
        ex_end = (~rev).astype(np.int64)  # index (0 = A, 1 = B) of each path's current exit end
        rows_b = 2 * path_at[1:] + ex_end[path_at[1:]]
        rows_a = 2 * path_at[1:] + 1 - ex_end[path_at[1:]]
        q, e = nb // 2, nb % 2
        # B-B: exit of position i near exit of position j
        m = e[rows_b] == ex_end[q[rows_b]]
        ib = np.repeat(np.arange(1, n + 1), kq)[m.ravel()]
        jb = pos[q[rows_b][m]]
        # A-A: entry of position i+1 near entry of position j+1
        m = e[rows_a] == 1 - ex_end[q[rows_a]]
        ia = np.repeat(np.arange(0, n), kq)[m.ravel()]
        ja = pos[q[rows_a][m]] - 1
        # the start's exit near exits; and reversing the whole tail from any position
        m0 = (nb0 % 2) == ex_end[nb0 // 2]
        j0 = pos[nb0[m0] // 2]
        c0 = np.concatenate([ib, ia, np.zeros(len(j0), dtype=np.int64), np.arange(n)])
        c1 = np.concatenate([jb, ja, j0, np.full(n, n)])
        i, j = np.minimum(c0, c1), np.maximum(c0, c1)
        keep = j > i
        i, j = i[keep], j[keep]
        old = np.hypot(*(B[i] - A[i + 1]).T)
        new = np.hypot(*(B[i] - B[j]).T)
        inner = j < n
        jn = np.minimum(j + 1, n)
        old = old + np.where(inner, np.hypot(*(B[j] - A[jn]).T), 0.0)
        new = new + np.where(inner, np.hypot(*(A[i + 1] - A[jn]).T), 0.0)
        gain = old - new
        good = np.flatnonzero(gain > 1e-9)
        if len(good) == 0:
            break
        good = good[np.argsort(-gain[good], kind="stable")]
        touched = np.zeros(n + 2, dtype=bool)
        applied = 0
        for g in good.tolist():
            a, b = int(i[g]), int(j[g])
            if touched[a:b + 2].any():
                continue
            touched[a:b + 2] = True
            s = slice(a + 1, b + 1)
            A[s], B[s] = B[s][::-1].copy(), A[s][::-1].copy()
            order[s] = order[s][::-1].copy()
            flip[s] = ~flip[s][::-1]
            path_at[s] = path_at[s][::-1].copy()
            rev[path_at[s]] = ~rev[path_at[s]]
            applied += 1
        moves += applied
    return rounds, moves


def order_paths(paths: list[Path], start_xy=(0.0, 0.0), *, time_budget_s: float = 1.0,
                neighbours: int = 8, max_rounds: int = 200) -> tuple[list[Path], dict]:
    """Reorder (and reverse or rotate) ``paths`` to shorten travel; returns (paths, stats).

    stats: travel_before_mm (input order and direction), travel_nn_mm, travel_after_mm, n_paths,
    two_opt_rounds, two_opt_moves, time_s. The result is never longer than the input order.
    """
    t0, cpu0 = time.perf_counter(), time.process_time()
    n = len(paths)
    start = np.asarray(start_xy, dtype=float).reshape(2)
    if n == 0:
        stats = {"n_paths": 0, "travel_before_mm": 0.0}
        stats.update(travel_nn_mm=0.0, travel_after_mm=0.0, two_opt_rounds=0, two_opt_moves=0, time_s=0.0)
        return [], stats
    f = _Flat(paths)
    before = float(np.hypot(*(f.entry - np.vstack([start, f.exit[:-1]])).T).sum())
    stats = {"n_paths": n, "travel_before_mm": before}
    loop = f.loop
    xy, owner, vert, first, last = _entry_points(f)
    chosen = _nearest_neighbour(xy, owner, first, last, loop, start)
    order = owner[chosen]
    # entry vertex per path; open paths: vertex -1 means entered at the far end
    v = vert[chosen]
    flip = (~loop[order]) & (v == -1)
    rot = np.where(loop[order], v, 0)
    entry = xy[chosen]
    exit_ = np.where((~loop[order] & (last[order] - first[order] == 2))[:, None],
                     np.where(flip[:, None], xy[first[order]], xy[last[order] - 1]), entry)
    A = np.vstack([start, entry])
    B = np.vstack([start, exit_])
    nn_travel = float(np.hypot(*(A[1:] - B[:-1]).T).sum())
    # positions 1..n: order/flip arrays with a dummy at 0 for the start
    ordx = np.r_[-1, order]
    flipx = np.r_[False, flip]
    deadline = cpu0 + time_budget_s  # CPU seconds, so a busy machine does not cut 2-opt short
    rounds, moves = _two_opt(A, B, ordx, flipx, neighbours, deadline, max_rounds)
    # 2-opt moved loops' neighbours: re-pick each loop's entry vertex among all its vertices (odd
    # then even positions, so a loop's neighbours are fixed while it moves)
    rot_of = np.zeros(n, dtype=np.int64)
    rot_of[order] = rot
    pos_loop = np.flatnonzero(loop[np.maximum(ordx, 0)] & (ordx >= 0))
    for parity in (1, 0):
        sel = pos_loop[pos_loop % 2 == parity]
        if len(sel) == 0:
            continue
        ps = ordx[sel]
        cnt = f.m[ps]
        base = np.r_[0, np.cumsum(cnt)[:-1]]
        grp = np.repeat(np.arange(len(sel)), cnt)
        k = np.arange(len(grp)) - base[grp]
        pts = f.xy[f.off[ps][grp] + k]
        prev = B[sel - 1][grp]
        nxt_ok = (sel + 1 <= n)[grp]
        nxt = A[np.minimum(sel + 1, n)][grp]
        cost = np.hypot(*(pts - prev).T) + np.where(nxt_ok, np.hypot(*(pts - nxt).T), 0.0)
        # the cheapest vertex of each loop (the first of equals)
        hit = np.flatnonzero(cost == np.minimum.reduceat(cost, base)[grp])
        firsts = hit[np.r_[True, grp[hit][1:] != grp[hit][:-1]]]
        A[sel] = B[sel] = pts[firsts]
        rot_of[ps] = firsts - base
    after = float(np.hypot(*(A[1:] - B[:-1]).T).sum())
    if after > before:  # the input order was better: keep it
        out, after = list(paths), before
    else:
        # every output path's coordinates as indices into the flat array, gathered at once
        ps = ordx[1:]
        fl = flipx[1:]
        lp = loop[ps]
        ln = np.where(lp, f.m[ps] + 1, f.n[ps])  # a loop gets its closing vertex back
        base = np.r_[0, np.cumsum(ln)[:-1]]
        grp = np.repeat(np.arange(n), ln)
        k = np.arange(len(grp)) - base[grp]
        pg = ps[grp]
        idx = np.where(lp[grp], (k + rot_of[pg]) % np.maximum(f.m[pg], 1),
                       np.where(fl[grp], f.n[pg] - 1 - k, k)) + f.off[pg]
        big = f.xy[idx]
        ends = np.cumsum(ln).tolist()
        coords = [big[a:b] for a, b in zip([0] + ends[:-1], ends)]
        out = []
        for p, c, changed in zip(ps.tolist(), coords, (lp | fl).tolist()):
            out.append(_with_coords(paths[p], c) if changed else paths[p])
    stats.update(
        travel_nn_mm=nn_travel,
        travel_after_mm=after,
        two_opt_rounds=rounds,
        two_opt_moves=moves,
        time_s=round(time.perf_counter() - t0, 4),
        cpu_s=round(time.process_time() - cpu0, 4),
    )
    return out, stats
