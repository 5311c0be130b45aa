"""The preview's polylines draw exactly the moves' segments."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from pcbgantry.report.preview import _polyline


def segments_of(x, y):
    """Consecutive point pairs of a NaN-separated polyline."""
    p = np.c_[x, y]
    ok = ~np.isnan(p[:-1, 0]) & ~np.isnan(p[1:, 0])
    return {(tuple(a), tuple(b)) for a, b in zip(p[:-1][ok], p[1:][ok])}


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 3), st.integers(0, 3), st.booleans()), min_size=1, max_size=60))
def test_polyline_draws_every_segment_and_nothing_else(steps):
    # a walk on a small grid that sometimes jumps (a travel left out of the drawn kind)
    pts, starts, ends = (0.0, 0.0), [], []
    for dx, dy, jump in steps:
        if jump:
            pts = (pts[0] + 10.0, pts[1])
        nxt = (pts[0] + dx, pts[1] + dy)
        starts.append((*pts, 0.0))
        ends.append((*nxt, 0.0))
        pts = nxt
    s, e = np.array(starts), np.array(ends)
    x, y = _polyline(s, e)
    want = {(tuple(a[:2]), tuple(b[:2])) for a, b in zip(s, e)}
    assert segments_of(x, y) == want
    # one point per move plus one per run start (and a NaN between runs)
    runs = 1 + int(np.any(s[1:, :2] != e[:-1, :2], axis=1).sum())
    assert len(x) == len(s) + runs + (runs - 1)


def test_empty():
    x, y = _polyline(np.zeros((0, 3)), np.zeros((0, 3)))
    assert len(x) == 0 and len(y) == 0
