"""Real CAM programs planned end to end (issue 3, section 6): both profiles, every limit respected.

The checks are independent of the planner's own bookkeeping: axis limits are checked on the
sampled joint trajectory, and junction caps are recomputed here from the GRBL formula.
"""

import numpy as np
import pytest

from conftest import corpus_file
from pcbgantry.board.gcode import read_gcode
from pcbgantry.machine import default_machine
from pcbgantry.motion.segment import check_travel, compute_placement, fill_unknown, gcode_to_moves, home_mm
from pcbgantry.motion.planner import plan_moves
from pcbgantry.motion.trajectory import sample

PROGRAMS = [
    "kroneum/isolation.nc",
    "arduino-shield/arduino-shield_front.ngc",
    "arduino-shield/arduino-shield_back.ngc",
    "arduino-shield/arduino-shield_drill.ngc",
    "arduino-shield/arduino-shield_outline.ngc",
    "pcb2gcode-D1MiniGSR/expected-front.ngc",
    "pcb2gcode-D1MiniGSR/expected-back.ngc",
    "pcb2gcode-D1MiniGSR/expected-drill.ngc",
    "pcb2gcode-multivibrator/expected-back.ngc",
    "pcb2gcode-multivibrator/expected-milldrill.ngc",
    "pcb2gcode-multivibrator/expected-outline.ngc",
]


def corpus_moves(rel):
    prog = read_gcode(str(corpus_file(rel)))
    m = default_machine()
    b = prog.bounds_mm
    pl = compute_placement((b[0], b[1], b[3], b[4]), m)
    # the program alone, from where the tool is: home
    moves = fill_unknown(gcode_to_moves(prog, m, pl), home_mm(m))
    check_travel(moves, m)
    return prog, m, moves


def grbl_junction_speed2(u_in, u_out, a, delta):
    """v^2 = a delta sin(theta/2) / (1 - sin(theta/2)), theta the angle between -u_in and u_out."""
    cos_theta = -np.sum(u_in * u_out, axis=1)
    s = np.sqrt(np.clip((1 - cos_theta) / 2, 0, 1))
    with np.errstate(divide="ignore"):
        return np.where(s < 1 - 1e-12, a * delta * s / (1 - s), np.inf)


@pytest.mark.parametrize("rel", PROGRAMS)
def test_corpus_program_respects_limits_in_both_profiles(rel):
    prog, m, moves = corpus_moves(rel)
    assert len(moves) > 10
    vmax = np.array([a.v_max_mm_s for a in m.axes])
    amax = np.array([a.a_max_mm_s2 for a in m.axes])
    plans = {}
    for profile in ("rest", "lookahead"):
        plan = plan_moves(moves, m, profile=profile)
        plans[profile] = plan
        # Every move's path speed and acceleration within each axis's limit, projected.
        absu = np.abs(plan.u)
        assert np.all(plan.v_peak[:, None] * absu <= vmax * (1 + 1e-9))
        assert np.all(plan.a[:, None] * absu <= amax * (1 + 1e-9))
        # Junction continuity and caps (recomputed here, not read from the planner).
        assert np.allclose(plan.v_exit[:-1], plan.v_entry[1:], rtol=0, atol=1e-9)
        if profile == "rest":
            assert np.all(plan.v_entry == 0) and np.all(plan.v_exit == 0)
        else:
            v2 = grbl_junction_speed2(plan.u[:-1], plan.u[1:], np.minimum(plan.a[:-1], plan.a[1:]),
                                      m.planner.junction_deviation_mm)
            assert np.all(plan.v_exit[:-1] ** 2 <= v2 * (1 + 1e-9) + 1e-12)
            assert np.all(plan.v_exit[:-1] <= np.minimum(plan.v_limit[:-1], plan.v_limit[1:]) * (1 + 1e-12))
        # The move lengths are the program's chords: total feed length within the chord error.
        assert plan.length.sum() == pytest.approx(moves.length.sum(), rel=1e-12)
    assert plans["lookahead"].cycle_time <= plans["rest"].cycle_time * (1 + 1e-12)


@pytest.mark.parametrize("rel", ["kroneum/isolation.nc", "pcb2gcode-multivibrator/expected-back.ngc"])
def test_sampled_joints_stay_within_axis_limits(rel):
    prog, m, moves = corpus_moves(rel)
    plan = plan_moves(moves, m, profile="lookahead")
    traj = sample(plan, m, 5000.0)
    vmax = np.array([a.v_max_mm_s for a in m.axes]) / 1000
    amax = np.array([a.a_max_mm_s2 for a in m.axes]) / 1000
    assert np.all(np.abs(traj.qd) <= vmax * (1 + 1e-9))
    assert np.all(np.abs(traj.qdd) <= amax * (1 + 1e-9))
    # The sampled path ends where the program ends (joint space, via the DH inverse kinematics),
    # to within what the last sample period can travel.
    end = moves.end[-1] / 1000
    dt = plan.cycle_time - traj.t[-1]
    assert 0 <= dt < 1 / 5000
    assert traj.q[-1] == pytest.approx([end[0] - m.dh_d_mm / 1000, end[1], end[2]], abs=vmax.max() * dt + 1e-12)
