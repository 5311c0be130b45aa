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
def test_large_random_bhh_and_speed():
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
    assert cpu < 3.0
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
