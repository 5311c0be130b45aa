"""Kinematics: a Denavit-Hartenberg chain in the modern (Craig) convention and the gantry of the
paper (section 2, Table 1).

A kinematics is one small object with ``forward(q) -> machine xyz``, ``inverse(xyz) -> q`` and
``jacobian(q)`` (d machine xyz / d q), chosen by name (``KINEMATICS``, ``for_machine``), like
Klipper's one-module-per-kinematics. A new machine geometry is one new ``DHChain`` definition
plus its map from the chain's base frame to machine X, Y, Z.

Modern DH (eq. 1): the transform of link i from frame i-1 is
Rot_x(alpha_{i-1}) Trans_x(a_{i-1}) Rot_z(theta_i) Trans_z(d_i):

    [[c_th,        -s_th,        0,      a],
     [s_th c_al,    c_th c_al,  -s_al,  -s_al d],
     [s_th s_al,    c_th s_al,   c_al,   c_al d],
     [0, 0, 0, 1]]

The gantry, Table 1: (alpha, a, d, theta) = (0, 0, q1, 0), (90 deg, 0, q2, 90 deg),
(90 deg, d, q3, 0), all joints prismatic. Multiplying eqs. 2-4 (eq. 5) gives eq. 6: the tool
point in the base frame is (q3, -q2, d + q1) and the velocity is eq. 7, q3' i - q2' j + q1' k.
The base frame's x axis is vertical (gravity acts along it, eq. 8); machine coordinates with Z up
(right-handed) are X = base z = d + q1, Y = -base y = q2, Z = base x = q3 (design.md section 2).

Units: lengths in whatever unit d is given in (mm for machine coordinates, m in trajectory.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

PRISMATIC = "prismatic"
REVOLUTE = "revolute"


@dataclass(frozen=True)
class Link:
    """One DH link, modern convention: alpha_{i-1} (rad), a_{i-1}, d_i, theta_i (rad).

    For a prismatic joint the joint variable adds to d, for a revolute one to theta."""

    alpha: float
    a: float
    d: float
    theta: float
    joint: str = PRISMATIC


def dh_matrix(alpha, a, d, theta, lib=np):
    """Eq. 1 (modern DH). Works on numbers, numpy arrays (broadcast; returns (..., 4, 4)) or
    sympy expressions (``lib=sympy``; returns a sympy Matrix)."""
    ca, sa, ct, st = lib.cos(alpha), lib.sin(alpha), lib.cos(theta), lib.sin(theta)
    if lib is np:
        ca, sa, ct, st, a, d = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (ca, sa, ct, st, a, d)))
        # exact zeros and ones for right angles (cos(pi/2) is 6e-17 in floating point)
        ca, sa, ct, st = (np.where(np.abs(x) < 1e-15, 0.0, x) for x in (ca, sa, ct, st))
        T = np.zeros(ca.shape + (4, 4))
        T[..., 0, 0], T[..., 0, 1], T[..., 0, 3] = ct, -st, a
        T[..., 1, 0], T[..., 1, 1], T[..., 1, 2], T[..., 1, 3] = st * ca, ct * ca, -sa, -sa * d
        T[..., 2, 0], T[..., 2, 1], T[..., 2, 2], T[..., 2, 3] = st * sa, ct * sa, ca, ca * d
        T[..., 3, 3] = 1.0
        return T
    return lib.Matrix([[ct, -st, 0, a],
                       [st * ca, ct * ca, -sa, -sa * d],
                       [st * sa, ct * sa, ca, ca * d],
                       [0, 0, 0, 1]])


@dataclass(frozen=True)
class DHChain:
    """A serial chain of DH links; joint variables q add to d (prismatic) or theta (revolute)."""

    links: tuple[Link, ...]

    @property
    def n_joints(self) -> int:
        return len(self.links)

    def link_transforms(self, q, lib=np):
        """The link transforms ^{i-1}T_i (eqs. 2-4 for the gantry) at joint values q.

        numpy: q of shape (..., n) gives a list of (..., 4, 4) arrays; sympy: q a sequence of
        symbols gives a list of Matrices."""
        out = []
        for i, ln in enumerate(self.links):
            qi = q[..., i] if lib is np else q[i]
            d = ln.d + qi if ln.joint == PRISMATIC else ln.d
            th = ln.theta + qi if ln.joint == REVOLUTE else ln.theta
            out.append(dh_matrix(ln.alpha, ln.a, d, th, lib=lib))
        return out

    def transform(self, q, lib=np):
        """^0T_n = ^0T_1 ^1T_2 ... (eq. 5)."""
        Ts = self.link_transforms(q if lib is not np else np.asarray(q, dtype=float), lib=lib)
        T = Ts[0]
        for Ti in Ts[1:]:
            T = T @ Ti if lib is np else T * Ti
        return T if lib is np else lib.simplify(T)

    def position(self, q):
        """Tool point in the base frame, (..., 3)."""
        return self.transform(q)[..., :3, 3]

    def jacobian(self, q):
        """Linear-velocity Jacobian d position / d q, (..., 3, n): column i is z_{i} for a
        prismatic joint and z_i x (p - o_i) for a revolute one (frame i's z axis is joint i's)."""
        q = np.asarray(q, dtype=float)
        Ts = self.link_transforms(q)
        T = np.broadcast_to(np.eye(4), q.shape[:-1] + (4, 4))
        frames = []
        for Ti in Ts:
            T = T @ Ti
            frames.append(T)
        p = T[..., :3, 3]
        cols = []
        for ln, F in zip(self.links, frames):
            z = F[..., :3, 2]
            cols.append(z if ln.joint == PRISMATIC else np.cross(z, p - F[..., :3, 3]))
        return np.stack(cols, axis=-1)


def gantry_chain(d, r90=np.pi / 2) -> DHChain:
    """Table 1: the paper's three-prismatic-joint gantry with offset d (pass ``r90=sympy.pi/2``
    and a symbol d to get the chain symbolically)."""
    return DHChain((
        Link(0.0, 0.0, 0.0, 0.0, PRISMATIC),
        Link(r90, 0.0, 0.0, r90, PRISMATIC),
        Link(r90, d, 0.0, 0.0, PRISMATIC),
    ))


#: Base frame (x vertical, eq. 8) to machine X, Y, Z (Z up): X = base z, Y = -base y, Z = base x.
BASE_TO_MACHINE = np.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])


@dataclass(frozen=True)
class GantryKinematics:
    """The paper's gantry: joint 1 the bridge (X), 2 the carriage (Y), 3 the head (Z up).

    forward: machine X = d + q1, Y = q2, Z = q3 (eq. 6 through BASE_TO_MACHINE); inverse in closed
    form q1 = X - d, q2 = Y, q3 = Z; the machine Jacobian is the identity (eq. 7)."""

    d: float = 0.0
    chain: DHChain = field(init=False)
    name: str = "gantry"
    joint_names: tuple[str, str, str] = ("q1", "q2", "q3")
    axis_of_joint: tuple[str, str, str] = ("X", "Y", "Z")

    def __post_init__(self):
        object.__setattr__(self, "chain", gantry_chain(self.d))

    def base_position(self, q):
        """Tool point in the base frame through the DH chain (eq. 6): (q3, -q2, d + q1)."""
        return self.chain.position(q)

    def forward(self, q):
        """Machine X, Y, Z (..., 3) of joint values q (..., 3), through the DH chain."""
        return self.base_position(q) @ BASE_TO_MACHINE.T

    def inverse(self, xyz):
        """Joint values of machine positions (closed form): q1 = X - d, q2 = Y, q3 = Z."""
        xyz = np.asarray(xyz, dtype=float)
        q = xyz.copy()
        q[..., 0] -= self.d
        return q

    def jacobian(self, q=None):
        """d machine xyz / d q: BASE_TO_MACHINE times the chain's Jacobian (the identity)."""
        if q is None:
            q = np.zeros(3)
        return BASE_TO_MACHINE @ self.chain.jacobian(q)

    def joint_rates(self, xyz_rates, q=None):
        """q', q'', q''' from machine-space rates: J^-1 times them (J constant for a gantry)."""
        Jinv = np.linalg.inv(self.jacobian(q))
        # einsum, not @: no BLAS threads for many small rows
        return np.einsum("ij,...j->...i", Jinv, np.asarray(xyz_rates, dtype=float))


KINEMATICS = {"gantry": GantryKinematics}


def for_machine(machine, unit: str = "mm"):
    """The machine's kinematics (the gantry; d from ``machine.dh_d_mm``) in mm or m."""
    d = float(machine.dh_d_mm)
    if unit == "m":
        d /= 1000.0
    elif unit != "mm":
        raise ValueError(unit)
    kind = getattr(machine, "kinematics", "gantry")
    return KINEMATICS[kind](d)
