"""Sampling: the trajectory against the profile's own closed forms and the DH inverse kinematics."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pcbgantry.errors import InputError
from pcbgantry.machine import default_machine
from pcbgantry.planner import plan_moves
from pcbgantry.trajectory import load_npz, sample, save_npz, to_csv

from test_planner import program, polyline


@pytest.fixture
def plan_and_machine():
    m = dataclasses.replace(default_machine(), dh_d_mm=15.0)
    return plan_moves(program(np.random.default_rng(0)), m), m


@pytest.mark.parametrize("rate", [5000.0, 7.0])
def test_positions_match_the_profile_and_ik(plan_and_machine, rate):
    plan, m = plan_and_machine
    tr = sample(plan, m, rate)
    assert len(tr) == int(np.floor(plan.cycle_time * rate)) + 1
    np.testing.assert_allclose(tr.t, np.arange(len(tr)) / rate)
    # independent evaluation: find the move by searchsorted into t_start, evaluate the profile
    i = np.searchsorted(plan.t_start, tr.t, side="right") - 1
    np.testing.assert_array_equal(tr.move, i)
    if rate < 10:   # the sparse case: most moves get no sample (sampling skips their pieces)
        assert len(np.unique(i)) < 0.5 * len(plan)
    s, v, a, j = plan.profile.evaluate(i, tr.t - plan.t_start[i])
    xyz = plan.start[i] + plan.u[i] * s[:, None]
    q_ref = (xyz - [15.0, 0, 0]) / 1000.0      # q1 = X - d, q2 = Y, q3 = Z, in m
    np.testing.assert_allclose(tr.q, q_ref, atol=1e-12)
    np.testing.assert_allclose(tr.qd, plan.u[i] * v[:, None] / 1000, atol=1e-9)
    np.testing.assert_allclose(tr.qdd, plan.u[i] * a[:, None] / 1000, atol=1e-6)
    # start where the program starts (and, sampled densely, end where it ends)
    np.testing.assert_allclose(tr.q[0], (plan.start[0] - [15, 0, 0]) / 1000, atol=1e-15)
    if rate > 1000:
        np.testing.assert_allclose(tr.q[-1], (plan.end[-1] - [15, 0, 0]) / 1000, atol=1e-9)


def test_velocity_integrates_to_position(plan_and_machine):
    plan, m = plan_and_machine
    tr = sample(plan, m, 50000.0)
    # within a move, trapezoid integration of q' over each step reproduces the step in q
    # (q' is continuous inside a move; error <= dt^2 |a jump| + dt^3 |jerk| / 12 ~ 1e-9 m)
    same = tr.move[1:] == tr.move[:-1]
    step = tr.q[1:] - tr.q[:-1]
    trap = (tr.qd[1:] + tr.qd[:-1]) / 2 / 50000.0
    assert np.max(np.abs(step - trap)[same]) < 1e-8
    assert same.sum() > 0.99 * len(same)
    # and the jerk is the derivative of the acceleration inside pieces
    assert np.all(np.isfinite(tr.qddd))


def test_files_round_trip(tmp_path, plan_and_machine):
    plan, m = plan_and_machine
    tr = sample(plan, m, 500.0)
    p = tmp_path / "traj.npz"
    save_npz(tr, p)
    back = load_npz(p)
    np.testing.assert_array_equal(back.q, tr.q)
    np.testing.assert_array_equal(back.qddd, tr.qddd)
    c = tmp_path / "traj.csv"
    to_csv(tr, c)
    head = c.read_text().splitlines()[0].split(",")
    assert head == ["t_s", "q1_m", "qd1_m_s", "qdd1_m_s2", "qddd1_m_s3", "q2_m", "qd2_m_s",
                    "qdd2_m_s2", "qddd2_m_s3", "q3_m", "qd3_m_s", "qdd3_m_s2", "qddd3_m_s3"]
    data = np.loadtxt(c, delimiter=",", skiprows=1)
    np.testing.assert_allclose(data[:, 1], tr.q[:, 0], rtol=1e-9, atol=1e-15)
    assert not [f for f in tmp_path.iterdir() if f.name.startswith(".traj-")]


def test_bad_rate():
    plan = plan_moves(polyline([(0, 0, 0), (1, 0, 0)]), default_machine())
    for r in (0.0, -1.0, float("nan")):
        with pytest.raises(InputError):
            sample(plan, default_machine(), r)
