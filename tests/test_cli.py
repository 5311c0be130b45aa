"""The command line as a user meets it: exit codes, error messages, nothing left behind on error."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import SAMPLES, corpus_file

BLINKY = SAMPLES / "blinky"
GCODE = SAMPLES / "gcode" / "blinky-isolation.ngc"
ERROR_LINE = re.compile(r"^pcbgantry: error: [^\n]+:\d+: .+", re.M)


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "pcbgantry", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd)


def assert_input_error(r, outdir: Path | None = None, with_line=True):
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr, r.stderr
    assert r.stderr.startswith("pcbgantry: error: "), r.stderr
    if with_line:
        assert ERROR_LINE.search(r.stderr), r.stderr
    if outdir is not None:
        assert not outdir.exists() or not any(outdir.iterdir()), list(outdir.iterdir())


def test_help_teaches():
    r = run("--help")
    assert r.returncode == 0
    for word in ("info", "plan", "machine", "examples"):
        assert word in r.stdout
    r = run("plan", "--help")
    assert r.returncode == 0 and "moves.csv" in r.stdout and "--origin" in r.stdout


def test_plan_sample_board(tmp_path):
    out = tmp_path / "out"
    r = run("plan", BLINKY, "-o", out, "--quiet")
    assert r.returncode == 0, r.stderr
    for name in ("moves.csv", "summary.json", "preview.png", "plan.csv"):
        assert (out / name).stat().st_size > 0
    s = json.loads((out / "summary.json").read_text())
    assert set(s["placement"]) == {"offset_mm", "mirror_x"}
    # what was printed is what summary.json says, all of it (flushed before the quick exit)
    lines = r.stdout.splitlines()
    assert lines[0].startswith(f"{s['n_moves']} moves, placement offset")
    for name, d in s["moves_by_kind"].items():
        assert any(l.split()[:2] == [name, str(d["count"])] for l in lines), name
    assert lines[-1].startswith("wrote ") and lines[-1].endswith("summary.json")
    header = (out / "moves.csv").read_text().splitlines()[0]
    assert header == "index,kind,x0_mm,y0_mm,z0_mm,x1_mm,y1_mm,z1_mm,feed_mm_s,arc_radius_mm,dwell_s,source"
    assert not list(out.glob("*.tmp")) and not list(out.glob(".*"))
    # written through temporary files, but with the usual permissions (not mkstemp's 0600)
    umask = os.umask(0)
    os.umask(umask)
    assert (out / "moves.csv").stat().st_mode & 0o777 == 0o666 & ~umask


def test_info_json_contract():
    r = run("info", "--json", BLINKY, GCODE)
    assert r.returncode == 0, r.stderr
    items = {Path(d["path"]).name: d for d in json.loads(r.stdout)}
    g = items["blinky-F_Cu.gbr"]
    assert g["kind"] == "gerber" and g["role"] == "copper_top" and g["units"] == "mm"
    for k in ("bounds_mm", "dark_area_mm2", "n_draws", "n_flashes", "n_regions"):
        assert k in g
    d = items["blinky-PTH.drl"]
    assert d["kind"] == "excellon" and d["role"] == "drill" and d["n_holes"] == 5 and d["n_slots"] == 1
    assert {t["diameter_mm"] for t in d["tools"]} == {0.4, 1.0, 1.2}
    c = items["blinky-isolation.ngc"]
    assert c["kind"] == "gcode"
    for k in ("n_lines", "rapid_length_mm", "feed_length_mm"):
        assert k in c
    assert items["blinky-B_Cu.gbr"]["role"] == "copper_bottom"
    assert items["blinky-Edge_Cuts.gbr"]["role"] == "outline"


def test_truncated_gerber(tmp_path):
    text = (BLINKY / "blinky-F_Cu.gbr").read_text()
    bad = tmp_path / "cut-F_Cu.gbr"
    bad.write_text(text[: len(text) // 2])
    out = tmp_path / "out"
    assert_input_error(run("plan", bad, "-o", out), out, with_line=False)
    assert str(bad) in run("plan", bad, "-o", out).stderr


def test_garbage_files(tmp_path):
    out = tmp_path / "out"
    for name, text in [("junk.gbr", "%FSLAX46Y46*%\n%MOMM*%\nthis is not gerber at all\n"),
                       ("junk.drl", "M48\nMETRIC\nT1C0.8\n%\nT1\nX1.0Yabc\nM30\n"),
                       ("junk.ngc", "G21 G90\nG1 X1 Y2 F100\nG1 X1..2\n")]:
        p = tmp_path / name
        p.write_text(text)
        assert_input_error(run("plan", p, "-o", out), out, with_line=False)


def test_unsupported_gcode_word(tmp_path):
    p = tmp_path / "comp.ngc"
    p.write_text("G21 G90\nG0 X1 Y1\nG41 D1\nG1 X5 F100\n")
    out = tmp_path / "out"
    r = run("plan", p, "-o", out)
    assert_input_error(r, out)
    assert f"{p}:3:" in r.stderr and "G41" in r.stderr


def test_move_outside_travel(tmp_path):
    p = tmp_path / "far.ngc"
    p.write_text("G21 G90\nG0 Z1\nG0 X0 Y0\nG1 Z-0.1 F60\nG1 X500 F300\nG0 Z1\n")
    out = tmp_path / "out"
    r = run("plan", p, "-o", out)
    assert_input_error(r, out)
    assert f"{p}:5:" in r.stderr and "travel" in r.stderr


def test_huge_coordinate_and_huge_arc(tmp_path):
    out = tmp_path / "out"
    p = tmp_path / "huge.ngc"
    p.write_text("G21 G90\nG0 X0 Y0\nG1 X1000000000000 F100\n")
    assert_input_error(run("plan", p, "-o", out), out)
    q = tmp_path / "arc.ngc"
    q.write_text("G21 G90\nG0 X0 Y0\nG2 X0 Y0 I1000000000 J0 F100\n")
    assert_input_error(run("plan", q, "-o", out), out)


def test_missing_file(tmp_path):
    out = tmp_path / "out"
    r = run("plan", tmp_path / "nope.gbr", "-o", out)
    assert_input_error(r, out, with_line=False)
    assert "nope.gbr" in r.stderr


def test_empty_layer_is_a_warning(tmp_path):
    p = tmp_path / "empty-F_Cu.gbr"
    p.write_text("%FSLAX46Y46*%\n%MOMM*%\n%ADD10C,0.1*%\nM02*\n")
    out = tmp_path / "out"
    r = run("plan", p, BLINKY / "blinky-Edge_Cuts.gbr", "-o", out, "--quiet")
    assert r.returncode == 0, r.stderr
    assert "warning" in r.stderr and "empty" in r.stderr


def test_kicad_board_from_corpus_plans(tmp_path):
    f = corpus_file("arduino-shield/arduino-shield-F_Cu.gbr")
    e = corpus_file("arduino-shield/arduino-shield-Edge_Cuts.gbr")
    out = tmp_path / "out"
    r = run("plan", f, e, "-o", out, "--quiet")
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["coverage"]["coverage"] >= 0.98 and s["coverage"]["spill"] <= 0.01
    # the job's figures are the print layer's own (one print layer here)
    tp = next(l["toolpaths"] for l in s["layers"] if l["op"] == "print")
    assert s["coverage"]["coverage"] == pytest.approx(tp["coverage"])
    assert s["coverage"]["spill"] == pytest.approx(tp["spill_fraction"])
    assert s["travel_ordering"]["after_mm"] <= s["travel_ordering"]["before_mm"]


def test_outdir_that_cannot_be_a_directory(tmp_path):
    # OUTDIR a file, or under one: bad input, said before any work is done
    f = tmp_path / "notes.txt"
    f.write_text("mine\n")
    for out in (f, f / "out"):
        r = run("plan", BLINKY, "-o", out, "--quiet")
        assert_input_error(r, with_line=False)
        assert str(f) in r.stderr and "is a file" in r.stderr
    assert f.read_text() == "mine\n"


def test_a_write_the_system_refuses_is_an_error_not_a_traceback(tmp_path):
    # /proc takes no new directories (even for root, who passes the permission check)
    r = run("plan", BLINKY, "-o", "/proc/pcbgantry-test/out", "--quiet")
    assert r.returncode in (1, 2), (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr and r.stderr.startswith("pcbgantry: error: "), r.stderr


def test_stdout_on_a_full_disk_is_an_error_not_a_traceback(tmp_path):
    # the summary cannot be printed: said on stderr, exit 1; the files are written all the same
    out = tmp_path / "out"
    with open("/dev/full", "w") as full:
        r = subprocess.run([sys.executable, "-m", "pcbgantry", "plan", str(BLINKY), "-o", str(out)],
                           stdout=full, stderr=subprocess.PIPE, text=True)
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr and "pcbgantry: error: " in r.stderr
    assert "No space left on device" in r.stderr
    assert (out / "summary.json").stat().st_size > 0
