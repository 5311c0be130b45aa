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


def test_preview_data_sent_to_another_process_draws_the_same_picture():
    import pickle
    from pathlib import Path

    from pcbgantry.job import PlanOptions, preview_png, run_plan
    from pcbgantry.machine import default_machine
    from pcbgantry.report.preview import preview_data

    sample = Path(__file__).resolve().parents[1] / "samples" / "blinky" / "blinky-F_Cu.gbr"
    job = run_plan([str(sample)], default_machine(), PlanOptions())
    data = preview_data(job)
    assert len(data.start) == len(job.moves) and data.speed is not None
    assert data.copper and data.copper[0][0] == "copper_top"
    again = pickle.loads(pickle.dumps(data, protocol=pickle.HIGHEST_PROTOCOL))
    assert preview_png(again) == preview_png(job)  # preview_figure takes a job as well


def test_plan_with_a_figures_worker_writes_what_the_serial_run_writes(tmp_path, monkeypatch):
    """The worker measures coverage and draws the figures: the files are the same."""
    import json
    from pathlib import Path

    from pcbgantry.job import PlanOptions, render_outputs, run_plan
    from pcbgantry.machine import default_machine

    sample = Path(__file__).resolve().parents[1] / "samples" / "blinky" / "blinky-F_Cu.gbr"
    out = {}
    for serial in ("0", "1"):
        monkeypatch.setenv("PCBGANTRY_SERIAL", serial)
        job = run_plan([str(sample)], default_machine(), PlanOptions(), figures=True)
        assert (job.worker is not None and job.worker.forked) == (serial == "0" and parallel_ok())
        files = dict(render_outputs(job))
        summary = json.loads(files.pop("summary.json"))
        summary.pop("timings_s", None)
        out[serial] = (files, summary)
    (fa, sa), (fb, sb) = out["0"], out["1"]
    assert sa["coverage"] == sb["coverage"] and sa["coverage"]["coverage"] > 0.98
    assert fa.keys() == fb.keys() >= {"moves.csv", "plan.csv", "preview.png", "profile.png"}
    for k in fa:
        assert fa[k] == fb[k], k


def parallel_ok():
    from pcbgantry import parallel

    return parallel.cores() >= 2
