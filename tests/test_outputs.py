"""Text columns of the CSV writer against Python's csv module, and the atomic writer."""

import csv
import io
import os

import numpy as np
import pytest

from pcbgantry.io import outputs
from pcbgantry.io.csvformat import Labels, csv_bytes, write_csv
from pcbgantry.io.outputs import write_text_atomic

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


# ------------------------------------------------------------------ a failed write leaves nothing


def test_write_all_removes_what_it_wrote_when_a_later_write_fails(tmp_path):
    out = tmp_path / "new" / "out"

    def boom(path):
        raise OSError(28, "No space left on device", str(path))

    with pytest.raises(OSError, match="No space"):
        outputs.write_all(out, [("small.txt", "x\n"), ("big.csv", b"a,b\n"), ("fails.bin", boom)])
    # the files written before the failure are gone, and so are the directories made for them
    assert not (tmp_path / "new").exists()


def test_write_all_keeps_a_directory_that_was_there(tmp_path):
    (tmp_path / "keep.txt").write_text("mine\n")

    def boom(path):
        raise OSError(28, "No space left on device", str(path))

    with pytest.raises(OSError):
        outputs.write_all(tmp_path, [("small.txt", "x\n"), ("fails.bin", boom)])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt"]
