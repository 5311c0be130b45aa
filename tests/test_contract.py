"""The command-line contract (README, issue 16): geometry a reader cannot read is an error unless
--lenient; every exit-2 message is one line naming the file (and the line where a statement is to
blame); inputs that are no regular file are refused before they are opened; an OUTDIR that cannot
be written is bad input; a failed write names its file and leaves nothing behind; a folder leaves
out the files in it that are no board file; progress on a terminal only."""

from __future__ import annotations

import errno
import io
import json
import os
import random
import re
import subprocess
import sys
from pathlib import Path

import pytest

import fuzz_harness as fh
from conftest import SAMPLES, corpus_file
from pcbgantry import cli
from pcbgantry.board.inputs import read_inputs
from pcbgantry.io.outputs import write_all, write_with
from pcbgantry.progress import Progress

EDGE = SAMPLES / "blinky" / "blinky-Edge_Cuts.gbr"
GOOD_ARC = "X30000000Y2000000I0J2000000D01*"  # line 19 of the sample's outline


def main(capsys, *argv):
    rc = cli.main([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def error_form(path) -> re.Pattern:
    """The one line of an exit-2 message about ``path`` (quoted as the command line quotes it)."""
    p = str(path) if str(path).isprintable() else repr(str(path))
    return re.compile(rf"^pcbgantry: error: {re.escape(p)}(:(\d+))?: .+\n?$")


def assert_error(rc, err, path, line=None):
    assert rc == 2, err
    m = error_form(path).match(err)
    assert m and err.count("\n") <= 1, err
    if line is not None:
        assert m[2] == str(line), err


def outline_with(tmp_path, replacement: str, name="edge.gbr") -> Path:
    p = tmp_path / name
    text = EDGE.read_text()
    assert GOOD_ARC in text
    p.write_text(text.replace(GOOD_ARC, replacement))
    return p


# --- geometry the reader cannot read ------------------------------------------------------------


@pytest.mark.parametrize("garbled", ["X300\x0100000Y2000000I0J2000000D01*", "X30000000Y20#0000I0J2000000D01*"])
def test_a_garbled_draw_is_an_error_at_its_line(tmp_path, capsys, garbled):
    p = outline_with(tmp_path, garbled)
    out = tmp_path / "out"
    for argv in (["info", p], ["plan", p, "-o", out], ["report", p, "-o", out]):
        rc, _, err = main(capsys, *argv, "--quiet")
        assert_error(rc, err, p, line=19)
        assert "--lenient" in err
        assert not out.exists()


def test_lenient_skips_it_and_lists_the_skip(tmp_path, capsys):
    p = outline_with(tmp_path, "X300\x0100000Y2000000I0J2000000D01*")
    out = tmp_path / "out"
    rc, _, err = main(capsys, "plan", p, "-o", out, "--quiet", "--lenient")
    assert rc == 0, err
    warnings = json.loads((out / "summary.json").read_text())["warnings"]
    skips = [w for w in warnings if "line 19" in w and "skipped" in w]
    assert len(skips) == 1 and skips[0].startswith(str(p)), warnings
    assert re.search(r"^pcbgantry: warning: .*line 19: .*skipped", err, re.M), err
    rc, stdout, _ = main(capsys, "info", "--json", p, "--lenient")
    assert rc == 0 and any("line 19" in w for w in json.loads(stdout)[0]["warnings"])


def test_an_arc_without_offsets_is_an_error_unless_lenient(tmp_path, capsys):
    p = outline_with(tmp_path, "X30000000Y2000000D01*")  # G03 mode, no I/J: the corner's arc
    rc, _, err = main(capsys, "info", p)
    assert_error(rc, err, p, line=19)
    rc, out, err = main(capsys, "info", p, "--lenient")
    assert rc == 0 and "straight line" in out


def test_an_unknown_statement_without_geometry_stays_a_warning(tmp_path, capsys):
    p = outline_with(tmp_path, GOOD_ARC + "\n%XYZ*%")
    rc, out, err = main(capsys, "info", p)
    assert rc == 0, err
    assert "Unknown statement" in out


def test_every_command_that_reads_files_takes_lenient():
    parser = cli.build_parser()
    for argv in (["info", "f"], ["plan", "f", "-o", "o"], ["report", "f", "-o", "o"],
                 ["stream", "f", "--interface", "virtual"]):
        assert parser.parse_args(argv + ["--lenient"]).lenient is True


# --- inputs that are no regular file --------------------------------------------------------------


def test_a_fifo_is_refused_before_it_is_opened(tmp_path):
    fifo = tmp_path / "board.gbr"
    os.mkfifo(fifo)
    out = tmp_path / "out"
    for argv in (["info", str(fifo)], ["plan", str(fifo), "-o", str(out)],
                 ["plan", str(EDGE), "-o", str(out), "--machine", str(fifo)]):
        # nothing writes to the FIFO: opening it for reading would block until the timeout
        r = subprocess.run([sys.executable, "-m", "pcbgantry", *argv, "--quiet"], capture_output=True,
                           text=True, timeout=60)
        assert r.returncode == 2 and error_form(fifo).match(r.stderr) and "FIFO" in r.stderr, r.stderr
        assert not out.exists()


@pytest.mark.parametrize("path", ["/dev/zero", "-"])
def test_devices_and_stdin_are_refused(capsys, path):
    rc, _, err = main(capsys, "info", path)
    assert_error(rc, err, path)


def test_a_directory_where_a_file_is_expected(tmp_path, capsys):
    rc, _, err = main(capsys, "plan", EDGE, "-o", tmp_path / "out", "--machine", tmp_path)
    assert_error(rc, err, tmp_path)
    assert "directory" in err


# --- one line, naming the file ------------------------------------------------------------------


def test_a_file_name_with_a_newline_stays_on_one_line(tmp_path, capsys):
    p = outline_with(tmp_path, "X300\x0100000Y2000000I0J2000000D01*", name="edge\nF_Cu.gbr")
    rc, _, err = main(capsys, "info", p)
    assert_error(rc, err, p, line=19)
    assert repr(str(p)) in err and err.count("\n") == 1
    # and the statement's stray byte is written as its escape
    assert "\\x01" in err


def _mutants(n_per_seed=6, seed=16):
    """Deterministic mutants of a few corpus files (fuzz_harness's operators)."""
    rng = random.Random(seed)
    for rel in ("eagle-newer/profile.gbr", "diptrace/mainboard_BoardOutline.gbr", "pcb-rnd/power-art.gko",
                "allegro/ncdrill-1-4.drl", "kroneum/kroneum-PTH.drl", "kroneum/cutout.nc",
                "pcb2gcode-multivibrator/expected-outline.ngc"):
        data = corpus_file(rel).read_bytes()
        for _ in range(n_per_seed):
            ops = [(rng.randrange(fh.N_OPS), rng.randrange(2**30), rng.randrange(2**30))
                   for _ in range(rng.randint(1, 3))]
            yield rel.rsplit("/", 1)[-1], fh.mutate(data, ops)


# messages about a whole file, not one statement of it: these need no line
WHOLE_FILE = re.compile(r"cannot tell what this file is|no such file|is a directory|not a regular file|"
                        r"directory holds no|standard input|permission denied")


def test_every_bad_input_message_names_the_file_and_line(tmp_path, capsys):
    """Mutants, and boards placed outside the machine's travel (a drill file, a board edge, a
    pad fill), through `plan`: each exit 2 is one line naming the input path, with the line
    unless the message is about the whole file."""
    cases = [(name, data, []) for name, data in _mutants()]
    for rel in ("allegro/ncdrill-1-4.drl", "pcb-rnd/power-art.gko", "eagle-newer/profile.gbr",
                "kroneum/kroneum-F.Cu.gbr"):
        cases.append((rel.rsplit("/", 1)[-1], corpus_file(rel).read_bytes(), ["--origin", "file", "--offset", "250,0"]))
    seen = 0
    for k, (name, data, extra) in enumerate(cases):
        d = tmp_path / str(k)
        d.mkdir()
        p = d / name
        p.write_bytes(data)
        out = d / "out"
        rc, _, err = main(capsys, "plan", p, "-o", out, "--quiet", "--coverage", "off", *extra)
        assert rc in (0, 2), err
        if rc != 2:
            continue
        seen += 1
        m = error_form(p).match(err)
        assert m and err.count("\n") == 1, err
        assert m[2] or WHOLE_FILE.search(err), f"no line in: {err}"
        assert not out.exists()
    assert seen >= 20  # the sweep saw bad inputs


# --- output -----------------------------------------------------------------------------------------


def test_a_write_that_fails_names_its_file_and_leaves_nothing(tmp_path):
    out = tmp_path / "new" / "out"

    def full(fh):
        fh.write(b"partial")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    with pytest.raises(OSError) as e:
        write_all(out, [("a.txt", "first"), ("b.bin", lambda p: write_with(p, full))])
    assert e.value.errno == errno.ENOSPC and e.value.filename == str(out / "b.bin")
    assert not (tmp_path / "new").exists()


def _tmpfs(path: Path, options: str):
    """A tmpfs mounted at ``path`` (made) with ``options``, unmounted afterwards. Mounting needs
    root: elsewhere the test skips, as a user's machine cannot give it one."""
    path.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs ({options}) here (needs root): {r.stderr.strip()}")
    yield path
    subprocess.run(["umount", str(path)], check=False)


@pytest.fixture
def small_tmpfs(tmp_path):
    """A 200 KB tmpfs: a full disk."""
    yield from _tmpfs(tmp_path / "full", "size=200k")


def test_disk_full_exits_1_naming_the_file(small_tmpfs, capsys):
    out = small_tmpfs / "out"
    rc, _, err = main(capsys, "plan", SAMPLES / "blinky", "-o", out, "--quiet")
    assert rc == 1, err
    assert re.match(rf"^pcbgantry: error: {re.escape(str(out))}/[a-z_]+\.(csv|png|json): No space left on device\n$", err), err
    assert not out.exists() and not os.listdir(small_tmpfs)


@pytest.fixture
def read_only_dir(tmp_path):
    yield from _tmpfs(tmp_path / "ro", "ro,size=64k")


@pytest.mark.parametrize("where", ["/proc", "/sys", "read-only"])
def test_an_outdir_that_cannot_be_written_is_bad_input(where, request, capsys):
    base = Path(request.getfixturevalue("read_only_dir")) if where == "read-only" else Path(where)
    if not base.is_dir():
        pytest.skip(f"no {where} here")
    out = base / "pcbgantry-out"
    rc, _, err = main(capsys, "plan", EDGE, "-o", out, "--quiet")
    assert_error(rc, err, out)
    assert not out.exists()


# --- folders ------------------------------------------------------------------------------------------


def test_a_folder_leaves_out_what_is_no_board_file(tmp_path, capsys):
    folder = corpus_file("diptrace")
    out = tmp_path / "out"
    rc, _, err = main(capsys, "plan", folder, "-o", out, "--quiet", "--coverage", "off")
    assert rc == 0, err
    s = json.loads((out / "summary.json").read_text())
    assert {Path(l["path"]).name for l in s["layers"]} == {
        "mainboard.drl", "mainboard_BoardOutline.gbr", "mainboard_Bottom.gbr", "mainboard_Top.gbr"}
    assert any("LICENSE.txt" in w and "left out" in w for w in s["warnings"]), s["warnings"]
    assert "LICENSE.txt" in err
    # named explicitly, it must be a board file
    rc, _, err = main(capsys, "info", folder / "LICENSE.txt")
    assert_error(rc, err, folder / "LICENSE.txt")


# --- progress -----------------------------------------------------------------------------------------


class FakeTTY(io.StringIO):
    def isatty(self):
        return True


def _big_gcode(tmp_path, mb=3) -> Path:
    p = tmp_path / "big.ngc"
    line = "G1 X10.000 Y20.000 F600\nG1 X20.000 Y10.000\n"
    p.write_text("G21\nG90\n" + line * (mb * 1_000_000 // len(line)) + "M2\n")
    return p


def _big_gerber(tmp_path, mb=3) -> Path:
    p = tmp_path / "big.gbr"
    # draws and moves, the aperture changing every 1000 statements (as a board's do)
    body = "".join(f"X{1000000 + 10 * (i % 5000)}Y{2000000 + 10 * (i % 3)}D0{1 + i % 2}*\n"
                   + ("" if i % 1000 else f"D1{i // 1000 % 2}*\n") for i in range(150_000))
    head = "%FSLAX46Y46*%\n%MOMM*%\n%ADD10C,0.1*%\n%ADD11C,0.2*%\nD10*\nX0Y0D02*\n"
    reps = max(1, mb * 1_000_000 // len(body))
    p.write_text(head + body * reps + "M02*\n")
    return p


@pytest.mark.parametrize("make", [_big_gcode, _big_gerber])
def test_reading_shows_bytes_read_on_a_terminal(tmp_path, make):
    p = make(tmp_path)
    size = p.stat().st_size
    tty = FakeTTY()
    read_inputs([str(p)], progress=Progress(stream=tty, interval=0.0))
    draws = tty.getvalue().split("\r")
    reading = [d for d in draws if d.startswith("reading big")]
    done = [float(m[1]) for d in reading if (m := re.search(r"\]\s+([\d.]+)%", d))]
    assert len([f for f in done if 0 < f < 100]) >= 2, draws  # updates while reading
    assert done[-1] == 100.0 and f"/{size / 1e6:.1f} MB" in reading[-1]


def test_no_progress_when_quiet_or_not_a_terminal(tmp_path, capsys, monkeypatch):
    p = _big_gcode(tmp_path, mb=1)
    buf = io.StringIO()
    read_inputs([str(p)], progress=Progress(stream=buf, interval=0.0))
    assert buf.getvalue() == ""
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    rc, _, err = main(capsys, "info", p, "--quiet")
    assert rc == 0 and "\r" not in err
    rc, _, err = main(capsys, "info", p)
    assert rc == 0 and "\rreading big.ngc" in err and "100.0%" in err
