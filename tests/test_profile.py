"""The profile against independent references: the paper's equations (sympy), exact quadrature
of the velocity, continuity, and Ruckig's time-optimal durations."""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from pcbgantry.motion import profile as P


def close(x, ref, rtol=0.0, atol=0.0):
    """|x - ref| <= atol + rtol |ref| elementwise (atol may be an array)."""
    x, ref = np.broadcast_arrays(np.asarray(x, float), np.asarray(ref, float))
    err = np.abs(x - ref) - (atol + rtol * np.abs(ref))
    assert np.all(err <= 0), f"worst excess {err.max():.3g} at {np.unravel_index(err.argmax(), err.shape)}"


def random_moves(rng, n, entry_exit=True, blend=0.0):
    L = 10.0 ** rng.uniform(-4, 2.5, n)              # 0.1 um .. 300 mm
    vmax = rng.uniform(1.0, 300.0, n)
    a = 10.0 ** rng.uniform(1.5, 4.5, n)
    if entry_exit:
        v0 = rng.uniform(0, 1, n) * vmax
        lo = np.sqrt(np.maximum(v0 ** 2 - 2 * a * L, 0))
        hi = np.minimum(vmax, np.sqrt(v0 ** 2 + 2 * a * L))
        v1 = lo + rng.uniform(0, 1, n) * (hi - lo)
        # some moves exactly at the limit of their speed change, some with equal speeds
        k = rng.uniform(0, 1, n)
        v1 = np.where(k < 0.1, lo, np.where(k < 0.2, hi, np.where(k < 0.3, np.minimum(v0, hi), v1)))
        # moves exactly at the limit of their speed change: make the length the ramp's, in the
        # same arithmetic the profile uses, so the input is feasible to the last bit
        vmx, vmn = np.maximum(v0, v1), np.minimum(v0, v1)
        L = np.maximum(L, (vmx - vmn) * (vmn + vmx) / (2 * a))
    else:
        v0 = np.zeros(n)
        v1 = np.zeros(n)
    h = np.broadcast_to(np.asarray(blend, float), (n,)).copy()
    return L, v0, v1, vmax, a, h


def integral_of_velocity(p):
    """Exact integral of v over each move: Simpson's rule on each phase (v is a polynomial of
    degree <= 2 on a phase, so Simpson is exact)."""
    n = len(p)
    starts = p.phase_starts()
    d = p.phase_durations()
    idx = np.repeat(np.arange(n), P.N_PHASES)
    t0 = starts.ravel()
    dt = d.ravel()
    pieces = p.pieces()
    # evaluate just inside each phase from its own polynomial
    k = np.arange(n * P.N_PHASES)
    tt0, s0, v0, a0, j = pieces

    def v_at(x):
        return v0 + x * (a0 + x * j / 2.0)

    simpson = dt / 6.0 * (v_at(0.0) + 4.0 * v_at(dt / 2.0) + v_at(dt))
    del idx, t0, k, tt0, s0
    return simpson.reshape(n, P.N_PHASES).sum(axis=1)


# -- the paper's equations --------------------------------------------------------------------


def test_eq40_equals_eq37_symbolically():
    t, a, ta, tb = sp.symbols("t a t_a t_b", positive=True)
    tm = (ta + tb) / 2                                   # t_m is the midpoint (Fig. 5)
    vm = a * tm                                          # eq. 38
    vb = a * ta                                          # eq. 39
    vmp = (vm + vb) / 2                                  # eq. 39
    v37 = (-(t - tm) * (t - ta - tb + tm) * vb + vmp * (t - tb) * (t - ta)) / ((tb - tm) * (ta - tm))
    v40 = -a * (((-t - tb + 2 * tm) * ta + t * (t - tb)) / (2 * tb - 2 * tm))
    assert sp.simplify(v37 - v40) == 0
    # tangent to both lines: slope +a at t_a, -a at t_b; v = v_b at both ends
    assert sp.simplify(sp.diff(v37, t).subs(t, ta) - a) == 0
    assert sp.simplify(sp.diff(v37, t).subs(t, tb) + a) == 0
    assert sp.simplify(v37.subs(t, ta) - vb) == 0 and sp.simplify(v37.subs(t, tb) - vb) == 0
    # eq. 41 as printed (v_b + a (t - t_b)) is not eq. 42; the corrected v_b - a (t - t_b) is
    v42 = -(-ta + t - tb) * a
    assert sp.simplify((vb + a * (t - tb)) - v42) != 0
    assert sp.simplify((vb - a * (t - tb)) - v42) == 0
    # area: D = a t_m^2 - a h^2 / 3 with h = t_m - t_a
    D = sp.integrate(a * t, (t, 0, ta)) + sp.integrate(v37, (t, ta, tb)) + sp.integrate(v42, (t, tb, ta + tb))
    h = tm - ta
    assert sp.simplify(D - (a * tm ** 2 - a * h ** 2 / 3)) == 0
    # the blend's peak v_mp = a (t_m - h / 2)
    assert sp.simplify(v37.subs(t, tm) - a * (tm - h / 2)) == 0


