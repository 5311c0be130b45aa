"""report.envelope: every sample's extreme survives the reduction to pixel columns."""

import numpy as np
import pytest

from pcbgantry.render.envelope import Envelope


def brute(x, y, lo, hi, columns):
    """Per column, by a plain loop over the samples."""
    mn = np.full((columns, y.shape[1]), np.inf)
    mx = np.full((columns, y.shape[1]), -np.inf)
    for xi, yi in zip(x, y):
        c = min(max(int((xi - lo) / (hi - lo) * columns), 0), columns - 1)
        mn[c] = np.minimum(mn[c], yi)
        mx[c] = np.maximum(mx[c], yi)
    return mn, mx


@pytest.mark.parametrize("order", ["sorted", "shuffled"])
def test_envelope_keeps_every_samples_extreme(order):
    rng = np.random.default_rng(0)
    x = np.sort(rng.uniform(-1, 11, 5000))
    y = rng.standard_normal((5000, 3))
    y[1234] = [50.0, -50.0, 7.0]  # a one-sample spike
    if order == "shuffled":
        p = rng.permutation(len(x))
        x, y = x[p], y[p]
    env = Envelope(0.0, 10.0, 37, 3)
    for s in range(0, len(x), 613):  # in blocks, as the report feeds it
        env.add(x[s:s + 613], y[s:s + 613])
    mn, mx = brute(x, y, 0.0, 10.0, 37)
    lo, hi = env.bounds()
    assert np.array_equal(lo, mn) and np.array_equal(hi, mx)
    assert hi.max(axis=0).tolist() == [50.0, y[:, 1].max(), y[:, 2].max()]
    assert lo[:, 1].min() == -50.0
    # each sample lies inside its column's band
    c = env.column(x)
    assert np.all((lo[c] <= y) & (y <= hi[c]))


def test_empty_columns_are_gaps():
    env = Envelope(0.0, 1.0, 10).add(np.array([0.05, 0.95]), np.array([1.0, 2.0]))
    lo, hi = env.bounds()
    assert lo[0, 0] == 1.0 and hi[9, 0] == 2.0 and np.isnan(lo[1:9]).all()
    assert env.centres()[0] == pytest.approx(0.05)
