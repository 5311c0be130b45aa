"""An axis's linear plant for direct dynamics: the graph's model made explicit, the carriage
position appended, its exact hold discretisation (augmented-matrix exponential, once per step
size) and the open-loop simulation of a sampled input."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from ..bondgraph.equations import LinearModel
from ..machine import Machine
from .model import AxisDynamics, axis_dynamics


def discretize(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact hold discretisation of x' = A x + B u by one augmented matrix exponential.

    Returns (Phi, Gamma1, Gamma2) with Phi = e^{A h}, Gamma1 = int_0^h e^{A s} ds B and
    Gamma2 = int_0^h e^{A s} (h - s) ds B. Zero-order hold: x+ = Phi x + Gamma1 u_k.
    First-order hold: x+ = Phi x + Gamma1 u_k + Gamma2 (u_{k+1} - u_k) / h.
    """
    n, m = B.shape
    Mx = np.zeros((n + 2 * m, n + 2 * m))
    Mx[:n, :n] = A * dt
    Mx[:n, n:n + m] = B * dt
    Mx[n:n + m, n + m:] = np.eye(m) * dt
    P = expm(Mx)
    return P[:n, :n], P[:n, n:n + m], P[:n, n + m:]


@dataclass
class PlantModel:
    """An axis's linear model with the carriage position appended as the last state:
    s = (graph states..., q); s' = Ac s + Bc u; outputs y = Cy s + Dy u (rows: velocity, torque,
    current, omega)."""

    ad: AxisDynamics
    Ac: np.ndarray
    Bc: np.ndarray
    Cy: dict[str, np.ndarray]
    Dy: dict[str, np.ndarray]


@functools.lru_cache(maxsize=64)
def _discrete_plant(machine: Machine, i: int, motor: str, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """discretize() of plant_model(machine, i, motor) at step h, cached (do not modify)."""
    pm = plant_model(machine, i, motor)
    return discretize(pm.Ac, pm.Bc, h)


def plant_model(machine: Machine, i: int, motor: str | bool) -> PlantModel:
    ad = axis_dynamics(machine, i, motor)
    m = ad.model
    Ae, Be = _explicit_ignoring_input_rates(m)
    nx, nu = Be.shape
    Ac = np.zeros((nx + 1, nx + 1))
    Bc = np.zeros((nx + 1, nu))
    Ac[:nx, :nx], Bc[:nx] = Ae, Be
    Cy, Dy = {}, {}

    def out(bond, var):
        zx, zu, zdx, _ = m.row(bond, var)  # z = Zx x + Zu u + Zdx x' (input rates held: 0)
        return np.append(zx + zdx @ Ae, 0.0), zu + zdx @ Be

    Cy["velocity"], Dy["velocity"] = out(ad.axis.carriage, "f")
    Ac[nx], Bc[nx] = Cy["velocity"], Dy["velocity"]
    Cy["force"], Dy["force"] = out(ad.axis.force, "e")
    if ad.motor != "none":
        for key, (bond, var) in {"torque": (ad.axis.torque, "e"), "omega": (ad.axis.torque, "f"),
                                 "current": (ad.axis.current, "f"), "voltage": (ad.axis.voltage, "e")}.items():
            Cy[key], Dy[key] = out(bond, var)
    return PlantModel(ad, Ac, Bc, Cy, Dy)


def _explicit_ignoring_input_rates(m: LinearModel) -> tuple[np.ndarray, np.ndarray]:
    """x' = E^-1 (A x + B u): with inputs held over a step their rates (B1 u') vanish inside it.
    (Only the current-driven stepper has B1 != 0, through its L, which carries no state.)"""
    return np.linalg.solve(m.E, m.A), np.linalg.solve(m.E, m.B)


def _input_vector(pm: PlantModel, drive, qd) -> np.ndarray:
    """The input vector (drive, known...) in the model's source order; Coulomb from sign(q')."""
    ad = pm.ad
    names = [s.name for s in ad.model.inputs]
    u = np.zeros(len(names))
    for j, nme in enumerate(names):
        if nme == ad.axis.drive:
            u[j] = drive
        elif nme == ad.axis.gravity:
            u[j] = ad.known_values[nme]
        elif nme == ad.axis.coulomb:
            u[j] = ad.known_values[nme] * np.sign(qd)
    return u


def simulate_open_loop(machine: Machine, i: int, t, drive, motor: str | bool = False, q0: float = 0.0,
                       qd0: float = 0.0, qdd0: float = 0.0, hold: str = "foh") -> dict[str, np.ndarray]:
    """Direct dynamics of axis ``i`` driven by a sampled input (force F, or voltage V / current i
    with a motor) on a uniform time grid: exact hold discretisation (``'zoh'`` or ``'foh'``).
    Returns q, qd and the other outputs per sample. Coulomb friction is held per step."""
    t = np.asarray(t, dtype=float)
    drive = np.asarray(drive, dtype=float)
    dt = float(t[1] - t[0])
    if not np.allclose(np.diff(t), dt, rtol=1e-9, atol=1e-15):
        raise ValueError("simulate_open_loop needs a uniform time grid")
    pm = plant_model(machine, i, motor)
    Phi, G1, G2 = discretize(pm.Ac, pm.Bc, dt)
    nx = pm.Ac.shape[0] - 1
    s = np.zeros(nx + 1)
    s[:nx] = initial_state(pm.ad, qd0, qdd0)
    s[nx] = q0
    n = len(t)
    S = np.zeros((n, nx + 1))
    S[0] = s
    U = np.array([_input_vector(pm, drive[k], 0.0) for k in range(n)])
    cidx = [j for j, s_ in enumerate(pm.ad.model.inputs) if s_.name == pm.ad.axis.coulomb]
    for k in range(n - 1):
        if cidx:
            v = pm.Cy["velocity"] @ s + pm.Dy["velocity"] @ U[k]
            U[k, cidx] = pm.ad.known_values[pm.ad.axis.coulomb] * np.sign(v)
            U[k + 1, cidx] = U[k, cidx]
        if hold == "foh":
            s = Phi @ s + G1 @ U[k] + G2 @ (U[k + 1] - U[k]) / dt
        else:
            s = Phi @ s + G1 @ U[k]
        S[k + 1] = s
    out = {"t": t, "q": S[:, nx]}
    for key in pm.Cy:
        out[key] = S @ pm.Cy[key] + U @ pm.Dy[key]
    out["qd"] = out.pop("velocity")
    return out


def initial_state(ad: AxisDynamics, qd0: float = 0.0, qdd0: float = 0.0) -> np.ndarray:
    """The graph states consistent with a velocity and acceleration (the inverse model's state
    rows on the jet; gravity held by the winding current on Z), Coulomb by sign(qd0)."""
    inv = ad.inverse
    b = np.zeros(len(inv.basis))
    b[1], b[2] = qd0, qdd0
    nj = len(inv.basis) - len(inv.known)
    for k, name in enumerate(inv.known):
        b[nj + k] = ad.known_values[name] * (np.sign(qd0) if name == ad.axis.coulomb else 1.0)
    return inv.X @ b
