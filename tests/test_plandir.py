"""A plan directory is the plan: `report PLANDIR` and `stream PLANDIR` work on the plan `plan`
wrote (same moves, same timing), apply the timing options given and refuse the others."""

import csv
import json

import numpy as np
import pytest

from conftest import SAMPLES, corpus_file
from pcbgantry import cli
from pcbgantry.pipeline.plan import PlanOptions, run_plan
from pcbgantry.machine import default_machine, load
from pcbgantry.pipeline.plandir import load_plan_dir

BLINKY = SAMPLES / "blinky"
CHIBI = corpus_file("kicad-older/chibi_2024-F.Cu.gbr")
SHIELD = corpus_file("arduino-shield/arduino-shield_front.ngc")  # G04 P1 dwells
DRILL = BLINKY / "blinky-PTH.drl"
# arcs both ways and dwells: 0.75 s of the cycle is dwelling
SMALL_GCODE = """G21 G90 G17
G0 Z5
G0 X10 Y10
G1 Z-0.1 F120
G2 X20 Y10 I5 J0 F300
G4 P0.5
G3 X10 Y10 I-5 J0
G1 X10 Y20
G4 P0.25
G0 Z5
"""
WEAK = '[axes.x.motor]\ntorque_constant_Nm_A = 0.01475\n[axes.y.motor]\ntorque_constant_Nm_A = 0.01475\n'
REL = 1e-9


@pytest.fixture
def small_gcode(tmp_path):
    p = tmp_path / "small.ngc"
    p.write_text(SMALL_GCODE)
    return p


def main(*args):
    return cli.main([str(a) for a in args])


def plan_dir(tmp_path, files, fmt="csv", *extra):
    d = tmp_path / f"plan-{fmt}"
    assert main("plan", *files, "-o", d, "--format", fmt, "--quiet", *extra) == 0
    return d


def summary(d):
    return json.loads((d / "summary.json").read_text())


def test_small_gcode_has_arcs_and_dwells(small_gcode):
    """(what the G-code cases below rely on)"""
    job = run_plan([str(small_gcode)], default_machine(), PlanOptions())
    assert np.isfinite(job.moves.arc_radius).sum() > 10
    assert sorted(job.moves.dwell[job.moves.dwell > 0]) == [0.25, 0.5]


@pytest.mark.parametrize("fmt", ["csv", "npz"])
@pytest.mark.parametrize("case", ["blinky", "chibi", "shield", "small"])
def test_plan_dir_reads_back_as_the_plan(tmp_path, small_gcode, case, fmt):
    """The moves read back are the moves planned, and re-timed they give the plan's timing."""
    files = {"blinky": [BLINKY], "chibi": [CHIBI], "shield": [SHIELD], "small": [small_gcode]}[case]
    d = plan_dir(tmp_path, files, fmt, "--coverage", "off")
    assert sorted(p.name for p in d.glob(f"*.{fmt}")) == [f"moves.{fmt}", f"plan.{fmt}"]
    job = run_plan([str(f) for f in files], default_machine(), PlanOptions(coverage="off"))
    back = load_plan_dir(str(d))
    for name in ("start", "end", "kind", "feed", "arc_radius", "dwell"):
        np.testing.assert_array_equal(getattr(back.moves, name), getattr(job.moves, name), err_msg=name)
    assert [back.moves.source_of(i) for i in range(0, len(job.moves), 97)] == \
           [job.moves.source_of(i) for i in range(0, len(job.moves), 97)]
    assert back.plan.cycle_time == pytest.approx(job.plan.cycle_time, rel=REL)
    np.testing.assert_allclose(back.plan.t_start, job.plan.t_start, rtol=REL, atol=1e-12)
    np.testing.assert_allclose(back.plan.duration, job.plan.duration, rtol=REL, atol=1e-12)
    assert back.plan.cycle_time == pytest.approx(summary(d)["cycle_time_s"], rel=REL)
    assert not back.warnings