def test_eq40_equals_eq37_numerically():
    ta, tm, tb, tf = P.paper_times(3.0, 3000.0, 0.005)
    t = np.linspace(0, tf, 1001)
    np.testing.assert_allclose(P.paper_velocity(t, 3000.0, ta, tb, "40"),
                               P.paper_velocity(t, 3000.0, ta, tb, "37"), rtol=0, atol=1e-12)


def test_rest_to_rest_is_the_papers_profile():
    rng = np.random.default_rng(1)
    n = 2000
    L = 10.0 ** rng.uniform(-1, 1.5, n)
    a = rng.uniform(100, 5000, n)
    tm0 = np.sqrt(L / a)
    h = rng.uniform(0.0, 0.9, n) * tm0                   # blends that fit (beta < 1)
    p = P.rest_to_rest(L, np.inf, a, h)
    ta, tm, tb, tf = P.paper_times(L, a, h)
    np.testing.assert_allclose(p.duration, tf, rtol=1e-13)
    np.testing.assert_allclose(p.duration, 2 * np.sqrt(L / a + (2 * h) ** 2 / 12), rtol=1e-13)  # design.md
    starts = p.phase_starts()
    np.testing.assert_allclose(starts[:, 1], ta, rtol=1e-12, atol=1e-15)   # t_a
    np.testing.assert_allclose(starts[:, 4], tb, rtol=1e-12)               # t_b
    np.testing.assert_allclose(p.v_peak, a * (tm - h / 2), rtol=1e-12)     # v_mp (eq. 39)
    u = rng.uniform(0, 1, (n, 16))
    t = u * tf[:, None]
    idx = np.repeat(np.arange(n)[:, None], 16, axis=1)
    _, v, _, _ = p.evaluate(idx, t)
    ref = np.stack([P.paper_velocity(t[i], a[i], ta[i], tb[i], "40") for i in range(0, n, 50)])
    scale = (a * tf)[::50, None]
    assert np.max(np.abs(v[::50] - ref) / scale) < 1e-12


def test_blend_jerk_and_acceleration():
    p = P.rest_to_rest([5.0], np.inf, 3000.0, 0.004)
    t0, s0, v0, a0, j = p.pieces()
    assert j[1] == pytest.approx(-3000.0 / 0.004) and j[3] == pytest.approx(-3000.0 / 0.004)
    assert np.all(j[[0, 2, 4]] == 0)
    np.testing.assert_array_equal(a0, [3000.0, 3000.0, 0.0, 0.0, -3000.0])
    np.testing.assert_allclose(P.blend_from_jerk(3000.0, 3000.0 / 0.004), 0.004)
    assert P.blend_from_jerk(3000.0, np.inf) == 0.0


# -- precision and continuity -----------------------------------------------------------------


@pytest.mark.parametrize("entry_exit", [False, True])
@pytest.mark.parametrize("blend", [0.0, 0.002, 0.05])
def test_integral_of_velocity_is_the_length(entry_exit, blend):
    rng = np.random.default_rng(7 + int(entry_exit) + int(blend * 1e4))
    L, v0, v1, vmax, a, h = random_moves(rng, 20000, entry_exit, blend)
    p = P.solve(L, v0, v1, vmax, a, h)
    np.testing.assert_allclose(integral_of_velocity(p), L, rtol=1e-12, atol=0)
    s_end, v_end, _, _ = p.evaluate(np.arange(len(L)), p.duration)
    np.testing.assert_allclose(s_end, L, rtol=1e-12)
    close(v_end, v1, rtol=1e-12, atol=1e-12 * (vmax + a * p.duration))
    # limits hold
    assert np.all(p.v_peak <= vmax * (1 + 1e-15))
    assert np.all(p.v_peak >= np.maximum(v0, v1))
    assert np.all(p.blend_up <= h) and np.all(p.blend_down <= h)
    for arr in (p.t_accel, p.t_cruise, p.t_decel, p.blend_up, p.blend_down):
        assert np.all(arr >= 0)


