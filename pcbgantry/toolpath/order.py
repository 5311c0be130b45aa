"""Order paths to cut tool-up travel: nearest neighbour over path ends, then 2-opt.

Travel is the straight tool-up distance from ``start_xy`` to the first path's entry and from each
path's exit to the next one's entry (no return home). An open path may be entered at either end
(it is then reversed); a closed loop may be entered at any of its vertices (it is then rotated,
and exits where it entered).

Nearest neighbour (greedy): from where the tool is, always the nearest entry point of a path not
yet visited; of equally near ones the lower point index (points are numbered path by path, in
input order). One exact k-nearest query over all entry points (``knn.knn``: a numpy grid, no
scipy) gives each point its list; a step scans the list of the point it left from for the first
one still unvisited, and only when all are taken asks ``knn.NearestAlive`` (a grid of the
unvisited points, scanned ring by ring): O(n) steps of a few Python operations. 2-opt then
reverses stretches of the tour (each reversed path flips its direction) with candidate pairs
from the same neighbour lists, scoring all candidate moves at once with numpy and applying the
best non-overlapping ones per round, until no move improves or the time budget is spent.
"""

from __future__ import annotations

import gc
import time
from array import array
from bisect import bisect_right
from operator import attrgetter

import numpy as np

from .knn import NearestAlive, _segments, knn
from .paths import Path


class _Flat:
    """All paths' coordinates in one array: path i is xy[off[i]:off[i] + n[i]]; ``m`` counts a
    closed loop's distinct vertices (without a repeated closing one)."""

    def __init__(self, paths: list[Path]):
        cs = [p.coords for p in paths]
        self.n = np.fromiter(map(len, cs), dtype=np.int64, count=len(cs))
        self.off = np.cumsum(self.n) - self.n
        xy = None
        try:  # the usual case, (n, 2) float arrays: one concatenation
            xy = np.concatenate(cs) if cs else np.zeros((0, 2))
        except (ValueError, TypeError):
            pass
        if xy is None or xy.shape != (int(self.n.sum()), 2):
            cs = [np.asarray(c, dtype=float).reshape(-1, 2) for c in cs]
            self.n = np.fromiter(map(len, cs), dtype=np.int64, count=len(cs))
            self.off = np.r_[0, np.cumsum(self.n)[:-1]].astype(np.int64)
            xy = np.concatenate(cs) if cs else np.zeros((0, 2))
        self.xy = np.ascontiguousarray(xy, dtype=float)
        self.loop = np.fromiter(map(attrgetter("closed"), paths), dtype=bool, count=len(paths)) & (self.n > 2)
        # (np.take gathers rows of an (n, 2) array several times faster than fancy indexing)
        self.entry = np.take(self.xy, self.off, axis=0)
        self.exit = np.take(self.xy, self.off + self.n - 1, axis=0)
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
        d = f.xy[1:] - f.xy[:-1]
        d *= d
        cs = np.empty(len(d) + 1)
        cs[0] = 0.0
        seg = np.add(d[:, 0], d[:, 1], out=cs[1:])
        np.sqrt(seg, out=seg)
        np.cumsum(seg, out=seg)  # (in place: each sum reads its own element before the write)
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
    return np.take(f.xy, idx, axis=0), owner, vert, first, first + counts


