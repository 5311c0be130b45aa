"""A job is one continuous motion (issue 12): every move starts where the one before ended, and
the sampled joints never move faster than their axis allows, on every corpus job (each file
alone and each folder as a whole), the samples and a mixed Gerber + drill + G-code folder.

The checks are geometry and closed-form bounds: the table's own points, the sampled positions
against v_max (a joint that moves |dq| between samples dt apart went at least |dq| / dt at some
moment in between), and distance / travel feed for the time the joins need.
"""

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import CORPUS, ROOT, SAMPLES, corpus_file
from pcbgantry.board.gcode import read_gcode
from pcbgantry.board.inputs import expand_paths
from pcbgantry.pipeline.plan import PlanOptions, run_plan
from pcbgantry.machine import default_machine
from pcbgantry.motion.segment import gcode_to_moves, home_mm
from pcbgantry.motion.moves import KIND_CODES
from pcbgantry.motion.planner import plan_moves
from pcbgantry.motion.trajectory import sample

# Files a folder read picks up by their extension that are no board file.
NOT_BOARD_FILES = {"diptrace/LICENSE.txt": "the licence text; a .txt is taken for a drill file"}
# Jobs that need another placement than lower-left to fit the default machine's travel: the
# pcb2gcode folders hold the Gerbers in the CAD's page coordinates (Y about -170 .. -60 mm) and the
# G-code made from them in its own work coordinates (the board's corner at 0, the back mirrored
# to negative X), and one placement moves all of a job's files alike; kept in file coordinates
# and shifted, both fit.
OPTIONS = {
    "pcb2gcode-D1MiniGSR": PlanOptions(coverage="off", origin="file", offset=(125.0, 175.0)),
    "pcb2gcode-multivibrator": PlanOptions(coverage="off", origin="file", offset=(130.0, 95.0)),
}
SAMPLE_RATE_HZ = 50.0  # any rate bounds the speed; a 40 mm step is 2000 mm/s at this one


def _rel(path):
    """A job file's name in the test ids: below tests/data/corpus, or below the repository."""
    p = Path(path).resolve()
    return str(p.relative_to(CORPUS)) if p.is_relative_to(CORPUS) else str(p.relative_to(ROOT))


def _jobs():
    jobs = []
    folders = sorted(p for p in CORPUS.iterdir() if p.is_dir()) + [SAMPLES / "blinky", SAMPLES / "gcode"]
    for folder in folders:
        files = [p for p in expand_paths([str(folder)]) if _rel(p) not in NOT_BOARD_FILES]
        options = OPTIONS.get(folder.name, PlanOptions(coverage="off"))
        jobs.append(pytest.param(files, options, id=folder.name + "/"))
        jobs.extend(pytest.param([f], PlanOptions(coverage="off"), id=_rel(f)) for f in files)
    return jobs


def assert_continuous(start, end, tol_mm=1e-6):
    step = np.abs(start[1:] - end[:-1]).max(axis=1) if len(start) > 1 else np.zeros(0)
    worst = int(np.argmax(step)) if len(step) else 0
    assert not len(step) or step[worst] <= tol_mm, (
        f"move {worst + 1} starts {step[worst]:.6g} mm from where move {worst} ended")


def assert_within_joint_speed(plan, machine, rate_hz=SAMPLE_RATE_HZ):
    traj = sample(plan, machine, rate_hz)
    if len(traj) < 2:
        return
    v_max_m_s = np.array([a.v_max_mm_s for a in machine.axes]) / 1000.0  # joints q1, q2, q3 move as X, Y, Z
    dq_m = np.abs(np.diff(traj.q, axis=0))
    dt_s = np.diff(traj.t)[:, None]
    over = dq_m > v_max_m_s * dt_s * (1 + 1e-6) + 1e-12
    if over.any():
        k, j = np.argwhere(over)[0]
        raise AssertionError(f"joint {j + 1} moves {dq_m[k, j] * 1000:.6g} mm in {dt_s[k, 0]:.6g} s at "
                             f"t = {traj.t[k]:.6g} s (v_max {v_max_m_s[j] * 1000:g} mm/s)")


def assert_parts_bookkeeping(job):
    """Each layer's rows are its own and the rows between them are ours (home, join)."""
    ours = np.isin(job.moves.source, [i for i, s in enumerate(job.moves.sources) if s in ("home", "join")])
    in_part = np.zeros(len(job.moves), bool)
    for lj in job.layers:
        assert not in_part[lj.first_move:lj.first_move + lj.n_moves].any()
        in_part[lj.first_move:lj.first_move + lj.n_moves] = True
    assert np.array_equal(in_part, ~ours)


