"""Path ordering: NN + 2-opt shortens travel, keeps every path once, reverses/rotates correctly."""

from __future__ import annotations

import importlib.util
import itertools
import json
from pathlib import Path as FsPath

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


GOLDEN = FsPath(__file__).resolve().parent / "data" / "golden"
_spec = importlib.util.spec_from_file_location("make_golden", GOLDEN / "make_golden.py")
G = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(G)  # the golden cases' inputs and records, shared with the generator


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

    from pcbgantry.pipeline.plan import PlanOptions, run_plan
    from pcbgantry.machine import default_machine
    import time

    sample = FsPath(__file__).resolve().parents[1] / "samples" / "blinky" / "blinky-F_Cu.gbr"
    opts = PlanOptions(coverage="off")
    fast = run_plan([str(sample)], default_machine(), opts)
    clock = iter(range(0, 10**9, 1000))
    monkeypatch.setattr(time, "process_time", lambda: float(next(clock)))  # every reading 1000 s later
    slow = run_plan([str(sample)], default_machine(), opts)
    assert fast.layers[0].travel["two_opt_rounds"] >= 2
    assert slow.layers[0].travel["two_opt_rounds"] == fast.layers[0].travel["two_opt_rounds"]
    assert np.array_equal(fast.moves.start, slow.moves.start) and np.array_equal(fast.moves.end, slow.moves.end)




# ----------------------------------------------------------------------------------------------
# The greedy pass by brute force (through its documented result, stats["travel_nn_mm"])


def greedy_travel(paths, start):
    """The greedy tour's travel by brute force: from where the tool is, always the nearest end of
    a path not yet visited (an open path may be entered at either end and is left at the other),
    of equally near ends the lower point index (points numbered path by path, in input order: a
    path's first point, then its last)."""
    pts, owner, leave = [], [], []
    for i, p in enumerate(paths):
        c = np.asarray(p.coords, float)
        for a, b in ([(0, -1), (-1, 0)] if len(c) > 1 else [(0, 0)]):
            pts.append(c[a]), owner.append(i), leave.append(c[b])
    pts, owner, leave = np.array(pts), np.array(owner), np.array(leave)
    alive = np.ones(len(pts), bool)
    cur, total = np.asarray(start, float), 0.0
    for _ in paths:
        dx, dy = pts[:, 0] - cur[0], pts[:, 1] - cur[1]
        d2 = np.where(alive, dx * dx + dy * dy, np.inf)
        q = int(np.flatnonzero(d2 == d2.min())[0])
        total += float(np.sqrt(d2[q]))
        alive[owner == owner[q]] = False
        cur = leave[q]
    return total


@pytest.mark.parametrize("seed", range(6))
def test_greedy_travel_is_exact_nearest_neighbour_with_ties_by_index(seed):
    rng = np.random.default_rng(seed)
    # integer coordinates on odd seeds: many equal distances, so the tie rule decides the tour
    grid = seed % 2 == 1
    xy = rng.integers(0, 30, (150, 2)).astype(float) if grid else rng.random((150, 2)) * 30
    paths = points(xy)
    for i in range(150):
        m = int(rng.integers(2, 5))
        c = rng.integers(0, 30, (m, 2)).astype(float) if grid else rng.random((m, 2)) * 30
        paths.append(Path(c, "print", f"l{i}"))
    order = rng.permutation(len(paths))
    paths = [paths[i] for i in order]
    start = (15.0, 15.0)
    out, st = order_paths(paths, start, max_rounds=1)
    assert st["travel_nn_mm"] == pytest.approx(greedy_travel(paths, start), rel=1e-12)
    check_same_paths(paths, out)
    assert st["travel_after_mm"] <= st["travel_nn_mm"] + 1e-9


# ----------------------------------------------------------------------------------------------
# Exhaustive optimum on small mixed inputs: points, open paths (either direction), loops (any vertex)