@pytest.mark.parametrize("fmt", ["csv", "npz"])
@pytest.mark.parametrize("case", ["blinky", "shield", "small"])
def test_report_plan_dir_equals_report_files(tmp_path, small_gcode, case, fmt):
    files = {"blinky": [BLINKY], "shield": [SHIELD], "small": [small_gcode]}[case]
    d = plan_dir(tmp_path, files, fmt)
    a, b = tmp_path / "from-files", tmp_path / "from-dir"
    assert main("report", *files, "-o", a, "--quiet", "--rate", "200") == 0
    assert main("report", d, "-o", b, "--quiet", "--rate", "200") == 0
    sa, sb = summary(a), summary(b)
    assert sb["cycle_time_s"] == pytest.approx(sa["cycle_time_s"], rel=REL)
    for key in ("n_moves", "moves_by_kind", "feasible", "infeasible_moves", "dynamics"):
        assert sb[key] == sa[key], key
    for k, v in sa["time_by_kind_s"].items():
        assert sb["time_by_kind_s"][k] == pytest.approx(v, rel=REL, abs=1e-12)
    for xa, xb in zip(sa["axes"], sb["axes"]):
        for k, v in xa.items():
            assert xb[k] == (pytest.approx(v, rel=REL, abs=1e-12) if isinstance(v, float) else v), k
    assert (b / "dynamics.csv").read_bytes() == (a / "dynamics.csv").read_bytes()


def test_dwells_are_kept(tmp_path, small_gcode):
    """The dwell rows of the report's plan last what G4 asked for."""
    d = plan_dir(tmp_path, [small_gcode])
    out = tmp_path / "rep"
    assert main("report", d, "-o", out, "--quiet") == 0
    with open(out / "plan.csv") as fh:
        dwell = sorted(float(r["duration_s"]) for r in csv.DictReader(fh) if r["kind"] == "dwell")
    assert dwell == [0.25, 0.5]


@pytest.mark.parametrize("extra", [["--profile", "rest"], ["--blend", "0.02", "--junction-deviation", "0.05"],
                                   ["--jerk", "20000"]])
def test_timing_options_re_time_a_plan_dir(tmp_path, extra):
    d = plan_dir(tmp_path, [BLINKY])
    a, b = tmp_path / "from-files", tmp_path / "from-dir"
    assert main("report", BLINKY, "-o", a, "--quiet", "--rate", "100", *extra) == 0
    assert main("report", d, "-o", b, "--quiet", "--rate", "100", *extra) == 0
    sa, sb = summary(a), summary(b)
    assert sb["cycle_time_s"] == pytest.approx(sa["cycle_time_s"], rel=REL)
    assert abs(sb["cycle_time_s"] - summary(d)["cycle_time_s"]) > 1e-3  # the option changed the plan
    assert sb["plan_options"] == sa["plan_options"]
    assert (b / "dynamics.csv").read_bytes() == (a / "dynamics.csv").read_bytes()


def test_machine_is_the_recorded_one_unless_given(tmp_path):
    weak = tmp_path / "weak.toml"
    weak.write_text(WEAK + "[axes.x]\na_max_mm_s2 = 700.0\n")
    d = plan_dir(tmp_path, [DRILL], "csv", "--machine", weak)
    assert load_plan_dir(str(d)).machine == load(str(weak))
    assert load_plan_dir(str(d)).plan.cycle_time == pytest.approx(summary(d)["cycle_time_s"], rel=REL)
    given = load_plan_dir(str(d), default_machine())
    assert given.plan.cycle_time == pytest.approx(
        run_plan([str(DRILL)], default_machine(), PlanOptions()).plan.cycle_time, rel=REL)


def test_limit_by_motors_re_applies_deterministically(tmp_path):
    weak = tmp_path / "weak.toml"
    weak.write_text(WEAK)
    d = plan_dir(tmp_path, [DRILL], "csv", "--machine", weak, "--limit-by-motors", "--margin", "0.5")
    s = summary(d)
    assert s["plan_options"]["limit_by_motors"] is True and s["plan_options"]["margin"] == 0.5
    back = load_plan_dir(str(d))
    direct = run_plan([str(DRILL)], load(str(weak)), PlanOptions(limit_by_motors=True, margin=0.5))
    assert back.plan.cycle_time == direct.plan.cycle_time == pytest.approx(s["cycle_time_s"], rel=REL)
    assert back.limit_report == direct.limit_report == s["limit_by_motors"]
    assert s["limit_by_motors"]["moves_lowered"] > 0


