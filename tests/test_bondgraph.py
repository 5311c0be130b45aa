"""The bond-graph core against independent results: closed forms of an RC circuit and a
mass-spring-damper, a hand-derived folded inertia, hand Thevenin equivalents, causal conflicts."""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp
from hypothesis import given, settings, strategies as st
from scipy.linalg import expm

from pcbgantry.bondgraph import (C, GY, I, MTF, R, TF, BondGraph, BondGraphError, CausalityConflict,
                                 OneJunction, Se, Sf, ZeroJunction, assign_causality, inverse_model,
                                 numeric_model, symbolic_model)


def step_response(A, B, x0, u, t):
    """x(t) for constant u, by the augmented matrix exponential (independent of the ZOH code)."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    out = []
    for tk in t:
        Phi = expm(M * tk)
        out.append(Phi[:n, :n] @ x0 + Phi[:n, n:] @ u)
    return np.array(out)


def rc_graph(Rv=1e3, Cv=1e-6):
    g = BondGraph("rc")
    se, j, r, c = Se("u"), OneJunction("1"), R("R", Rv), C("C", Cv)
    g.connect(se, j)
    g.connect(j, r)
    g.connect(j, c)
    return g


def test_rc_circuit_closed_form():
    Rv, Cv, U = 2.2e3, 4.7e-6, 5.0
    g = rc_graph(Rv, Cv)
    rep = assign_causality(g)
    assert rep.states == ["C"] and not rep.derivative and not rep.algebraic_loops
    m = numeric_model(g)
    tau = Rv * Cv
    t = np.linspace(0, 5 * tau, 11)
    q = step_response(m.A, m.B, np.zeros(1), np.array([U]), t)[:, 0]
    v_c = q / Cv
    np.testing.assert_allclose(v_c, U * (1 - np.exp(-t / tau)), rtol=1e-12, atol=1e-12)
    # the current, from the bond-variable map z = Zx x + Zu u, is (U - v_c) / R
    zx, zu, _, _ = m.row(g.bonds[1], "f")
    np.testing.assert_allclose(q * zx[0] + U * zu[0], (U - v_c) / Rv, rtol=1e-10, atol=1e-15)


def test_rc_symbolic():
    g = BondGraph("rc")
    g.chain(Se("u"), OneJunction("1"))
    g.connect("1", R("R"))
    g.connect("1", C("C"))
    s = symbolic_model(g)
    (eq,) = s.equations()
    qC, u, Rs, Cs = sp.symbols("q_C u R C")
    assert sp.simplify(eq.rhs - (u / Rs - qC / (Rs * Cs))) == 0


def test_mass_spring_damper_closed_form():
    mv, cv, kv, Fv = 0.8, 1.2, 50.0, 3.0
    g = BondGraph("msd")
    j = OneJunction("1")
    g.connect(Se("F"), j)
    g.connect(j, I("m", mv))
    g.connect(j, R("c", cv))
    g.connect(j, C("k", 1 / kv))
    m = numeric_model(g)
    assert [s.name for s in m.states] == ["m", "k"]
    wn = math.sqrt(kv / mv)
    z = cv / (2 * math.sqrt(kv * mv))
    wd = wn * math.sqrt(1 - z * z)
    t = np.linspace(0, 3, 31)
    x = step_response(m.A, m.B, np.zeros(2), np.array([Fv]), t)
    pos = x[:, 1]  # q of the spring = displacement
    closed = Fv / kv * (1 - np.exp(-z * wn * t) * (np.cos(wd * t) + z / math.sqrt(1 - z * z) * np.sin(wd * t)))
    np.testing.assert_allclose(pos, closed, rtol=1e-10, atol=1e-13)
    vel = Fv / kv * wn / math.sqrt(1 - z * z) * np.exp(-z * wn * t) * np.sin(wd * t)
    np.testing.assert_allclose(x[:, 0] / mv, vel, rtol=1e-9, atol=1e-12)  # p/m is the velocity


def motor_graph(with_belt: bool = False):
    g = BondGraph("motor")
    je, jr, jl = OneJunction("1_elec"), OneJunction("1_rot"), OneJunction("1_lin")
    g.connect(Se("V"), je)
    g.connect(je, R("R_w"))
    g.connect(je, I("L"))
    g.connect(je, GY("k_t"))
    g.connect("k_t", jr)
    g.connect(jr, I("J"))
    g.connect(jr, R("b"))
    g.connect(jr, TF("r"))
    if with_belt:
        j0 = ZeroJunction("0_belt")
        g.connect("r", j0)
        g.connect(j0, C("c_belt"))
        g.connect(j0, jl)
    else:
        g.connect("r", jl)
    g.connect(jl, I("m"))
    g.connect(jl, R("v"))
    g.connect(jl, Se("F_g"))
    return g


def test_rigid_motor_chain_is_derivative_causality_and_folds():
    g = motor_graph()
    rep = assign_causality(g)
    assert rep.states == ["L", "J"]
    assert rep.derivative == ["m"]
    s = symbolic_model(g, report=rep)
    J, m, r, L, Rw, kt, b, v = sp.symbols("J m r L R_w k_t b v")
    # Hand derivation. Rotor: J w' = k_t i - b w - r F ; carriage (rigid, v_c = r w):
    # m v_c' = F - v v_c - F_g  =>  F = m r w' + v r w + F_g, so
    # (J + m r^2) w' = k_t i - (b + v r^2) w - r F_g ; with p_J = J w the row reads
    # (J + m r^2)/J p_J' = k_t p_L / L - (b + v r^2) p_J / J - r F_g.
    assert sp.simplify(s.E[1, 1] * J - (J + m * r**2)) == 0
    assert s.E[0, 1] == 0 and s.E[1, 0] == 0 and s.E[0, 0] == 1
    assert sp.simplify(s.A[1, 1] - (-(b + v * r**2) / J)) == 0
    assert sp.simplify(s.A[1, 0] - kt / L) == 0
    assert sp.simplify(s.A[0, 1] + kt / J) == 0  # back emf k_t w
    assert sp.simplify(s.A[0, 0] + Rw / L) == 0
    assert list(s.B) == [1, 0, 0, -r]


def test_belt_compliance_gives_four_causal_states():
    g = motor_graph(with_belt=True)
    rep = assign_causality(g)
    assert sorted(rep.states) == ["J", "L", "c_belt", "m"]
    assert rep.causal
    vals = dict(J=8.2e-6, m=1.5, r=6.366e-3, L=3e-3, R_w=1.4, k_t=0.3, b=1e-5, v=2.0, c_belt=1e-10)
    vals = {sp.Symbol(k): x for k, x in vals.items()}
    m = numeric_model(g, vals, report=rep)
    np.testing.assert_allclose(m.E, np.eye(4))
    # stiff belt: the slow eigenvalues approach the rigid model's
    rigid = numeric_model(motor_graph(), vals)
    Ae, _ = rigid.explicit()
    ev_r = np.sort_complex(np.linalg.eigvals(Ae))
    ev_c = np.linalg.eigvals(m.A)
    slow = ev_c[np.argsort(np.abs(ev_c))][:2]
    np.testing.assert_allclose(np.sort_complex(slow), ev_r, rtol=1e-2)


@settings(max_examples=25, deadline=None)
@given(J=st.floats(1e-6, 1e-3), mm=st.floats(0.05, 5), r=st.floats(1e-3, 2e-2))
def test_fold_numeric_matches_hand(J, mm, r):
    vals = {sp.Symbol(k): x for k, x in dict(J=J, m=mm, r=r, L=3e-3, R_w=1.4, k_t=0.3, b=1e-5, v=2.0).items()}
    m = numeric_model(motor_graph(), vals)
    assert m.E[1, 1] * J == pytest.approx(J + mm * r * r, rel=1e-12)


def test_thevenin_algebraic_loop():
    # Se - 1[R1] - 0[R2] - 1[R3, C]: R1 and R2 meet without storage: an algebraic loop.
    R1, R2, R3, Cv = 100.0, 300.0, 50.0, 1e-3
    g = BondGraph("ladder")
    a, n0, b = OneJunction("1a"), ZeroJunction("0"), OneJunction("1b")
    g.connect(Se("u"), a)
    g.connect(a, R("R1", R1))
    g.connect(a, n0)
    g.connect(n0, R("R2", R2))
    g.connect(n0, b)
    g.connect(b, R("R3", R3))
    g.connect(b, C("C", Cv))
    rep = assign_causality(g)
    assert rep.states == ["C"]
    assert rep.algebraic_loops and "R1" in rep.algebraic_loops[0]
    m = numeric_model(g)
    Rth = R3 + R1 * R2 / (R1 + R2)
    assert m.A[0, 0] == pytest.approx(-1 / (Rth * Cv), rel=1e-12)
    assert m.B[0, 0] == pytest.approx(R2 / (R1 + R2) / Rth, rel=1e-12)


def test_conflict_two_effort_sources_on_a_zero_junction():
    g = BondGraph("bad")
    j = ZeroJunction("0")
    g.connect(Se("Se1"), j)
    g.connect(Se("Se2"), j)
    g.connect(j, R("R"))
    with pytest.raises(CausalityConflict) as e:
        assign_causality(g)
    assert {"Se1", "Se2"} <= set(e.value.elements)
    assert "Se1" in str(e.value) and "Se2" in str(e.value)


def test_conflict_two_flow_sources_on_a_one_junction():
    g = BondGraph("bad")
    j = OneJunction("1")
    g.connect(Sf("Sf1"), j)
    g.connect(Sf("Sf2"), j)
    g.connect(j, I("m", 1.0))
    with pytest.raises(CausalityConflict) as e:
        assign_causality(g)
    assert {"Sf1", "Sf2"} <= set(e.value.elements)


def test_flow_source_puts_inductance_in_derivative_causality():
    # a current-driven winding: Sf(i) - 1[R, I(L)]; L's flow is imposed, so L is derivative and
    # the source's effort (the driver voltage) is R i + L di/dt: B1 carries the input derivative
    g = BondGraph("winding")
    j = OneJunction("1")
    g.connect(Sf("i"), j)
    g.connect(j, R("R", 2.0))
    g.connect(j, I("L", 0.5))
    rep = assign_causality(g)
    assert rep.derivative == ["L"] and rep.states == []
    m = numeric_model(g)
    zx, zu, zdx, zdu = m.row(g.bonds[0], "e")
    assert zu[0] == pytest.approx(2.0) and zdu[0] == pytest.approx(0.5)


def test_structure_errors():
    g = BondGraph("bad")
    tf = TF("n", 2.0)
    g.connect(Se("a"), tf)
    g.connect(Se("b"), tf)
    with pytest.raises(BondGraphError):
        assign_causality(g)
    g2 = BondGraph("dup")
    g2.add(R("x", 1.0))
    with pytest.raises(BondGraphError):
        g2.add(R("x", 2.0))


def test_modulated_transformer_evaluated_at_operating_point():
    theta = sp.Symbol("theta")
    g = BondGraph("lever")
    g.connect(Se("F"), OneJunction("1a"))
    g.connect("1a", MTF("n", sp.cos(theta)))
    g.connect("n", OneJunction("1b"))
    g.connect("1b", I("m", 2.0))
    m = numeric_model(g, {theta: 0.5})
    # F on the input side: e1 = n e2 -> m v' = F / n with v = n w_in ... state p_m: p' = F / cos
    assert m.B[0, 0] == pytest.approx(1 / math.cos(0.5))


def test_inverse_model_of_mass_damper():
    g = BondGraph("md")
    j = OneJunction("1")
    g.connect(Se("F"), j)
    bm = g.connect(j, I("m", 2.0))
    g.connect(j, R("v", 0.5))
    inv = inverse_model(numeric_model(g), (bm, "f"), ["F"])
    np.testing.assert_allclose(inv.input_coefficients("F"), [0, 0.5, 2.0, 0, 0], atol=1e-12)
