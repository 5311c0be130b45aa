"""Path ordering: NN + 2-opt shortens travel, keeps every path once, reverses/rotates correctly."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from pcbgantry.toolpath import Path, order_paths, travel_mm


def points(xy):
    return [Path(np.asarray(p, dtype=float).reshape(1, 2), "drill", f"hit {i}") for i, p in enumerate(xy)]


def brute_force(xy, start):
    """The exact shortest open tour from ``start`` through all points (all permutations at once)."""
    perms = np.array(list(itertools.permutations(range(len(xy)))))
    pts = np.concatenate([np.broadcast_to(start, (len(perms), 1, 2)), xy[perms]], axis=1)
    return float(np.hypot(*np.diff(pts, axis=1).transpose(2, 0, 1)).sum(axis=1).min())


def check_same_paths(inp, out):
    assert len(out) == len(inp)
    assert sorted(p.source for p in out) == sorted(p.source for p in inp)


def test_small_instances_near_optimum():
    rng = np.random.default_rng(7)
    ratios = []
    for _ in range(30):
        xy = rng.random((8, 2)) * 50
        out, st = order_paths(points(xy), (0, 0))
        opt = brute_force(xy, np.zeros(2))
        ratios.append(st["travel_after_mm"] / opt)
        assert st["travel_after_mm"] == pytest.approx(travel_mm(out, (0, 0)))
    print(f"n=8: mean ratio to optimum {np.mean(ratios):.4f}, worst {np.max(ratios):.4f}")
    assert np.mean(ratios) <= 1.03
    assert np.max(ratios) <= 1.10


def test_travel_after_never_worse_and_all_present():
    rng = np.random.default_rng(3)
    segs = rng.random((300, 2, 2)) * 100
    paths = [Path(s, "print", f"seg {i}") for i, s in enumerate(segs)]
    out, st = order_paths(paths, (0, 0))
    check_same_paths(paths, out)
    assert st["travel_after_mm"] <= st["travel_nn_mm"] <= st["travel_before_mm"]
    assert st["travel_after_mm"] == pytest.approx(travel_mm(out, (0, 0)))
    by_src = {p.source: p for p in paths}
    n_rev = 0
    for p in out:
        orig = by_src[p.source].coords
        if np.array_equal(p.coords, orig[::-1]):
            n_rev += 1
        else:
            np.testing.assert_array_equal(p.coords, orig)
    assert n_rev > 0  # some were entered at the far end


def test_already_optimal_order_is_kept():
    xy = np.c_[np.arange(1, 20), np.zeros(19)]
    paths = points(xy)
    out, st = order_paths(paths, (0, 0))
    assert st["travel_after_mm"] == pytest.approx(19.0)
    assert [p.source for p in out] == [p.source for p in paths]


def test_closed_loop_rotated_to_nearest_vertex():
    sq = np.array([[10, 10], [12, 10], [12, 12], [10, 12], [10, 10]], dtype=float)
    loop = Path(sq, "isolate", "loop", closed=True)
    out, st = order_paths([loop], (13, 13))
    c = out[0].coords
    np.testing.assert_array_equal(c[0], [12, 12])
    np.testing.assert_array_equal(c[0], c[-1])
    assert len(c) == len(sq)
    assert {tuple(v) for v in c} == {tuple(v) for v in sq}
    assert st["travel_after_mm"] == pytest.approx(np.hypot(1, 1))


def test_mixed_paths_and_empty():
    out, st = order_paths([], (0, 0))
    assert out == [] and st["travel_after_mm"] == 0
    rng = np.random.default_rng(5)
    paths = points(rng.random((50, 2)) * 30)
    paths += [Path(rng.random((4, 2)) * 30, "print", f"line {i}") for i in range(50)]
    ring = np.vstack([np.c_[np.cos(t := np.linspace(0, 2 * np.pi, 17)[:-1]), np.sin(t)] + 15])
    paths += [Path(np.vstack([ring, ring[:1]]) * (1 + 0.1 * i), "print", f"ring {i}", closed=True) for i in range(5)]
    out, st = order_paths(paths, (0, 0))
    check_same_paths(paths, out)
    assert st["travel_after_mm"] <= st["travel_before_mm"]
    assert st["travel_after_mm"] == pytest.approx(travel_mm(out, (0, 0)))


@pytest.mark.slow
def test_large_random_bhh():
    # Beardwood-Halton-Hammersley: an optimal tour of n uniform points in area A is ~0.7124 sqrt(nA)
    # (plus a boundary term at finite n); NN + 2-opt should be within ~25 percent of that.
    import time

    rng = np.random.default_rng(11)
    n, side = 20000, 100.0
    paths = points(rng.random((n, 2)) * side)
    t = time.process_time()
    out, st = order_paths(paths, (0, 0))
    cpu = time.process_time() - t
    ratio = st["travel_after_mm"] / np.sqrt(n * side * side)
    print(f"n={n}: cpu {cpu:.2f} s, travel/sqrt(nA) {ratio:.3f} (BHH 0.7124), stats {st}")
    assert 0.70 <= ratio <= 0.7124 * 1.25
    assert len(out) == n


def greedy_reference(xy, owner, first, last, is_loop, start):
    """The greedy pass by brute force: always the nearest entry point of a path not yet visited,
    ties to the lower point index (what order._nearest_neighbour documents)."""
    alive = np.ones(len(xy), bool)
    cur = np.asarray(start, float)
    chosen = []
    for _ in range(len(first)):
        dx, dy = xy[:, 0] - cur[0], xy[:, 1] - cur[1]
        d2 = np.where(alive, dx * dx + dy * dy, np.inf)
        q = int(np.flatnonzero(d2 == d2.min()).min())
        chosen.append(q)
        p = owner[q]
        alive[first[p]:last[p]] = False
        single = is_loop[p] or last[p] - first[p] == 1
        cur = xy[q] if single else xy[first[p] + last[p] - 1 - q]
    return np.array(chosen)


@pytest.mark.parametrize("seed", range(4))
def test_greedy_pass_is_exact_nearest_with_ties_by_index(seed):
    from pcbgantry.toolpath import order as O

    rng = np.random.default_rng(seed)
    # integer coordinates: many equal distances; drill hits, open paths, loops (several entries)
    paths = points(rng.integers(0, 30, (150, 2)))
    paths += [Path(rng.integers(0, 30, (int(rng.integers(2, 5)), 2)).astype(float), "print", f"l{i}")
              for i in range(150)]
    for i in range(40):
        c = rng.integers(0, 30, 2) + np.array([[0, 0], [3, 0], [3, 3], [0, 3], [0, 0]]) * (1 + i % 3)
        paths.append(Path(c.astype(float), "print", f"ring {i}", closed=True))
    f = O._Flat(paths)
    xy, owner, vert, first, last = O._entry_points(f)
    start = np.array([15.0, 15.0])
    got = O._nearest_neighbour(xy, owner, first, last, f.loop, start,
                               O._neighbour_lists(xy, owner, first, last))
    np.testing.assert_array_equal(got, greedy_reference(xy, owner, first, last, f.loop, start))
    out, st = order_paths(paths, (15, 15))
    check_same_paths(paths, out)
    assert st["travel_after_mm"] == pytest.approx(travel_mm(out, (15, 15)))


def test_loops_rotated_and_paths_reversed_correctly_on_a_large_board():
    rng = np.random.default_rng(8)
    paths = []
    for i in range(3000):
        o = rng.random(2) * 200
        if i % 3 == 0:
            t = np.linspace(0, 2 * np.pi, int(rng.integers(4, 30)), endpoint=False)
            ring = o + np.c_[np.cos(t), np.sin(t)] * rng.uniform(0.2, 3)
            paths.append(Path(np.vstack([ring, ring[:1]]), "isolate", f"ring {i}", closed=True))
        else:
            walk = o + np.cumsum(rng.normal(size=(int(rng.integers(1, 6)), 2)), axis=0)
            paths.append(Path(walk, "print", f"p {i}"))
    out, st = order_paths(paths, (0, 0), time_budget_s=0.05)
    check_same_paths(paths, out)
    assert st["travel_after_mm"] <= st["travel_nn_mm"] <= st["travel_before_mm"]
    assert st["travel_after_mm"] == pytest.approx(travel_mm(out, (0, 0)))
    by_src = {p.source: p for p in paths}
    for p in out:
        orig = by_src[p.source].coords
        if by_src[p.source].closed:
            m = len(orig) - 1
            np.testing.assert_array_equal(p.coords[0], p.coords[-1])
            r = int(np.flatnonzero((orig[:m] == p.coords[0]).all(axis=1))[0])
            np.testing.assert_array_equal(p.coords[:m], np.roll(orig[:m], -r, axis=0))
        elif not np.array_equal(p.coords, orig):
            np.testing.assert_array_equal(p.coords, orig[::-1])


def test_plan_does_not_depend_on_the_machines_speed(monkeypatch):
    """2-opt in a plan is bounded by work, not time: a slow clock gives the same moves."""
    from pathlib import Path as FsPath

    from pcbgantry.job import PlanOptions, run_plan
    from pcbgantry.machine import default_machine
    import pcbgantry.toolpath.order as order_mod

    sample = FsPath(__file__).resolve().parents[1] / "samples" / "blinky" / "blinky-F_Cu.gbr"
    opts = PlanOptions(coverage="off")
    fast = run_plan([str(sample)], default_machine(), opts)
    clock = iter(range(0, 10**9, 1000))
    monkeypatch.setattr(order_mod.time, "process_time", lambda: float(next(clock)))
    slow = run_plan([str(sample)], default_machine(), opts)
    assert fast.layers[0].travel["two_opt_rounds"] >= 2
    assert slow.layers[0].travel["two_opt_rounds"] == fast.layers[0].travel["two_opt_rounds"]
    assert np.array_equal(fast.moves.start, slow.moves.start) and np.array_equal(fast.moves.end, slow.moves.end)


# ----------------------------------------------------------------------------------------------
# order_paths against the implementation it replaced (commit caffba0), kept here as a reference:
# the stages that were rewritten for speed (flattening, entry points, 2-opt candidates and
# gains, the loops' re-pick, the output) as they were; knn (tested against brute force in
# test_knn.py) and the greedy pass (tested above against brute force) are the module's own.


def _ref_dist(dx, dy):
    dx *= dx
    dy *= dy
    dx += dy
    return np.sqrt(dx, out=dx)


class _RefFlat:
    def __init__(self, paths):
        cs = [np.asarray(p.coords, dtype=float).reshape(-1, 2) for p in paths]
        self.n = np.array([len(c) for c in cs], dtype=np.int64)
        self.off = np.r_[0, np.cumsum(self.n)[:-1]].astype(np.int64)
        self.xy = np.concatenate(cs)
        self.loop = np.array([bool(p.closed) for p in paths]) & (self.n > 2)
        self.entry = self.xy[self.off]
        self.exit = self.xy[self.off + self.n - 1]
        self.m = self.n - (self.loop & np.all(self.entry == self.exit, axis=1))


def _ref_entry_points(f):
    from pcbgantry.toolpath.order import LOOP_SAMPLE_MM, LOOP_SAMPLES

    n = len(f.n)
    counts = np.minimum(f.n, 2)
    if f.loop.any():
        li = np.flatnonzero(f.loop)
        m = f.m[li]
        dx, dy = np.diff(f.xy[:, 0]), np.diff(f.xy[:, 1])
        seg = np.sqrt(dx * dx + dy * dy)
        cs = np.r_[0.0, np.cumsum(seg)]
        perim = cs[f.off[li] + f.n[li] - 1] - cs[f.off[li]]
        s = np.clip(np.ceil(perim / LOOP_SAMPLE_MM - 1e-9).astype(np.int64), 1, LOOP_SAMPLES)
        counts[li] = np.minimum(s, m)
    first = np.r_[0, np.cumsum(counts)[:-1]].astype(np.int64)
    owner = np.repeat(np.arange(n), counts)
    j = np.arange(len(owner)) - first[owner]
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


def _ref_end_neighbours(nb_pts, a_pt, b_pt, n_pts, ends, k):
    from pcbgantry.toolpath.knn import knn

    n = len(a_pt)
    sentinel = 2 * n
    end_a = np.full(n_pts + 1, sentinel, dtype=np.int64)
    end_b = np.full(n_pts + 1, sentinel, dtype=np.int64)
    end_a[a_pt] = 2 * np.arange(n)
    end_b[b_pt] = 2 * np.arange(n) + 1
    pt = np.empty(2 * n, dtype=np.int64)
    pt[0::2], pt[1::2] = a_pt, b_pt
    near = nb_pts[pt]
    ea, eb = end_a[near], end_b[near]
    is_a = ea < sentinel
    nb = np.where(is_a, ea, eb)
    second = np.where(is_a, eb, sentinel)
    if (second < sentinel).any():
        nb = np.concatenate([nb, second], axis=1)
    k = min(k, 2 * n)
    if nb.shape[1] < k:
        nb = np.concatenate([nb, np.full((2 * n, k - nb.shape[1]), sentinel)], axis=1)
    rows = np.flatnonzero(np.count_nonzero(nb < sentinel, axis=1) < k)
    if len(rows):
        nb[rows] = sentinel
        nb[rows, :k] = knn(ends, k, ends[rows], exact=False)[1]
    return nb


def _ref_two_opt(A, B, order, flip, nb, nb0, max_rounds):
    from bisect import bisect_right

    n = len(A) - 1
    rounds = moves = 0
    if n < 2:
        return rounds, moves
    kq = nb.shape[1]
    pid = np.arange(n)
    q, e = nb // 2, nb % 2
    path_at = np.r_[-1, pid]
    rev = np.zeros(n, dtype=bool)
    while rounds < max_rounds:
        rounds += 1
        pos = np.empty(n + 1, dtype=np.int64)
        pos[path_at[1:]] = np.arange(1, n + 1)
        pos[n] = 0
        ex_end = np.r_[(~rev).astype(np.int64), 2]
        rows_b = 2 * path_at[1:] + ex_end[path_at[1:]]
        rows_a = 2 * path_at[1:] + 1 - ex_end[path_at[1:]]
        qb = q[rows_b]
        m = e[rows_b] == ex_end[qb]
        ib = np.repeat(np.arange(1, n + 1), kq)[m.ravel()]
        jb = pos[qb[m]]
        qa = q[rows_a]
        m = e[rows_a] == 1 - ex_end[qa]
        ia = np.repeat(np.arange(0, n), kq)[m.ravel()]
        ja = pos[qa[m]] - 1
        m0 = (nb0 % 2) == ex_end[nb0 // 2]
        j0 = pos[nb0[m0] // 2]
        c0 = np.concatenate([ib, ia, np.zeros(len(j0), dtype=np.int64), np.arange(n)])
        c1 = np.concatenate([jb, ja, j0, np.full(n, n)])
        i, j = np.minimum(c0, c1), np.maximum(c0, c1)
        keep = j > i
        i, j = i[keep], j[keep]
        ax, ay, bx, by = A[:, 0], A[:, 1], B[:, 0], B[:, 1]
        i1 = i + 1
        jn = np.minimum(j + 1, n)
        inner = j < n
        old = _ref_dist(bx[i] - ax[i1], by[i] - ay[i1])
        old += np.where(inner, _ref_dist(bx[j] - ax[jn], by[j] - ay[jn]), 0.0)
        new = _ref_dist(bx[i] - bx[j], by[i] - by[j])
        new += np.where(inner, _ref_dist(ax[i1] - ax[jn], ay[i1] - ay[jn]), 0.0)
        gain = old - new
        good = np.flatnonzero(gain > 1e-9)
        if len(good) == 0:
            break
        good = good[np.argsort(-gain[good], kind="stable")]
        lo, hi = [], []
        applied = 0
        for a, b in zip(i[good].tolist(), j[good].tolist()):
            t = bisect_right(lo, b + 1)
            if t and hi[t - 1] >= a:
                continue
            lo.insert(t, a)
            hi.insert(t, b + 1)
            s = slice(a + 1, b + 1)
            A[s], B[s] = B[s][::-1].copy(), A[s][::-1].copy()
            order[s] = order[s][::-1].copy()
            flip[s] = ~flip[s][::-1]
            path_at[s] = path_at[s][::-1].copy()
            rev[path_at[s]] = ~rev[path_at[s]]
            applied += 1
        moves += applied
    return rounds, moves


def reference_order_paths(paths, start_xy=(0.0, 0.0), neighbours=8, max_rounds=200):
    """order_paths as it was (2-opt bounded by rounds only), the output built path by path."""
    from pcbgantry.toolpath.knn import knn
    from pcbgantry.toolpath.order import _nearest_neighbour, _neighbour_lists

    n = len(paths)
    start = np.asarray(start_xy, dtype=float).reshape(2)
    f = _RefFlat(paths)
    before = float(np.hypot(*(f.entry - np.vstack([start, f.exit[:-1]])).T).sum())
    stats = {"n_paths": n, "travel_before_mm": before}
    loop = f.loop
    xy, owner, vert, first, last = _ref_entry_points(f)
    nb_pts = _neighbour_lists(xy, owner, first, last, k_list=neighbours)
    chosen = _nearest_neighbour(xy, owner, first, last, loop, start, nb_pts)
    order = owner[chosen]
    v = vert[chosen]
    flip = (~loop[order]) & (v == -1)
    rot = np.where(loop[order], v, 0)
    entry = xy[chosen]
    exit_ = np.where((~loop[order] & (last[order] - first[order] == 2))[:, None],
                     np.where(flip[:, None], xy[first[order]], xy[last[order] - 1]), entry)
    A = np.vstack([start, entry])
    B = np.vstack([start, exit_])
    nn_travel = float(np.hypot(*(A[1:] - B[:-1]).T).sum())
    ordx = np.r_[-1, order]
    flipx = np.r_[False, flip]
    b_pt = np.where(~loop[order] & (last[order] - first[order] == 2),
                    np.where(flip, first[order], last[order] - 1), chosen)
    ends = np.empty((2 * n, 2))
    ends[0::2], ends[1::2] = entry, exit_
    nb = _ref_end_neighbours(nb_pts, chosen, b_pt, len(xy), ends, neighbours + 1)
    nb0 = knn(ends, min(neighbours, 2 * n), start)[1][0]
    rounds, moves = _ref_two_opt(A, B, ordx, flipx, nb, nb0, max_rounds)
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
        gi = np.arange(int(cnt.sum())) + np.repeat(f.off[ps] - base, cnt)
        px, py = f.xy[gi, 0], f.xy[gi, 1]
        cost = _ref_dist(px - np.repeat(B[sel - 1, 0], cnt), py - np.repeat(B[sel - 1, 1], cnt))
        nxt = np.minimum(sel + 1, n)
        to_next = _ref_dist(px - np.repeat(A[nxt, 0], cnt), py - np.repeat(A[nxt, 1], cnt))
        cost += np.where(np.repeat(sel + 1 <= n, cnt), to_next, 0.0)
        grp = np.repeat(np.arange(len(sel)), cnt)
        hit = np.flatnonzero(cost == np.repeat(np.minimum.reduceat(cost, base), cnt))
        firsts = hit[np.r_[True, grp[hit][1:] != grp[hit][:-1]]]
        A[sel, 0] = B[sel, 0] = px[firsts]
        A[sel, 1] = B[sel, 1] = py[firsts]
        rot_of[ps] = firsts - base
    after = float(np.hypot(*(A[1:] - B[:-1]).T).sum())
    if after > before:
        out, after = list(paths), before
    else:
        out = []
        for p, fl in zip(ordx[1:].tolist(), flipx[1:].tolist()):
            c = np.asarray(paths[p].coords, dtype=float)
            if loop[p]:
                m, r = int(f.m[p]), int(rot_of[p])
                if r == 0 and len(c) == m + 1:
                    out.append(paths[p])
                    continue
                ring = np.roll(c[:m], -r, axis=0)
                new = np.vstack([ring, ring[:1]])
            elif fl:
                new = c[::-1]
            else:
                out.append(paths[p])
                continue
            from dataclasses import replace

            out.append(replace(paths[p], coords=new))
    stats.update(travel_nn_mm=nn_travel, travel_after_mm=after, two_opt_rounds=rounds, two_opt_moves=moves)
    return out, stats


def assert_same_order(got, want):
    (pg, sg), (pw, sw) = got, want
    for k in ("n_paths", "travel_before_mm", "travel_nn_mm", "travel_after_mm", "two_opt_rounds", "two_opt_moves"):
        assert sg[k] == sw[k], k
    assert len(pg) == len(pw)
    for a, b in zip(pg, pw):
        assert type(a) is type(b) and a.__dict__.keys() == b.__dict__.keys()
        assert (a.source, a.op, a.closed, a.tool_mm) == (b.source, b.op, b.closed, b.tool_mm)
        ca, cb = np.asarray(a.coords), np.asarray(b.coords)
        assert ca.shape == cb.shape and np.array_equal(ca.view(np.int64), cb.view(np.int64))


def mixed_paths(rng, n, grid=False):
    """Drill hits, open paths, loops with and without their closing vertex; ``grid``: integer
    coordinates (many equal distances and gains)."""
    paths = []
    for i in range(n):
        o = rng.integers(0, 60, 2) if grid else rng.random(2) * 60
        kind = i % 4
        if kind == 0:
            paths.append(Path(np.asarray(o, float).reshape(1, 2), "drill", f"hit {i}"))
        elif kind == 1:
            walk = o + (rng.integers(-3, 4, (int(rng.integers(2, 6)), 2)) if grid
                        else np.cumsum(rng.normal(size=(int(rng.integers(2, 6)), 2)), axis=0))
            paths.append(Path(np.asarray(walk, float), "print", f"p {i}"))
        else:
            t = np.linspace(0, 2 * np.pi, int(rng.integers(4, 30)), endpoint=False)
            ring = o + np.c_[np.cos(t), np.sin(t)] * (rng.integers(1, 4) if grid else rng.uniform(0.2, 5))
            if grid:
                ring = np.round(ring)
            pts = np.vstack([ring, ring[:1]]) if kind == 2 else ring  # (kind 3: no closing vertex)
            paths.append(Path(np.asarray(pts, float), "isolate", f"ring {i}", closed=True))
    return paths


@pytest.mark.parametrize("seed", range(8))
def test_order_paths_matches_the_old_implementation(seed):
    rng = np.random.default_rng(seed)
    paths = mixed_paths(rng, [5, 60, 400, 2000][seed % 4], grid=seed % 2 == 1)
    start = tuple(rng.random(2) * 60)
    for rounds in (1, 3, 200):
        assert_same_order(order_paths(paths, start, time_budget_s=float("inf"), max_rounds=rounds),
                          reference_order_paths(paths, start, max_rounds=rounds))
    for tiny in (paths[:1], paths[:2], paths[1:3]):
        assert_same_order(order_paths(tiny, start, time_budget_s=float("inf")), reference_order_paths(tiny, start))


@pytest.mark.slow
def test_order_paths_matches_the_old_implementation_on_corpus_boards(corpus, monkeypatch):
    import pcbgantry.toolpath as tp
    from pcbgantry.job import PlanOptions, run_plan
    from pcbgantry.machine import default_machine, from_dict

    calls, real = [], tp.order_paths

    def checked(paths, start_xy=(0.0, 0.0), **kw):
        got = real(paths, start_xy=start_xy, **kw)
        assert_same_order(got, reference_order_paths(paths, start_xy, max_rounds=kw["max_rounds"]))
        calls.append(len(paths))
        return got

    monkeypatch.setattr(tp, "order_paths", checked)  # build_moves imports it from the package
    m = from_dict({"axes": {"x": {"travel_mm": [0.0, 1000.0]}, "y": {"travel_mm": [0.0, 1000.0]}}},
                  base=default_machine())
    for mode in ("print", "isolate"):
        for f in ("kicad-older/chibi_2024-F.Cu.gbr", "arduino-shield/arduino-shield-B_Cu.gbr",
                  "eagle-newer/copper_top.gbr", "arduino-shield/arduino-shield.drl"):
            run_plan([str(corpus(f))], m, PlanOptions(mode=mode, coverage="off"))
    assert len(calls) == 8 and min(calls) > 10