@pytest.mark.parametrize("blend", [0.0, 0.003])
def test_velocity_continuous_and_acceleration_continuous_in_the_blend(blend):
    rng = np.random.default_rng(3)
    L, v0, v1, vmax, a, h = random_moves(rng, 5000, True, blend)
    p = P.solve(L, v0, v1, vmax, a, h)
    t0, s0, vv, a0, j = p.pieces()
    d = p.phase_durations().ravel()
    v_end = vv + d * (a0 + d * j / 2)
    a_end = a0 + d * j
    s_end = s0 + d * (vv + d * (a0 / 2 + d * j / 6))
    n = len(p)
    v_end, a_end, s_end = (x.reshape(n, 5) for x in (v_end, a_end, s_end))
    vs, as_, ss = vv.reshape(n, 5), a0.reshape(n, 5), s0.reshape(n, 5)
    scale = vmax[:, None]
    # v is C0 at every phase boundary, including t_a (end of phase 0) and t_b (start of phase 4)
    close(v_end[:, :-1], vs[:, 1:], atol=1e-12 * scale)
    np.testing.assert_allclose(s_end[:, :-1], ss[:, 1:], rtol=1e-12, atol=1e-15)
    # a is continuous where the blend meets the lines: accelerate -> up half, down half -> decelerate
    has_up = p.blend_up > 0
    has_dn = p.blend_down > 0
    close(a_end[has_up, 1], 0.0, atol=1e-9 * a[has_up])            # vertex
    np.testing.assert_allclose(as_[has_up, 1], a_end[has_up, 0], rtol=1e-15)           # t_a
    np.testing.assert_allclose(a_end[has_dn, 3], as_[has_dn, 4], rtol=1e-9)            # t_b
    # velocity from evaluate() just before and after the paper's t_a and t_b
    starts = p.phase_starts()
    for col in (1, 4):
        tb = starts[:, col]
        ok = (tb > 1e-9) & (tb < p.duration - 1e-9)
        i = np.flatnonzero(ok)
        _, vm, _, _ = p.evaluate(i, tb[i] * (1 - 1e-12))
        _, vp, _, _ = p.evaluate(i, tb[i])
        close(vm, vp, atol=1e-9 * vmax[i] + 2e-12 * a[i] * tb[i])


def test_blend_longer_than_the_move_is_clamped():
    # the whole move becomes the blend (the paper's beta = h / t_m = 1)
    p = P.rest_to_rest([0.01], np.inf, 1000.0, 1.0)
    assert p.t_accel[0] == 0 and p.t_decel[0] == 0
    assert p.blend_up[0] == pytest.approx(np.sqrt(1.5 * 0.01 / 1000.0))
    assert integral_of_velocity(p)[0] == pytest.approx(0.01, rel=1e-13)


def test_cruise_and_hold():
    p = P.solve([100.0, 0.0], [0, 0], [0, 0], [100.0, 100.0], [1000.0, 1000.0], [0.01, 0.01],
                hold=[0.0, 0.25])
    # trapezoid 100/100 + 100/1000 plus the two half-blends' extra a h^2 / (24 v) each
    assert p.t_cruise[0] > 0 and p.v_peak[0] == 100.0
    assert p.duration[0] == pytest.approx(1.1 + 1000 * 0.01 ** 2 / (12 * 100), rel=1e-12)
    assert p.duration[1] == 0.25 and p.v_peak[1] == 0


def test_infeasible_input_raises():
    with pytest.raises(ValueError):
        P.solve([0.001], [100.0], [0.0], [150.0], [3000.0], [0.0])
    with pytest.raises(ValueError):
        P.solve([1.0], [0.0], [0.0], [150.0], [0.0], [0.0])
    with pytest.raises(ValueError):
        P.solve([1.0], [200.0], [0.0], [150.0], [3000.0], [0.0])
    with pytest.raises(ValueError):
        P.solve([-1.0], [0.0], [0.0], [150.0], [3000.0], [0.0])


# -- Ruckig -----------------------------------------------------------------------------------


def ruckig_durations(L, v0, v1, vmax, a):
    import ruckig  # a test dependency (pyproject [test])

    otg = ruckig.Ruckig(1)
    inp = ruckig.InputParameter(1)
    traj = ruckig.Trajectory(1)
    inp.current_acceleration = [0.0]
    inp.target_acceleration = [0.0]
    inp.max_jerk = [float("inf")]      # ruckig 0.19 accepts an infinite jerk: the trapezoid
    inp.current_position = [0.0]
    out = np.empty(len(L))
    for i in range(len(L)):
        inp.current_velocity = [float(v0[i])]
        inp.target_position = [float(L[i])]
        inp.target_velocity = [float(v1[i])]
        inp.max_velocity = [float(vmax[i])]
        inp.max_acceleration = [float(a[i])]
        res = otg.calculate(inp, traj)
        assert res == ruckig.Result.Working, (i, res)
        out[i] = traj.duration
    return out


@pytest.mark.parametrize("entry_exit", [False, True])
def test_durations_equal_ruckig_without_blend(entry_exit):
    rng = np.random.default_rng(11 + entry_exit)
    n = 10000
    L, v0, v1, vmax, a, h = random_moves(rng, n, entry_exit, 0.0)
    L = np.maximum(L, 1e-3)   # Ruckig's own tolerances are absolute; keep moves >= 1 um
    if entry_exit:
        lo = np.sqrt(np.maximum(v0 ** 2 - 2 * a * L, 0))
        hi = np.minimum(vmax, np.sqrt(v0 ** 2 + 2 * a * L))
        v1 = np.clip(v1, lo, hi)
    p = P.solve(L, v0, v1, vmax, a, h)
    # moves exactly at the limit of their speed change are feasible only to the last bit; Ruckig
    # then sometimes takes an overshooting profile, so give it 1e-12 of extra length (which moves
    # its duration by < 1e-12 L / v, far below the 1e-9 s compared)
    ref = ruckig_durations(L * (1 + 1e-12), v0, v1, vmax, a)
    np.testing.assert_allclose(p.duration, ref, rtol=0, atol=1e-9)