def entry_options(p):
    """(entry, exit) pairs a path may be done in."""
    c = np.asarray(p.coords, float)
    if p.closed:
        m = len(c) - int(np.array_equal(c[0], c[-1]))
        return [(c[v], c[v]) for v in range(m)]
    return [(c[0], c[-1])] if len(c) == 1 else [(c[0], c[-1]), (c[-1], c[0])]


def exhaustive_shortest(paths, start):
    """The shortest travel over every order and every way of entering each path (per order, all
    the ways at once)."""
    opts = [entry_options(p) for p in paths]
    ent = [np.array([a for a, _ in o]) for o in opts]
    ext = [np.array([b for _, b in o]) for o in opts]
    best = np.inf
    for perm in itertools.permutations(range(len(paths))):
        choice = np.stack(np.meshgrid(*(np.arange(len(opts[i])) for i in perm), indexing="ij"), -1)
        choice = choice.reshape(-1, len(perm))
        a = np.stack([ent[i][choice[:, j]] for j, i in enumerate(perm)], 1)  # (ways, n, 2)
        b = np.stack([ext[i][choice[:, j]] for j, i in enumerate(perm)], 1)
        prev = np.concatenate([np.broadcast_to(np.asarray(start, float), (len(a), 1, 2)), b[:, :-1]], 1)
        best = min(best, float(np.hypot(*(a - prev).transpose(2, 0, 1)).sum(axis=1).min()))
    return best


def test_small_mixed_instances_against_the_exhaustive_optimum():
    rng = np.random.default_rng(17)
    ratios = []
    for trial in range(12):
        o = rng.random((6, 2)) * 40
        sq = np.array([[0, 0], [2, 0], [2, 2], [0, 2], [0, 0]], float)
        paths = [Path(o[0:1], "drill", "a"), Path(o[1:2], "drill", "b"),
                 Path(np.vstack([o[2], o[2] + rng.normal(size=2) * 5]), "print", "c"),
                 Path(np.vstack([o[3], o[3] + rng.normal(size=2) * 5]), "print", "d"),
                 Path(sq + o[4], "isolate", "e", closed=True), Path(sq[:-1] * 1.5 + o[5], "isolate", "f", closed=True)]
        start = tuple(rng.random(2) * 40)
        out, st = order_paths(paths, start)
        opt = exhaustive_shortest(paths, start)
        check_same_paths(paths, out)
        assert st["travel_after_mm"] == pytest.approx(travel_mm(out, start), rel=1e-12)
        assert st["travel_after_mm"] >= opt * (1 - 1e-12)  # no tour is shorter than the optimum
        ratios.append(st["travel_after_mm"] / opt)
    print(f"mixed n=6: mean ratio to optimum {np.mean(ratios):.4f}, worst {np.max(ratios):.4f}")
    assert np.mean(ratios) <= 1.05
    assert np.max(ratios) <= 1.25


# ----------------------------------------------------------------------------------------------
# Invariants of the output, and the recorded outputs (tests/data/golden)


def check_entered_as(inp, out):
    """Each output path is its input path (every field the same, the same class) entered in one
    of the allowed ways: as given, reversed (open), rotated with its closing vertex (closed)."""
    by_src = {p.source: p for p in inp}
    for p in out:
        q = by_src[p.source]
        assert type(p) is type(q) and p.__dict__.keys() == q.__dict__.keys()
        assert (p.op, p.closed, p.tool_mm) == (q.op, q.closed, q.tool_mm)
        c, o = np.asarray(p.coords, float), np.asarray(q.coords, float)
        if np.array_equal(c, o):
            continue
        if q.closed and len(o) > 2:
            m = len(o) - int(np.array_equal(o[0], o[-1]))
            assert len(c) == m + 1 and np.array_equal(c[0], c[-1])
            assert any(np.array_equal(c[:m], np.roll(o[:m], -r, axis=0)) for r in range(m))
        else:
            np.testing.assert_array_equal(c, o[::-1])


