"""Text columns of the CSV writer against Python's csv module, and the atomic writer."""

import csv
import io
import os

import numpy as np
import pytest

from pcbgantry import outputs
from pcbgantry.csvformat import Labels, csv_bytes, write_csv
from pcbgantry.outputs import write_text_atomic

AWKWARD = ["print", "a,b", 'say "hi"', "line\nbreak", "Ünïcode.gbr:12", "", "cr\rhere"]


def parse(data: bytes):
    rows = list(csv.reader(io.StringIO(data.decode("utf-8"), newline="")))
    return rows[0], rows[1:]


def test_labels_round_trip_through_the_csv_module():
    codes = np.array([0, 1, 2, 3, 4, 5, 6, 1, 0])
    x = np.linspace(-1, 1, len(codes))
    header, rows = parse(csv_bytes(["k", "x", "s"], [Labels(AWKWARD, codes), x, Labels.of(list("abcabcabc"))],
                                   [None, 3, None]))
    assert header == ["k", "x", "s"]
    assert [r[0] for r in rows] == [AWKWARD[c] for c in codes]
    assert [r[1] for r in rows] == [f"{v:.3f}" for v in x]
    assert [r[2] for r in rows] == list("abcabcabc")


def test_blocks_join_seamlessly():
    n = 100
    codes = np.arange(n) % len(AWKWARD)
    buf = io.BytesIO()
    write_csv(buf, ["i", "k"], [np.arange(n), Labels(AWKWARD, codes)], [0, None], rows_per_block=7)
    _, rows = parse(buf.getvalue())
    assert [r[0] for r in rows] == [str(k) for k in range(n)]
    assert [r[1] for r in rows] == [AWKWARD[c] for c in codes]


def test_empty_table_is_the_header():
    assert csv_bytes(["a", "b"], [np.zeros(0), Labels(["x"], np.zeros(0, np.int64))], [3, None]) == b"a,b\n"


def test_a_label_with_nul_is_refused():
    with pytest.raises(ValueError, match="NUL"):
        csv_bytes(["a"], [Labels(["bad\0"], np.zeros(1, np.int64))], [None])


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.csv"
    write_text_atomic(target, "old\n")

    def boom(fh):
        fh.write(b"half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        outputs.write_with(target, boom)
    assert target.read_text() == "old\n" and os.listdir(tmp_path) == ["out.csv"]


# ---------------------------------------------------------------- tables written by children


def _plan_blinky():
    from conftest import SAMPLES
    from pcbgantry.job import PlanOptions, run_plan
    from pcbgantry.machine import default_machine

    return run_plan([str(SAMPLES / "blinky")], default_machine(), PlanOptions(), figures=True)


def test_large_tables_written_by_children_into_outdir_match_the_small_path(tmp_path, monkeypatch):
    from pcbgantry import job as job_mod

    # as a small job writes them: formatted here, then written by write_all
    small = {name: content for name, content in job_mod.render_outputs(_plan_blinky())}
    # every table "large": formatted by a child straight into its temporary file in OUTDIR
    monkeypatch.setattr(job_mod, "CSV_CHILD_MIN_ROWS", 0)
    out = tmp_path / "new" / "out"
    files = job_mod.render_outputs(_plan_blinky(), outdir=out)
    staged = {n: c for n, c in files if isinstance(c, outputs.StagedFile)}
    assert set(staged) == {"moves.csv", "plan.csv"}
    # before write_all only their temporary files are there, hidden, with the usual permissions
    assert all(p.name.startswith(".") and p.suffix == ".tmp" for p in out.iterdir())
    outputs.write_all(out, files)
    assert sorted(p.name for p in out.iterdir()) == sorted(n for n, _ in files)
    for name in ("moves.csv", "plan.csv"):
        assert (out / name).read_bytes() == small[name]
        assert (out / name).stat().st_mode & 0o777 == 0o666 & ~outputs._umask()


def test_a_failure_after_tables_are_staged_leaves_nothing(tmp_path, monkeypatch):
    from pcbgantry import job as job_mod

    monkeypatch.setattr(job_mod, "CSV_CHILD_MIN_ROWS", 0)
    job = _plan_blinky()

    def no_figures(*args, **kwargs):
        raise RuntimeError("no figures")

    monkeypatch.setattr(job_mod, "_offload", no_figures)  # after the tables' children are forked
    out = tmp_path / "new" / "out"
    with pytest.raises(RuntimeError, match="no figures"):
        job_mod.render_outputs(job, outdir=out)
    # the temporary files are gone, and so are the directories made for them
    assert not (tmp_path / "new").exists()


def test_write_all_discards_staged_files_when_a_later_write_fails(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    s = outputs.StagedFile(out / "big.csv")
    with s.open() as fh:
        fh.write(b"a,b\n")

    def boom(path):
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        outputs.write_all(out, [("small.txt", "x\n"), ("fails.bin", boom), ("big.csv", s)])
    # the file written before the failure stays (each is atomic); the staged one is gone
    assert sorted(p.name for p in out.iterdir()) == ["small.txt"]