@pytest.mark.parametrize("option", [["--mode", "print"], ["--origin", "center"], ["--offset", "1,2"], ["--mirror"],
                                    ["--no-mirror"], ["--coverage", "off"], ["--kind", "gerber"],
                                    ["--gerber-backend", "pygerber"]])
def test_options_that_change_toolpaths_are_refused(tmp_path, capsys, option):
    d = plan_dir(tmp_path, [DRILL])
    capsys.readouterr()
    out = tmp_path / "rep"
    assert main("report", d, "-o", out, "--quiet", *option) == 2
    err = capsys.readouterr().err
    assert err.startswith("pcbgantry: error:") and option[0] in err and "plan directory" in err
    assert not out.exists()
    js = tmp_path / "stream.json"
    assert main("stream", d, "--interface", "virtual", "--channel", "nobody", "--json", js, "--quiet", *option) == 2
    assert option[0] in capsys.readouterr().err and not js.exists()


def test_a_bad_margin_is_refused(tmp_path, capsys):
    out = tmp_path / "out"
    assert main("plan", DRILL, "-o", out, "--margin", "1.5", "--quiet") == 2
    assert "margin" in capsys.readouterr().err and not out.exists()


def test_stream_plan_dir_limit_by_motors_streams_the_limited_plan(tmp_path, drives, capsys):
    weak = tmp_path / "weak.toml"
    weak.write_text(WEAK)
    d = plan_dir(tmp_path, [DRILL], "csv", "--machine", weak)
    js = tmp_path / "stream.json"
    period = 0.002
    assert main("stream", d, "--interface", "virtual", "--channel", drives, "--fast", "--json", js,
                "--quiet", "--limit-by-motors") == 0, capsys.readouterr().err
    cycles = json.loads(js.read_text())["planned_cycles"]
    limited = run_plan([str(DRILL)], load(str(weak)), PlanOptions(limit_by_motors=True)).plan.cycle_time
    # t = 0 .. the cycle time, a SYNC every period
    assert cycles == int(np.floor(limited / period + 1e-9)) + 1
    assert limited - summary(d)["cycle_time_s"] > 50 * period  # not the plan as written


def test_trajectory_files_speak_mm(tmp_path, small_gcode):
    d = plan_dir(tmp_path, [small_gcode], "csv", "--sample-rate", "2000", "--csv")
    with open(d / "moves.csv") as fh:
        first = next(csv.DictReader(fh))
    m = default_machine()
    with np.load(d / "trajectory.npz") as z:
        names = set(z.files)
        for k in (1, 2, 3):
            assert {f"q{k}_mm", f"qd{k}_mm_s", f"qdd{k}_mm_s2", f"qddd{k}_mm_s3"} <= names
        q = np.column_stack([z[f"q{k}_mm"] for k in (1, 2, 3)])
        qd1, t = z["qd1_mm_s"], z["t_s"]
    # the machine's X = d + q1, Y = q2, Z = q3: at t = 0 the first move's start
    start = [float(first[c]) for c in ("x0_mm", "y0_mm", "z0_mm")]
    np.testing.assert_allclose(q[0], [start[0] - m.dh_d_mm, start[1], start[2]], atol=1e-9)
    # q' is the rate of q in the same unit: the trapezoid rule over one sample
    step = np.diff(q[:, 0])
    trap = (qd1[1:] + qd1[:-1]) / 2 * np.diff(t)
    assert np.median(np.abs(step - trap)) < 1e-6 and np.abs(step).max() > 1e-3
    head = (d / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert head[:5] == ["t_s", "q1_mm", "qd1_mm_s", "qdd1_mm_s2", "qddd1_mm_s3"]