@pytest.mark.parametrize("seed", range(4))
def test_output_is_the_input_reentered_and_deterministic(seed):
    rng = np.random.default_rng(100 + seed)
    paths = G.mixed_paths(rng, [7, 80, 500, 1500][seed], grid=seed % 2 == 1)
    start = tuple(rng.random(2) * 60)
    for rounds in (1, 200):
        out, st = order_paths(paths, start, time_budget_s=float("inf"), max_rounds=rounds)
        check_same_paths(paths, out)
        check_entered_as(paths, out)
        assert 1 <= st["two_opt_rounds"] <= rounds or len(paths) < 2
        assert st["travel_after_mm"] <= st["travel_before_mm"]
        assert st["travel_after_mm"] == pytest.approx(travel_mm(out, start), rel=1e-12)
        again, st2 = order_paths(paths, start, time_budget_s=float("inf"), max_rounds=rounds)
        assert G.paths_digest(again) == G.paths_digest(out)
        assert {k: st2[k] for k in G.STAT_KEYS} == {k: st[k] for k in G.STAT_KEYS}


def test_worse_order_is_never_returned():
    # the input order already optimal, far from the greedy's choice: the result keeps it
    xy = np.r_[np.c_[np.arange(10.0), np.zeros(10)], np.c_[np.arange(10.0)[::-1], np.ones(10) * 0.9]]
    paths = points(xy)
    out, st = order_paths(paths, (0, 0))
    assert st["travel_after_mm"] <= travel_mm(paths, (0, 0)) + 1e-12
    assert st["travel_before_mm"] == pytest.approx(travel_mm(paths, (0, 0)), rel=1e-12)


def assert_stats(got, want, what):
    for k in G.STAT_KEYS:
        if isinstance(want[k], float):
            assert got[k] == pytest.approx(want[k], rel=1e-12), (what, k)
        else:
            assert got[k] == want[k], (what, k)


ORDER_GOLDEN = json.loads((GOLDEN / "order_random.json").read_text())
ORDER_CASES = {name: (paths, start, rounds) for name, paths, start, rounds in G.order_cases()}


def test_golden_order_cases_are_the_generators():
    assert sorted(ORDER_GOLDEN) == sorted(ORDER_CASES)


@pytest.mark.parametrize("name", sorted(ORDER_CASES))
def test_order_paths_matches_golden(name):
    """The recorded order of seeded inputs (tests/data/golden/order_random.json; a deliberate
    change of the ordering regenerates it, see the README there)."""
    paths, start, rounds = ORDER_CASES[name]
    want = ORDER_GOLDEN[name]
    got = G.order_record(paths, start, rounds)
    assert got["input_digest"] == want["input_digest"], "the seeded input changed (numpy's streams?), not the order"
    assert_stats(got["stats"], want["stats"], name)
    for k in ("order", "turn", "order_digest", "output_digest"):
        assert got.get(k) == want.get(k), (name, k)


CORPUS_GOLDEN = json.loads((GOLDEN / "corpus_plans.json").read_text())


@pytest.mark.slow
@pytest.mark.parametrize("key", sorted(CORPUS_GOLDEN))
def test_ordering_on_corpus_boards_matches_golden(key):
    name, mode = key.split("/")
    job = G.run_corpus_job(name, mode)
    want = CORPUS_GOLDEN[key]["layers"]
    assert [(FsPath(lj.source.path).name, lj.op) for lj in job.layers] == [(w["file"], w["op"]) for w in want]
    for lj, w in zip(job.layers, want):
        # the paths ordering got: the same count and input-order travel, or the toolpaths changed
        assert (lj.n_paths, lj.travel["travel_before_mm"]) == (
            w["n_paths"], pytest.approx(w["travel"]["travel_before_mm"], rel=1e-12)), \
            f"{key} {w['file']}: the toolpaths given to ordering changed (not the ordering)"
        assert_stats(lj.travel, w["travel"], f"{key} {w['file']}")
        assert lj.travel["travel_after_mm"] <= lj.travel["travel_nn_mm"] <= lj.travel["travel_before_mm"]