@pytest.mark.parametrize("paths, options", _jobs())
def test_every_job_is_one_continuous_motion_within_joint_speed(paths, options):
    m = default_machine()
    job = run_plan([str(p) for p in paths], m, options)
    mv = job.moves
    if len(mv):
        assert np.array_equal(mv.start[0], home_mm(m))  # every job starts at home
    assert_continuous(mv.start, mv.end)
    assert_parts_bookkeeping(job)
    assert_within_joint_speed(job.plan, m)


def _mixed_folder(tmp_path):
    """Gerber copper and outline, an Excellon drill file and two G-code programs in one folder."""
    tmp_path.mkdir()
    for f in sorted((SAMPLES / "blinky").iterdir()) + [SAMPLES / "gcode" / "blinky-isolation.ngc",
                                                      corpus_file("arduino-shield/arduino-shield_drill.ngc")]:
        shutil.copy(f, tmp_path / f.name)
    return tmp_path


def test_mixed_folder_is_continuous_in_the_library_and_in_moves_csv(tmp_path):
    folder = _mixed_folder(tmp_path / "in")
    m = default_machine()
    job = run_plan([str(folder)], m, PlanOptions(coverage="off"))
    ops = [lj.op for lj in job.layers]
    assert {"print", "drill", "outline", "gcode"} <= set(ops) and ops.count("gcode") == 2
    assert_continuous(job.moves.start, job.moves.end)
    assert_parts_bookkeeping(job)
    assert_within_joint_speed(job.plan, m)

    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "pcbgantry", "plan", str(folder), "-o", str(out), "--coverage", "off",
                        "--quiet"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    with open(out / "moves.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    xyz0 = np.array([[float(r[c]) for c in ("x0_mm", "y0_mm", "z0_mm")] for r in rows])
    xyz1 = np.array([[float(r[c]) for c in ("x1_mm", "y1_mm", "z1_mm")] for r in rows])
    assert_continuous(xyz0, xyz1)
    # summary.json's layers cover the rows of the files; the rest are the ways between them
    layers = json.loads((out / "summary.json").read_text())["layers"]
    src = np.array([r["source"] for r in rows])
    own = np.isin(src, ["home", "join"])
    covered = np.zeros(len(rows), bool)
    for lay in layers:
        covered[lay["first_move"]:lay["first_move"] + lay["n_moves"]] = True
    assert np.array_equal(covered, ~own)
    for lay in layers:
        if lay["op"] == "gcode":  # a program's rows are its file's lines
            part = src[lay["first_move"]:lay["first_move"] + lay["n_moves"]]
            assert all(s.startswith(lay["path"] + ":") for s in part)


ARDUINO = ["arduino-shield_back.ngc", "arduino-shield_drill.ngc", "arduino-shield_front.ngc",
           "arduino-shield_outline.ngc"]


def test_arduino_shield_programs_start_where_the_tool_is():
    """Each program starts where the tool is (home, then where the program before ended), as a
    controller runs it: nothing is inserted between them, and the tool never goes below the safe
    height anywhere but at the points the programs give (no plunge at the work origin)."""
    m = default_machine()
    t = m.tool
    safe_z = t.surface_z_mm + t.pen_up_mm
    paths = [str(corpus_file("arduino-shield/" + f)) for f in ARDUINO]
    job = run_plan(paths, m, PlanOptions(coverage="off"))
    mv = job.moves
    assert_continuous(mv.start, mv.end)
    assert_within_joint_speed(job.plan, m)
    assert np.isfinite(mv.start).all() and np.isfinite(mv.end).all()
    assert not any(s in ("home", "join") for s in mv.sources)  # no connecting moves at all

    at = home_mm(m)
    given_xy = []  # every XY a program gives, placed on the machine
    for lj, p in zip(job.layers, paths):
        prog = read_gcode(p)
        # the program's first motion is a pure Z move (G00 Z40): it starts where the tool is
        assert np.array_equal(mv.start[lj.first_move], at)
        assert np.array_equal(mv.end[lj.first_move][:2], at[:2])
        assert mv.end[lj.first_move][2] == pytest.approx(t.surface_z_mm + 40.0)
        # the rows with every axis given are the program's, placed as for the file alone
        ok = np.isfinite(prog.end).all(axis=1)
        xy = lj.placement.apply(prog.end[ok, :2])
        given_xy.append(xy)
        first_given = np.argmax(np.isfinite(prog.end[:, :2]).all(axis=1))
        # before the program gives X and Y, the tool stays at the XY where the part began
        part = mv.take(np.arange(lj.first_move, lj.first_move + lj.n_moves))
        src_line = np.array([int(part.source_of(i).rsplit(":", 1)[1]) for i in range(len(part))])
        before = src_line < prog.line[first_given]
        assert np.array_equal(part.end[before, :2], np.broadcast_to(at[:2], part.end[before, :2].shape))
        at = part.end[-1]
    given = np.unique(np.round(np.concatenate(given_xy), 9), axis=0)
    low = (mv.start[:, 2] < safe_z - 1e-9) | (mv.end[:, 2] < safe_z - 1e-9)
    home_xy = home_mm(m)[:2]
    for i in np.flatnonzero(low):
        for pt in (mv.start[i, :2], mv.end[i, :2]):
            at_given = (np.abs(given - pt).max(axis=1) < 1e-6).any()
            # the one exception: the first program's own G00 Z0.5 over home, then its rapid away
            assert at_given or np.array_equal(pt, home_xy), (i, mv.source_of(i), pt)
    for lj in job.layers:  # no move below the safe height at a program's work origin
        o = lj.placement.apply(np.zeros(2))
        at_o = low & ((np.abs(mv.start[:, :2] - o).max(1) < 1e-6) | (np.abs(mv.end[:, :2] - o).max(1) < 1e-6))
        assert not at_o.any()

    # the cycle time is less than when each program started at its work origin on the board
    # (joined by retract / travel / plunge to it, then the program's own G00 Z40 up again)
    from pcbgantry.board.gcode import parse_gcode
    from pcbgantry.motion.segment import join_parts

    parts = [gcode_to_moves(parse_gcode(Path(p).read_text(), p, start=(0, 0, 0)), m, lj.placement)
             for lj, p in zip(job.layers, paths)]
    at_origin = plan_moves(join_parts(parts, m)[0], m, profile=job.options.profile)
    assert job.plan.cycle_time < at_origin.cycle_time


def test_a_part_starting_outside_the_travel_is_named_by_its_own_line_not_by_the_join():
    from pcbgantry.board.gcode import parse_gcode
    from pcbgantry.errors import InputError
    from pcbgantry.motion.segment import Placement, check_travel, join_parts

    m = default_machine()
    a = gcode_to_moves(parse_gcode("G0 X10 Y10 Z1\nG1 X20 F600\n", "a.ngc"), m, Placement((50.0, 50.0)))
    b = gcode_to_moves(parse_gcode("G0 X10 Y10 Z1\nG1 X20 F600\n", "b.ngc"), m, Placement((-100.0, 50.0)))
    moves, rows = join_parts([a, b], m)
    assert_continuous(moves.start, moves.end)
    # b starts where the tool is (where a ended): its own first line goes outside
    assert rows[1][0] == rows[0][0] + len(a)
    with pytest.raises(InputError) as e:
        check_travel(moves, m)
    assert e.value.path == "b.ngc" and e.value.line == 1


def test_a_program_planned_alone_starts_from_home_with_its_own_z_move():
    from pcbgantry.board.gcode import parse_gcode
    from pcbgantry.motion.segment import Placement, from_home

    m = default_machine()
    home = home_mm(m)
    prog = parse_gcode("G0 Z5\nG0 X10 Y10\nG1 Z-0.1 F100\n", "a.ngc")
    mv = from_home(gcode_to_moves(prog, m, Placement((20.0, 30.0))), m)
    assert_continuous(mv.start, mv.end)
    assert len(mv) == 3 and not any(s in ("home", "join") for s in mv.sources)
    z5 = m.tool.surface_z_mm + 5
    np.testing.assert_array_equal(mv.start[0], home)  # a pure Z move over home's XY
    np.testing.assert_array_equal(mv.end[0], [home[0], home[1], z5])
    assert mv.kind[0] == (KIND_CODES["retract"] if z5 > home[2] else KIND_CODES["plunge"])
    np.testing.assert_array_equal(mv.end[1], [30, 40, z5])
    np.testing.assert_array_equal(mv.end[2], [30, 40, m.tool.surface_z_mm - 0.1])


@pytest.mark.parametrize("text, line, axis", [
    ("G21 F60\nG2 X1 Y1 I1 J0\n", 2, "X"),  # an arc starts where the tool is
    ("G2 X1 Y1 I1 J0 F60\n", 1, "X"),
    ("G0 X0 Y0\nG3 X1 Y1 Z-1 I1 F60\n", 2, "Z"),  # a helix needs the Z it starts from
    ("G91 G0 X1\n", 1, "X"),
    ("G0 X1 Y1\nG91\nG1 Z-1 F60\n", 3, "Z"),
    ("G0 X1\nG92 Y0\n", 2, "Y"),
    ("G81 X1 Y1 R1 Z-1 F60\n", 1, "Z"),
    ("G0 Z5\nG81 X1 R1 Z-1 F60\n", 2, "Y"),
])
def test_what_needs_an_axis_not_given_yet_is_an_error_naming_the_line(text, line, axis):
    from pcbgantry.board.gcode import parse_gcode
    from pcbgantry.errors import InputError

    with pytest.raises(InputError, match=f"{axis} is not known yet: give an absolute {axis}") as e:
        parse_gcode(text, "a.ngc")
    assert e.value.path == "a.ngc" and e.value.line == line
