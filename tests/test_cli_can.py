"""`pcbgantry stream` from the command line against simulated drives, in one process on
python-can's `virtual` interface (the SocketCAN path is in test_socketcan_vm.py)."""

import json
import re
import sys

import cantools
import numpy as np

from conftest import SAMPLES
from pcbgantry import cli
from pcbgantry.can.dbc import make_dbc
from pcbgantry.pipeline.plan import PlanOptions, run_plan
from pcbgantry.machine import default_machine

DRILL = SAMPLES / "blinky" / "blinky-PTH.drl"


def test_stream_board_file_ends_on_the_plan(tmp_path, drives, capsys):
    log = tmp_path / "run.log"
    js = tmp_path / "stream.json"
    rc = cli.main(["stream", str(DRILL), "--interface", "virtual", "--channel", drives, "--fast",
                   "--log", str(log), "--json", str(js), "--quiet"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    s = json.loads(js.read_text())
    assert s["ok"] and s["cycles"] >= s["planned_cycles"] > 100
    # Where the plan ends, computed independently of the streamer: the move table's last point.
    m = default_machine()
    job = run_plan([str(DRILL)], m, PlanOptions())
    end = job.moves.end[-1]
    inc = np.array([a.increments_per_mm for a in m.axes])
    assert np.all(np.abs(np.array(s["final_position_mm"]) - end) * inc <= 1.0 + 1e-9)
    # cantools reads the whole log with our DBC.
    db = cantools.database.load_string(make_dbc(), "dbc")
    ids = {msg.frame_id for msg in db.messages}
    n = 0
    for line in log.read_text().splitlines():
        ts, chan, frame = line.split()[:3]  # candump -L, python-can adds an R/T flag
        can_id, data = frame.split("#")
        can_id = int(can_id, 16)
        if can_id in ids:
            db.decode_message(can_id, bytes.fromhex(data))
            n += 1
    assert n > 3 * s["planned_cycles"]


def test_stream_without_drives_is_refused_with_exit_1(tmp_path, capsys):
    rc = cli.main(["stream", str(DRILL), "--interface", "virtual", "--channel", "nobody-here", "--fast", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 1 and "pcbgantry: stream" in err


def test_bad_bus_is_an_input_error(capsys):
    rc = cli.main(["stream", str(DRILL), "--interface", "no-such-interface", "--channel", "x", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("pcbgantry: error:")


def _stream_cli(channel, capsys, monkeypatch, *extra):
    """`pcbgantry stream --fast` with stderr taken for a terminal (where progress is drawn)."""
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    rc = cli.main(["stream", str(DRILL), "--interface", "virtual", "--channel", channel, "--fast", *extra])
    out = capsys.readouterr()
    assert rc == 0, out.err
    return out


def test_stream_shows_progress_on_stderr(drives, capsys, monkeypatch):
    out = _stream_cli(drives, capsys, monkeypatch)
    cycles = int(re.search(r"^cycles (\d+)/(\d+)", out.out, re.M).group(2))  # the summary, on stdout
    bar = re.findall(rf"\rstream {cycles} cycles\s+\[#*\s*\]\s+([\d.]+)%", out.err)
    assert bar and float(bar[-1]) == 100.0, out.err
    assert "\r" not in out.out and "stream " not in out.out


def test_stream_quiet_shows_no_progress(drives, capsys, monkeypatch):
    out = _stream_cli(drives, capsys, monkeypatch, "--quiet")
    assert "\r" not in out.err and "%" not in out.err
    assert re.search(r"^cycles \d+/\d+", out.out, re.M)
