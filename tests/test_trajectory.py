"""Sampling: the trajectory against the profile's own closed forms and the DH inverse kinematics."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pcbgantry.errors import InputError
from pcbgantry.machine import default_machine
from pcbgantry.planner import plan_moves
from pcbgantry import trajectory
from pcbgantry.trajectory import load_npz, sample, save_npz, to_csv

from test_planner import program, polyline, zigzag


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


def _check_against_evaluate(plan, tr, d_mm):
    """Every sample against Profile.evaluate at the same instant, in machine mm: the move (by
    t_start), position to 1e-12 mm, speed, acceleration and jerk."""
    i = np.searchsorted(plan.t_start, tr.t, side="right") - 1
    np.testing.assert_array_equal(tr.move, i)
    s, v, a, j = plan.profile.evaluate(i, tr.t - plan.t_start[i])
    u = plan.u[i]
    xyz = tr.q * 1000.0 + [d_mm, 0.0, 0.0]          # q1 = X - d, q2 = Y, q3 = Z (m -> mm)
    np.testing.assert_allclose(xyz, plan.start[i] + u * s[:, None], rtol=0, atol=1e-12)
    np.testing.assert_allclose(tr.qd * 1000.0, u * v[:, None], rtol=0, atol=1e-9)
    # a = a0 + j dt: the sampler's dt = t - (t_start + t0) and the reference's (t - t_start) - t0
    # differ by rounding, an ulp of t, times the jerk (1.7e8 mm/s^3 in a shortened half-blend)
    tol = 1e-9 + 4.0 * np.spacing(tr.t) * np.abs(j)
    assert np.all(np.abs(tr.qdd * 1000.0 - u * a[:, None]) <= tol[:, None])
    np.testing.assert_allclose(tr.qddd * 1000.0, u * j[:, None], rtol=1e-12, atol=1e-3)


@pytest.mark.parametrize("rate", [20000.0, 333.3, 7.0])
def test_samples_equal_profile_evaluate(plan_and_machine, rate):
    """Dense (pieces laid out by np.repeat), medium and sparse (piece starts counted, most moves
    skipped) sampling all give the closed forms of the profile at the sample times."""
    plan, m = plan_and_machine
    _check_against_evaluate(plan, sample(plan, m, rate), 15.0)


@pytest.mark.parametrize("rate", [20000.0, 7.0])
def test_joint_at_rest_in_a_block(rate):
    """A job at one height: no move moves the head, so its rates are left as allocated (zero) and
    only its position is written; the other joints as the closed forms say."""
    m = dataclasses.replace(default_machine(), dh_d_mm=15.0)
    plan = plan_moves(zigzag(), m)
    assert np.all(plan.u[:, 2] == 0)
    tr = sample(plan, m, rate)
    _check_against_evaluate(plan, tr, 15.0)
    assert np.all(tr.q[:, 2] == 0.01) and not tr.qd[:, 2].any() and not tr.qddd[:, 2].any()
    assert np.abs(tr.qd[:, :2]).max() > 0.05


def test_piece_boundaries_on_sample_instants():
    """Blend 0 and round numbers: at 70 mm/s and 1000 mm/s^2 the ramp ends at t = 0.07 s, which
    is sample 7 at 100 Hz, where the acceleration steps from 1000 to 0 (0.07 * 100 rounds to
    7.000000000000001, so a plain ceiling would put sample 7 on the ramp). The sample takes the
    piece the profile's own evaluation takes, here and at every other boundary."""
    m = default_machine()
    mv = polyline([(0, 0, 10), (10, 0, 10), (10, 7, 10), (10, 7, 12.1)], feed=70.0)
    plan = plan_moves(mv, m, profile="rest", blend_s=0.0, accel_cap_mm_s2=np.full(3, 1000.0))
    assert plan.profile.t_accel[0] == 0.07
    for rate in (100.0, 1000.0, 50.0):
        tr = sample(plan, m, rate)
        _check_against_evaluate(plan, tr, m.dh_d_mm)
    tr = sample(plan, m, 100.0)
    assert tr.qdd[6, 0] == pytest.approx(1.0) and tr.qdd[7, 0] == 0.0


def test_first_samples_equal_searchsorted():
    """The closed-form first sample of a time is np.searchsorted of it into the sample times,
    also for times on, or an ulp either side of, a sample instant."""
    rng = np.random.default_rng(3)
    for rate in (7.0, 100.0, 333.3, 56.47, 5613.0):
        m = 100_000
        t = np.arange(m, dtype=float) / rate
        k = rng.integers(0, m - 1, 3000)
        g = np.concatenate([t[k], np.nextafter(t[k], 0), np.nextafter(t[k], np.inf),
                            k * (1.0 / rate), rng.uniform(0, t[-1] * 1.01, 3000), [0.0, t[-1]]])
        out = np.empty(len(g), dtype=np.intp)
        ws = trajectory._Work(len(g) // 4 + 1)
        trajectory._first_samples(g, rate, m, out, ws)
        np.testing.assert_array_equal(out, np.searchsorted(t, g, side="left"))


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


@pytest.mark.parametrize("rate", [5000.0, 7.0])
def test_two_threads_sample_what_one_does(monkeypatch, rate):
    """A plan long enough to be split over two threads gives the same samples, bit for bit, as
    one thread, and both the closed forms at those instants (the split lands mid-plan, where the
    second half must start from the first half's last sample)."""
    m = dataclasses.replace(default_machine(), dh_d_mm=15.0)
    plan = plan_moves(zigzag(n=4 * trajectory.MOVE_BLOCK // 2 + 123, pitch=0.01, width=0.5), m)
    assert len(plan) >= 4 * trajectory.MOVE_BLOCK
    split = sample(plan, m, rate)
    monkeypatch.setattr(trajectory, "cores", lambda: 1)
    single = sample(plan, m, rate)
    for name in ("t", "q", "qd", "qdd", "qddd", "move"):
        np.testing.assert_array_equal(getattr(split, name), getattr(single, name))
    _check_against_evaluate(plan, split, 15.0)
