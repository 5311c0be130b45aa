"""The DH chain against the paper's eqs. 1-7, symbolically (sympy) and numerically."""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from pcbgantry.motion import kinematics as K
from pcbgantry.machine import default_machine

q1, q2, q3, d = sp.symbols("q1 q2 q3 d", real=True)
Q = (q1, q2, q3)


def test_eq1_is_the_modern_dh_matrix():
    al, a, dd, th = sp.symbols("alpha a d theta", real=True)
    T = K.dh_matrix(al, a, dd, th, lib=sp)
    # Craig: Rot_x(alpha) Trans_x(a) Rot_z(theta) Trans_z(d)
    rx = sp.Matrix([[1, 0, 0, 0], [0, sp.cos(al), -sp.sin(al), 0], [0, sp.sin(al), sp.cos(al), 0], [0, 0, 0, 1]])
    tx = sp.Matrix([[1, 0, 0, a], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    rz = sp.Matrix([[sp.cos(th), -sp.sin(th), 0, 0], [sp.sin(th), sp.cos(th), 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    tz = sp.Matrix([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, dd], [0, 0, 0, 1]])
    assert sp.simplify(T - rx * tx * rz * tz) == sp.zeros(4, 4)


def test_eqs_2_to_6_symbolically():
    chain = K.gantry_chain(d, sp.pi / 2)
    T1, T2, T3 = chain.link_transforms(Q, lib=sp)
    eq2 = sp.Matrix([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, q1], [0, 0, 0, 1]])
    eq3 = sp.Matrix([[0, -1, 0, 0], [0, 0, -1, -q2], [1, 0, 0, 0], [0, 0, 0, 1]])
    eq4 = sp.Matrix([[1, 0, 0, d], [0, 0, -1, -q3], [0, 1, 0, 0], [0, 0, 0, 1]])
    eq6 = sp.Matrix([[0, 0, 1, q3], [0, -1, 0, -q2], [1, 0, 0, d + q1], [0, 0, 0, 1]])
    assert sp.simplify(T1 - eq2) == sp.zeros(4, 4)
    assert sp.simplify(T2 - eq3) == sp.zeros(4, 4)
    assert sp.simplify(T3 - eq4) == sp.zeros(4, 4)
    assert sp.simplify(chain.transform(Q, lib=sp) - eq6) == sp.zeros(4, 4)   # eq. 5 product = eq. 6
    assert sp.simplify(T1 * T2 * T3 - eq6) == sp.zeros(4, 4)


def test_eq7_velocity_is_the_jacobian():
    t = sp.Symbol("t")
    qs = [sp.Function(f"q{i}")(t) for i in (1, 2, 3)]
    chain = K.gantry_chain(d, sp.pi / 2)
    p = chain.transform(qs, lib=sp)[:3, 3]
    v = sp.simplify(p.diff(t))
    eq7 = sp.Matrix([qs[2].diff(t), -qs[1].diff(t), qs[0].diff(t)])   # q3' i - q2' j + q1' k
    assert sp.simplify(v - eq7) == sp.zeros(3, 1)
    # numeric Jacobian of the chain = d p / d q of eq. 7
    rng = np.random.default_rng(0)
    qn = rng.normal(size=(50, 3))
    J = K.gantry_chain(7.0).jacobian(qn)
    ref = np.array([[0, 0, 1], [0, -1, 0], [1, 0, 0]], float)
    np.testing.assert_allclose(J, np.broadcast_to(ref, J.shape), atol=1e-15)


def test_numeric_chain_equals_eq6_and_machine_mapping():
    rng = np.random.default_rng(1)
    qn = rng.uniform(-100, 300, (1000, 3))
    k = K.GantryKinematics(d=12.5)
    base = k.base_position(qn)
    np.testing.assert_allclose(base, np.c_[qn[:, 2], -qn[:, 1], 12.5 + qn[:, 0]], rtol=0, atol=1e-12)
    xyz = k.forward(qn)
    np.testing.assert_allclose(xyz, np.c_[12.5 + qn[:, 0], qn[:, 1], qn[:, 2]], atol=1e-12)  # X=d+q1, Y=q2, Z=q3
    np.testing.assert_allclose(k.inverse(xyz), qn, atol=1e-12)
    np.testing.assert_allclose(k.jacobian(), np.eye(3), atol=1e-15)
    np.testing.assert_allclose(k.joint_rates(xyz), xyz, atol=1e-12)
    assert np.isclose(np.linalg.det(K.BASE_TO_MACHINE), 1.0)   # right-handed


def test_revolute_jacobian_by_finite_differences():
    # a general chain: a planar 2R arm + prismatic, to exercise the general code
    chain = K.DHChain((K.Link(0, 0, 0, 0, K.REVOLUTE), K.Link(0, 1.0, 0, 0, K.REVOLUTE),
                       K.Link(0, 0.7, 0, 0, K.PRISMATIC)))
    rng = np.random.default_rng(2)
    q = rng.normal(size=(20, 3))
    J = chain.jacobian(q)
    eps = 1e-6
    for i in range(3):
        dq = np.zeros(3)
        dq[i] = eps
        fd = (chain.position(q + dq) - chain.position(q - dq)) / (2 * eps)
        np.testing.assert_allclose(J[..., i], fd, atol=1e-8)


def test_for_machine():
    m = default_machine()
    k = K.for_machine(m)
    assert isinstance(k, K.GantryKinematics) and k.d == m.dh_d_mm
    assert K.for_machine(m, unit="m").d == m.dh_d_mm / 1000
    with pytest.raises(ValueError):
        K.for_machine(m, unit="inch")
