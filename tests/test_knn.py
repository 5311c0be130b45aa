"""knn: exact k nearest neighbours in numpy (grid), against brute force and scipy's cKDTree."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pcbgantry.toolpath import knn as K
from pcbgantry.toolpath.knn import NearestAlive, knn


def brute(p, q, k):
    """k nearest by (distance, index), padded with (inf, n) like knn."""
    p, q = np.asarray(p, float).reshape(-1, 2), np.asarray(q, float).reshape(-1, 2)
    n = len(p)
    dx = p[None, :, 0] - q[:, None, 0]
    dy = p[None, :, 1] - q[:, None, 1]
    d2 = dx * dx + dy * dy
    o = np.lexsort((np.broadcast_to(np.arange(n), d2.shape), d2), axis=1)[:, :k]
    d = np.sqrt(np.take_along_axis(d2, o, axis=1))
    pad = max(k - n, 0)
    return (np.c_[d, np.full((len(q), pad), np.inf)],
            np.c_[o, np.full((len(q), pad), n)].astype(np.int64))


@pytest.fixture(params=["grid", "auto"])
def mode(request, monkeypatch):
    """'grid' forces the grid code path even for tiny inputs (no brute-force shortcut): the
    internal size thresholds are set to 0 because these inputs are too small to reach it."""
    if request.param == "grid":
        monkeypatch.setattr(K, "BRUTE_MAX", 0)
        monkeypatch.setattr(K, "BRUTE_QUERIES", 0)
    return request.param


def clouds(rng):
    n = 400
    yield "uniform", rng.random((n, 2)) * 100
    yield "clustered", np.r_[rng.normal(size=(n, 2)) * 0.5, rng.normal(size=(n // 4, 2)) * 0.5 + 40,
                             rng.random((20, 2)) * 200]
    yield "duplicates", np.round(rng.random((n, 2)) * 6)  # many exact ties and coincident points
    yield "grid lattice", np.stack(np.meshgrid(np.arange(20.0), np.arange(20.0)), -1).reshape(-1, 2)
    yield "collinear x", np.c_[rng.random(n) * 100, np.full(n, 3.0)]
    yield "collinear y", np.c_[np.full(n, -2.0), rng.random(n) * 100]
    yield "diagonal", np.repeat(rng.random(n)[:, None], 2, axis=1) * 50
    yield "small extent far out", rng.random((n, 2)) * 1e-6 + 1e3
    yield "all equal", np.full((50, 2), 7.5)


@pytest.mark.parametrize("k", [1, 3, 8, 17])
def test_matches_brute_force(mode, k):
    rng = np.random.default_rng(k)
    for name, p in clouds(rng):
        d, i = knn(p, k)
        bd, bi = brute(p, p, k)
        np.testing.assert_array_equal(i, bi, err_msg=name)
        np.testing.assert_array_equal(d, bd, err_msg=name)
        q = np.r_[rng.random((60, 2)) * 300 - 100, p[:5] + 1e-12]  # also outside the bounding box
        d, i = knn(p, k, q)
        bd, bi = brute(p, q, k)
        np.testing.assert_array_equal(i, bi, err_msg=name)
        np.testing.assert_array_equal(d, bd, err_msg=name)


def test_against_ckdtree(mode):
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(2)
    for name, p in clouds(rng):
        for k in (1, 6, 12):
            d, i = knn(p, k)
            cd, ci = cKDTree(p).query(p, k)
            cd, ci = cd.reshape(len(p), k), ci.reshape(len(p), k)
            np.testing.assert_allclose(d, cd, rtol=1e-12, atol=0, err_msg=name)
            # where no distance ties, the neighbours are the same points
            untied = np.all(np.diff(cd, axis=1) > 0, axis=1)
            if k < len(p):
                kth = cKDTree(p).query(p, k + 1)[0].reshape(len(p), k + 1)
                untied &= kth[:, k] > kth[:, k - 1]
            np.testing.assert_array_equal(i[untied], ci[untied], err_msg=name)


def test_inexact_gives_the_same_distances(mode):
    rng = np.random.default_rng(4)
    for name, p in clouds(rng):
        d, i = knn(p, 7, exact=False)
        bd, bi = brute(p, p, 7)
        np.testing.assert_array_equal(np.sort(d, axis=1), bd, err_msg=name)
        # the points are at those distances (which of tied ones is open)
        v = p[np.minimum(i, len(p) - 1)] - p[:, None]
        dd = np.sqrt(v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1])
        np.testing.assert_array_equal(np.sort(dd, axis=1), bd, err_msg=name)


def test_k_at_least_n_single_and_empty(mode):
    p = np.array([[0.0, 0.0], [3.0, 4.0], [1.0, 0.0]])
    d, i = knn(p, 5)
    np.testing.assert_array_equal(i, [[0, 2, 1, 3, 3], [1, 2, 0, 3, 3], [2, 0, 1, 3, 3]])
    assert np.isinf(d[:, 3:]).all() and d[1, 1] == pytest.approx(np.hypot(2, 4))
    d, i = knn(p[:1], 3, [[1.0, 1.0]])
    np.testing.assert_array_equal(i, [[0, 1, 1]])
    assert d[0, 0] == pytest.approx(np.sqrt(2)) and np.isinf(d[0, 1:]).all()
    d, i = knn(np.zeros((0, 2)), 2, [[1.0, 1.0]])
    assert d.shape == (1, 2) and np.isinf(d).all() and (i == 0).all()
    d, i = knn(p, 2, np.zeros((0, 2)))
    assert d.shape == (0, 2) and i.shape == (0, 2)
    with pytest.raises(ValueError):
        knn(p, 0)
    with pytest.raises(ValueError):
        knn(np.array([[0.0, np.inf], [1.0, 2.0]]), 1)


def test_large_uniform_matches_ckdtree():
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(9)
    p = rng.random((30000, 2)) * [300, 200]
    d, i = knn(p, 10)
    cd, ci = cKDTree(p).query(p, 10)
    np.testing.assert_allclose(d, cd, rtol=1e-12)
    assert (i == ci).mean() > 0.999  # random reals: ties are (almost) absent


def test_clustered_worst_case_falls_back_to_ckdtree(monkeypatch):
    # everything in one cell but a far outlier (which sizes the cells): candidate counts would be
    # quadratic; past the budget knn hands over to cKDTree (documented: scipy imported only then,
    # which a fresh process shows; the answer is the brute force's either way)
    code = ("import sys, numpy as np\n"
            "from pcbgantry.toolpath.knn import knn\n"
            "rng = np.random.default_rng(1)\n"
            "knn(rng.random((3000, 2)) * 50, 6)\n"
            "print('scipy.spatial' in sys.modules)\n"
            "knn(np.r_[rng.random((3000, 2)) * 1e-3, [[1e3, 1e3]]], 6)\n"
            "print('scipy.spatial' in sys.modules)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.split() == ["False", "True"]
    rng = np.random.default_rng(1)
    p = np.r_[rng.random((3000, 2)) * 1e-3, [[1e3, 1e3]]]
    d, i = knn(p, 6)
    bd, bi = brute(p, p, 6)
    np.testing.assert_array_equal(d, bd)
    # (ties: the only ones here would be at the k-th place, which cKDTree picks)
    np.testing.assert_array_equal(i, bi)
    # a tiny budget forces the fallback on any input, with the same answer (ties too); the
    # knobs are internal, set here only to reach the fallback on small inputs
    monkeypatch.setattr(K, "BUDGET_MIN", 0)
    monkeypatch.setattr(K, "BRUTE_MAX", 0)
    for q in (rng.random((500, 2)), np.round(rng.random((500, 2)) * 4)):
        d, i = knn(q, 5, budget_per_query=0)
        bd, bi = brute(q, q, 5)
        np.testing.assert_array_equal(d, bd)
        np.testing.assert_array_equal(i, bi)


def test_cells_finer_than_rounding():
    # an extent of a few ulps of the coordinates: the grid cannot resolve it and the work goes to
    # cKDTree; every distance is still exact, and far queries see nearly all points tied
    rng = np.random.default_rng(3)
    p = rng.random((400, 2)) * 1e-9 + 1e6
    q = np.r_[p[:10], rng.random((20, 2)) * 300 + 1e6 - 150]
    d, i = knn(p, 4, q)
    bd, bi = brute(p, q, 4)
    np.testing.assert_array_equal(d, bd)
    v = p[i] - q[:, None]
    np.testing.assert_array_equal(np.sqrt(v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1]), bd)


@settings(max_examples=60, deadline=None)
@given(
    pts=st.lists(st.tuples(st.integers(-6, 6), st.integers(-3, 3)), min_size=1, max_size=80),
    qs=st.lists(st.tuples(st.integers(-9, 9), st.integers(-9, 9)), min_size=1, max_size=10),
    k=st.integers(1, 12),
    scale=st.sampled_from([1.0, 0.37, 1e3]),
)
def test_hypothesis_integer_lattices(pts, qs, k, scale):
    # small integer coordinates: ties everywhere; the grid path must still order them by index
    # (the internal brute-force thresholds set to 0 so these small inputs take the grid path)
    p = np.array(pts, float) * scale
    q = np.array(qs, float) * scale
    old = K.BRUTE_MAX, K.BRUTE_QUERIES
    K.BRUTE_MAX = K.BRUTE_QUERIES = 0
    try:
        for qq in (None, q):
            d, i = knn(p, k, qq)
            bd, bi = brute(p, p if qq is None else qq, k)
            np.testing.assert_array_equal(i, bi)
            np.testing.assert_array_equal(d, bd)
    finally:
        K.BRUTE_MAX, K.BRUTE_QUERIES = old


def nearest_alive_brute(xy, alive, q):
    ok = np.flatnonzero(np.frombuffer(bytes(alive[:len(xy)]), np.uint8))
    if len(ok) == 0:
        return -1
    dx, dy = xy[ok, 0] - q[0], xy[ok, 1] - q[1]
    d2 = dx * dx + dy * dy
    return int(ok[d2 == d2.min()].min())


@pytest.mark.parametrize("tree", [False, True], ids=["grid", "k-d tree"])
@pytest.mark.parametrize("kind", ["uniform", "duplicates", "clustered", "collinear"])
def test_nearest_alive_against_brute_force(kind, tree, monkeypatch):
    if tree:  # what crowded cells get (internal threshold, lowered so every cell counts as crowded)
        monkeypatch.setattr(NearestAlive, "CROWDED", -1.0)
    rng = np.random.default_rng(len(kind))
    n = 600
    xy = {"uniform": rng.random((n, 2)) * 50,
          "duplicates": np.round(rng.random((n, 2)) * 5),
          "clustered": np.r_[rng.normal(size=(n - 3, 2)), [[80, 80], [-50, 3], [0, 90]]],
          "collinear": np.c_[rng.random(n) * 10, np.zeros(n)]}[kind]
    alive = bytearray(b"\x01") * n + b"\x00"  # an extra dead byte, as order.py has
    na = NearestAlive(xy, alive)
    here = np.array([25.0, 25.0])
    left = n
    for step in range(n):
        q = here if step % 3 else rng.random(2) * 120 - 30  # mostly from the last point, as a tour
        got = na.nearest(q, left if step % 2 else None)
        want = nearest_alive_brute(xy, alive, q)
        assert got == want, (step, q)
        # kill it and a few random others, as paths do
        kill = [got] + rng.integers(0, n, rng.integers(0, 3)).tolist()
        for t in kill:
            if alive[t]:
                alive[t] = 0
                left -= 1
        here = xy[got]
        if left == 0:
            break
    assert na.nearest(here, 0) == -1
    assert na.nearest(here) == -1  # counted
    assert (na.tree is not None) == tree


def test_far_heaps_do_not_go_quadratic():
    # two dense heaps far apart: one grid cell would hold each heap; knn and the greedy's
    # fallback take a k-d tree instead, and the tour is still exact
    from pcbgantry.toolpath import Path, order_paths

    rng = np.random.default_rng(6)
    xy = np.r_[rng.random((6000, 2)) * 5, rng.random((6000, 2)) * 5 + 800]
    paths = [Path(p[None], "drill", str(i)) for i, p in enumerate(xy)]
    out, st = order_paths(paths, (0, 0), time_budget_s=0.05)
    assert sorted(p.source for p in out) == sorted(p.source for p in paths)
    assert st["travel_after_mm"] < 1131 + 2 * 0.9 * np.sqrt(6000 * 25)  # the jump + two heap tours (BHH)


def test_importing_order_does_not_import_scipy():
    code = ("import sys, numpy as np\n"
            "import pcbgantry.toolpath.order as o\n"
            "from pcbgantry.toolpath import Path\n"
            "rng = np.random.default_rng(0)\n"
            "ps = [Path(rng.random((3, 2)) * 50, 'print', str(i)) for i in range(2000)]\n"
            "ps += [Path(np.r_[c := rng.random((6, 2)) + 9 * i % 40, c[:1]], 'print', 'l', closed=True)"
            " for i in range(300)]\n"
            "out, st = o.order_paths(ps)\n"
            "assert len(out) == len(ps)\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'scipy'))\n")
    r = subprocess.run([sys.executable, "-X", "importtime", "-c", code], capture_output=True, text=True,
                       check=True)
    assert r.stdout.strip() == "[]"
    assert "scipy" not in r.stderr


@pytest.mark.parametrize("k", [1, 4, 10, 17])
def test_near_ties_in_the_lowest_bits(mode, k):
    """Candidates whose squared distances differ only in their last bits (where the sort keys
    keep the column) or not at all, at every place of the k: still (distance, index) exactly."""
    rng = np.random.default_rng(k)
    centres = np.stack(np.meshgrid(np.arange(12.0) * 10, np.arange(12.0) * 10), -1).reshape(-1, 2)
    r = 1.0 + np.arange(6) * 2.0 ** -52  # radii one ulp apart
    offs = np.concatenate([np.c_[r, 0 * r], np.c_[0 * r, r], np.c_[-r, 0 * r], np.c_[0 * r, -r],
                           np.c_[r, r] * rng.choice([1.0, 1.0 + 2.0 ** -52], (6, 1))])
    pts = (centres[:, None, :] + offs[None]).reshape(-1, 2)
    pts = pts[rng.permutation(len(pts))]
    for q in (centres, pts[:500], None):
        d, i = knn(pts, k, q)
        bd, bi = brute(pts, pts if q is None else q, k)
        np.testing.assert_array_equal(i, bi)
        np.testing.assert_array_equal(d, bd)
    d, i = knn(pts, k, centres, exact=False)  # k nearest (of those tied at the k-th, any), any order
    bd, _ = brute(pts, centres, k)
    np.testing.assert_array_equal(np.sort(d, axis=1), bd)
    assert all(len(set(row)) == k for row in i.tolist())
    dx, dy = pts[i, 0] - centres[:, None, 0], pts[i, 1] - centres[:, None, 1]
    np.testing.assert_array_equal(np.sqrt(dx * dx + dy * dy), d)