def _dist(dx: np.ndarray, dy: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Lengths of the vectors (dx, dy), in place in dx (or in ``out``)."""
    dx *= dx
    dy *= dy
    dx += dy
    return np.sqrt(dx, out=dx if out is None else out)


def _neighbour_lists(xy, owner, first, last, k_list: int = 8) -> np.ndarray:
    """Each entry point's nearest entry points (itself first, ties by index), ``k_list`` plus
    about as many as a path has on average (room for the path's own points)."""
    n_pts, n_paths = len(xy), len(first)
    kl = min(k_list + -(-n_pts // max(n_paths, 1)), n_pts)
    return knn(xy, kl)[1]


def _nearest_neighbour(xy, owner, first, last, is_loop, start, nb) -> np.ndarray:
    """Greedy tour: indices into ``xy`` of the entry point chosen for each path, in visiting order.

    Each step goes to the nearest entry point of a path not yet visited (ties: the lower point
    index). Where a path is left is itself one of the points, so a step scans that point's list
    of nearest points ``nb`` (from ``_neighbour_lists``); only when all of them are taken does
    it ask a grid of the points not yet taken (``knn.NearestAlive``), exact too.
    """
    n_paths, n_pts = len(first), len(xy)
    per_path = int((last - first).max())
    kl = nb.shape[1]
    # row r of the lists is nbr[r * kl:(r + 1) * kl] (row -1, the start, is empty); a path's own
    # points never lead on: they point at a dead slot. (array, not lists: no million Python ints
    # to make, and a step makes only the few it looks at)
    nbr = array("q", np.where(owner[nb] == owner[:, None], n_pts, nb).astype(np.int64).tobytes())
    alive = bytearray(b"\x01") * n_pts + b"\x00"  # the extra slot stays dead
    fallback = NearestAlive(xy, alive)  # it reads the same bytes, so it sees every update
    # per point: the range of its path's points (all die together) and where the tool leaves
    # the path when it enters there (an open path's other end; a loop, or a single point, itself)
    cnt = last - first
    lo_l = array("q", first[owner].astype(np.int64).tobytes())
    hi_l = array("q", last[owner].astype(np.int64).tobytes())
    opp = first[owner] + last[owner] - 1 - np.arange(n_pts)
    leave = np.where(is_loop[owner] | (cnt[owner] == 1), np.arange(n_pts), opp)
    leave_l = array("q", leave.astype(np.int64).tobytes())
    zeros = [bytes(i) for i in range(per_path + 1)]
    chosen = array("q", bytes(8 * n_paths))
    left = n_pts  # points alive
    here = -1  # the point where the tool is (-1: the start)
    for step in range(n_paths):
        o = here * kl
        for q in nbr[o:o + kl]:
            if alive[q]:
                break
        else:
            q = fallback.nearest(xy[here] if here >= 0 else start, left)
            if q < 0:
                raise RuntimeError("nearest neighbour lost track of unvisited points")
        chosen[step] = q
        a = lo_l[q]
        b = hi_l[q]
        alive[a:b] = zeros[b - a]
        left -= b - a
        here = leave_l[q]
    return np.frombuffer(chosen, dtype=np.int64).copy()


def _end_neighbours(nb_pts, a_pt, b_pt, n_pts, ends, k):
    """2-opt candidate lists, mostly from the greedy pass's neighbour lists (``nb_pts``: the
    nearest entry points of each entry point): for end 2k (A, the entry of the path at initial
    position k + 1, entry point ``a_pt[k]``, coordinates ``ends[2k]``) and 2k+1 (B, its exit,
    ``b_pt[k]``), the ends among the entry points near it (a loop's or a single point's A and B
    are the same point and both come). Where that leaves fewer than ``k`` (entry points that are
    no ends, e.g. the other vertices of a large loop, took the room) the row is the ``k`` nearest
    ends instead, found afresh. Returns (2n, W) end ids, 2n where there is none."""
    n = len(a_pt)
    sentinel = 2 * n
    end_a = np.full(n_pts + 1, sentinel, dtype=np.int64)
    end_b = np.full(n_pts + 1, sentinel, dtype=np.int64)
    end_a[a_pt] = 2 * np.arange(n)
    end_b[b_pt] = 2 * np.arange(n) + 1
    pt = np.empty(2 * n, dtype=np.int64)
    pt[0::2], pt[1::2] = a_pt, b_pt
    near = np.take(nb_pts, pt, axis=0)
    ea, eb = np.take(end_a, near), np.take(end_b, near)
    is_a = ea < sentinel
    both = is_a & (eb < sentinel)  # an entry point that is its path's A and B
    if both.any():  # then its B comes too, in a second block of columns
        kl = near.shape[1]
        nb = np.empty((2 * n, 2 * kl), dtype=np.int64)
        np.copyto(nb[:, :kl], np.where(is_a, ea, eb))
        np.copyto(nb[:, kl:], np.where(both, eb, sentinel))
    else:
        nb = np.where(is_a, ea, eb)
    k = min(k, 2 * n)
    if nb.shape[1] < k:
        nb = np.concatenate([nb, np.full((2 * n, k - nb.shape[1]), sentinel)], axis=1)
    rows = np.flatnonzero(np.count_nonzero(nb < sentinel, axis=1) < k)
    if len(rows):
        nb[rows] = sentinel
        nb[rows, :k] = knn(ends, k, ends[rows], exact=False)[1]
    return nb


# positions whose 2-opt candidates are evaluated together (a block's arrays: its positions x the
# neighbour list width)
_TWO_OPT_BLOCK = 1 << 15


def _gaining(c0, c1, tour):
    """Of the moves (min(c0, c1), max(c0, c1)), those that shorten the tour: (i, j, gain), in
    the order given. ``tour``: entry and exit coordinates per position, edge lengths, n."""
    ax, ay, bx, by, edge, n = tour
    i, j = np.minimum(c0, c1), np.maximum(c0, c1)
    keep = j > i
    i, j = np.compress(keep, i), np.compress(keep, j)
    i1 = i + 1
    jn = np.minimum(j + 1, n)
    inner = j < n
    bxi, byi = np.take(bx, i), np.take(by, i)
    axi, ayi = np.take(ax, i1), np.take(ay, i1)
    bxj, byj = np.take(bx, j), np.take(by, j)
    axj, ayj = np.take(ax, jn), np.take(ay, jn)
    old = np.take(edge, i)
    old += np.take(edge, j)
    new = _dist(bxi - bxj, byi - byj)
    new += np.where(inner, _dist(axi - axj, ayi - ayj), 0.0)
    gain = old - new
    good = np.flatnonzero(gain > 1e-9)
    return i[good], j[good], gain[good]


def _two_opt(A, B, order, flip, nb, nb0, deadline, max_rounds):
    """2-opt over positions 1..n (position 0 is the start, fixed). A/B: entry/exit per position.

    Move (i, j), i < j: reverse positions i+1..j; the edges B_i->A_{i+1} and B_j->A_{j+1} become
    B_i->B_j and A_{i+1}->A_{j+1} (no edge after the last position). Candidates come from
    neighbour lists of the path ends, made once: ``nb`` (2n, W) holds, for end 2k (the A end of
    the path at initial position k + 1) and 2k+1 (its B end), ends near it (2n: none); ``nb0``
    the ends near the start. A round keeps the pairs whose ends are, in the current directions,
    both exits (B-B) or both entries (A-A). Returns rounds and moves applied.
    """
    n = len(A) - 1
    rounds = moves = 0
    if n < 2:
        return rounds, moves
    kq = nb.shape[1]
    pid = np.arange(n)  # path ids are the initial positions - 1
    path_at = np.r_[-1, pid]  # position -> path id
    rev = np.zeros(n, dtype=bool)  # path id -> currently reversed against its initial direction
    while rounds < max_rounds and (rounds == 0 or time.process_time() < deadline):
        rounds += 1
        pos = np.empty(n + 1, dtype=np.int64)
        pos[path_at[1:]] = np.arange(1, n + 1)
        pos[n] = 0
        # index (0 = A, 1 = B) of each path's current exit end; 2 for "no path": never matches
        ex_end = np.r_[(~rev).astype(np.int64), 2]
        rows_b = 2 * path_at[1:] + ex_end[path_at[1:]]
        rows_a = 2 * path_at[1:] + 1 - ex_end[path_at[1:]]
        # which ends (end id 2 * path + 0/1) are now exits, which entries (the none id 2n: neither)
        is_exit = np.zeros(2 * n + 1, dtype=bool)
        is_exit[rows_b] = True
        is_entry = np.zeros(2 * n + 1, dtype=bool)
        is_entry[rows_a] = True
        ax, ay, bx, by = A[:, 0].copy(), A[:, 1].copy(), B[:, 0].copy(), B[:, 1].copy()
        # the tour's edges B_i -> A_i+1 (none after the last position): the old lengths
        edge = np.zeros(n + 1)
        _dist(bx[:-1] - ax[1:], by[:-1] - ay[1:], out=edge[:-1])
        tour = (ax, ay, bx, by, edge, n)
        # the candidates a block of positions at a time, keeping only the moves that gain: the
        # round's memory is the block's and the gaining moves', not positions x list width
        parts = []
        for s in range(0, n, _TWO_OPT_BLOCK):
            # B-B: exit of position i near exit of position j
            # (np.take and np.compress: several times faster than fancy and boolean indexing here)
            nbb = np.take(nb, rows_b[s:s + _TWO_OPT_BLOCK], axis=0).ravel()
            m = np.take(is_exit, nbb)
            parts.append(_gaining(np.flatnonzero(m) // kq + 1 + s, np.take(pos, np.compress(m, nbb) >> 1), tour))
        for s in range(0, n, _TWO_OPT_BLOCK):
            # A-A: entry of position i+1 near entry of position j+1
            nba = np.take(nb, rows_a[s:s + _TWO_OPT_BLOCK], axis=0).ravel()
            m = np.take(is_entry, nba)
            parts.append(_gaining(np.flatnonzero(m) // kq + s, np.take(pos, np.compress(m, nba) >> 1) - 1, tour))
        # the start's exit near exits; and reversing the whole tail from any position
        m0 = (nb0 % 2) == ex_end[nb0 // 2]
        j0 = pos[nb0[m0] // 2]
        parts.append(_gaining(np.concatenate([np.zeros(len(j0), dtype=np.int64), np.arange(n)]),
                              np.concatenate([j0, np.full(n, n)]), tour))
        i = np.concatenate([p[0] for p in parts])
        j = np.concatenate([p[1] for p in parts])
        gain = np.concatenate([p[2] for p in parts])
        if len(gain) == 0:
            break
        good = np.argsort(-gain, kind="stable")
        # best first, skipping moves whose positions a..b+1 meet those of one already taken:
        # the taken ranges are disjoint, kept sorted by start (lo) with their ends (hi)
        lo, hi = [], []
        for a, b in zip(i[good].tolist(), j[good].tolist()):
            t = bisect_right(lo, b + 1)
            if t and hi[t - 1] >= a:
                continue
            lo.insert(t, a)
            hi.insert(t, b + 1)
        # each move taken reverses positions a+1..b; the ranges are disjoint, so the reversals
        # commute: one permutation of the positions does them all (position p of a range takes
        # what was at a + 1 + b - p, its ends swapped, its direction flipped)
        a = np.array(lo, dtype=np.int64) + 1
        b1 = np.array(hi, dtype=np.int64)
        at = _segments(a, b1 - a)
        perm = np.arange(n + 1)
        perm[at] = np.repeat(a + b1 - 1, b1 - a) - at
        turned = np.zeros(n + 1, dtype=bool)
        turned[at] = True
        Ap, Bp = np.take(A, perm, axis=0), np.take(B, perm, axis=0)
        A[:] = np.where(turned[:, None], Bp, Ap)
        B[:] = np.where(turned[:, None], Ap, Bp)
        order[:] = order[perm]
        flip[:] = flip[perm] ^ turned
        path_at[:] = path_at[perm]
        rev[path_at[at]] ^= True
        moves += len(lo)
    return rounds, moves


def order_paths(paths: list[Path], start_xy=(0.0, 0.0), *, time_budget_s: float = 1.0,
                neighbours: int = 8, max_rounds: int = 200) -> tuple[list[Path], dict]:
    """Reorder (and reverse or rotate) ``paths`` to shorten travel; returns (paths, stats).

    stats: travel_before_mm (input order and direction), travel_nn_mm, travel_after_mm, n_paths,
    two_opt_rounds, two_opt_moves, time_s. The result is never longer than the input order.
    """
    # No garbage collector passes meanwhile: the greedy pass's cell lists and the output's path
    # copies are tens of thousands of small objects, none in a cycle, and every pass they set
    # off walks all the objects the process holds (on a large board a tenth of the time).
    was = gc.isenabled()
    gc.disable()
    try:
        return _order_paths(paths, start_xy, time_budget_s, neighbours, max_rounds)
    finally:
        if was:
            gc.enable()


def _order_paths(paths, start_xy, time_budget_s, neighbours, max_rounds):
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
    nb_pts = _neighbour_lists(xy, owner, first, last, k_list=neighbours)
    chosen = _nearest_neighbour(xy, owner, first, last, loop, start, nb_pts)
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
    b_pt = np.where(~loop[order] & (last[order] - first[order] == 2),
                    np.where(flip, first[order], last[order] - 1), chosen)
    ends = np.empty((2 * n, 2))
    ends[0::2], ends[1::2] = entry, exit_
    nb = _end_neighbours(nb_pts, chosen, b_pt, len(xy), ends, neighbours + 1)
    nb0 = knn(ends, min(neighbours, 2 * n), start)[1][0]  # the start's neighbours
    rounds, moves = _two_opt(A, B, ordx, flipx, nb, nb0, deadline, max_rounds)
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
        gi = np.arange(int(cnt.sum())) + np.repeat(f.off[ps] - base, cnt)  # the loops' vertices
        pxy = np.take(f.xy, gi, axis=0)
        px, py = pxy[:, 0].copy(), pxy[:, 1].copy()
        cost = _dist(px - np.repeat(B[sel - 1, 0], cnt), py - np.repeat(B[sel - 1, 1], cnt))
        nxt = np.minimum(sel + 1, n)
        to_next = _dist(px - np.repeat(A[nxt, 0], cnt), py - np.repeat(A[nxt, 1], cnt))
        cost += np.where(np.repeat(sel + 1 <= n, cnt), to_next, 0.0)
        # the cheapest vertex of each loop (the first of equals)
        grp = np.repeat(np.arange(len(sel)), cnt)
        hit = np.flatnonzero(cost == np.repeat(np.minimum.reduceat(cost, base), cnt))
        firsts = hit[np.r_[True, grp[hit][1:] != grp[hit][:-1]]]
        A[sel, 0] = B[sel, 0] = px[firsts]
        A[sel, 1] = B[sel, 1] = py[firsts]
        rot_of[ps] = firsts - base
    after = float(np.hypot(*(A[1:] - B[:-1]).T).sum())
    if after > before:  # the input order was better: keep it
        out, after = list(paths), before
    else:
        ps = ordx[1:]
        fl = flipx[1:]
        lp = loop[ps]
        # a path keeps its own object when its coordinates come out as they went in (not reversed;
        # a loop not rotated and with its closing vertex); the others get new coordinates, as
        # indices into the flat array, gathered at once
        same = np.where(lp, (rot_of[ps] == 0) & (f.n[ps] == f.m[ps] + 1), ~fl)
        out = list(map(paths.__getitem__, ps.tolist()))
        ch = np.flatnonzero(~same)
        if len(ch):
            pc, lc = ps[ch], lp[ch]
            mc = f.m[pc]
            ln = np.where(lc, mc + 1, f.n[pc])  # a loop gets its closing vertex back
            stops = np.cumsum(ln)
            # vertex index = first + step * k (k: rank of the vertex written): a reversed path
            # from its last vertex back, a loop from its entry vertex on, wrapping past its last
            # distinct one
            step = np.where(lc, 1, -1)
            first_v = f.off[pc] + np.where(lc, rot_of[pc], f.n[pc] - 1)
            idx = np.arange(int(stops[-1]))
            idx *= np.repeat(step, ln)
            idx += np.repeat(first_v - step * (stops - ln), ln)
            if lc.any():
                wrap = idx >= np.repeat(np.where(lc, f.off[pc] + mc, np.iinfo(np.int64).max), ln)
                idx -= np.repeat(mc, ln) * wrap
            big = np.take(f.xy, idx, axis=0)
            stops = stops.tolist()
            new = object.__new__
            for t, a, b in zip(ch.tolist(), [0] + stops[:-1], stops):
                p = out[t]  # a copy (every field), new coordinates: cheaper than dataclasses.replace
                d = p.__dict__.copy()
                d["coords"] = big[a:b]
                q = out[t] = new(type(p))
                q.__dict__ = d
    stats.update(
        travel_nn_mm=nn_travel,
        travel_after_mm=after,
        two_opt_rounds=rounds,
        two_opt_moves=moves,
        time_s=round(time.perf_counter() - t0, 4),
        cpu_s=round(time.process_time() - cpu0, 4),
    )
    return out, stats
