"""The derived model of one axis, read off its bond graph (not typed in).

``axis_dynamics`` runs SCAP, folds the dependent inertias (E x' = A x + B u) and inverts the
model for the carriage velocity: every effort and flow becomes a row of coefficients on the jet
(q, q', q'', q''') plus the known inputs (gravity, Coulomb). M, V, G, J, r, b, k_t are read off
those rows (the paper's eqs. 29-35: F = M q'' + V q' + G).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from ..bondgraph import assign_causality, inverse_model, numeric_model
from ..bondgraph.equations import InverseModel, LinearModel
from ..errors import InputError
from ..machine import Machine
from .gantry import AXIS_NAMES, AxisGraph, axis_graph


@dataclass
class AxisDynamics:
    """An axis's derived model: the folded state equations and the inverse rows.

    Rows are coefficient vectors on ``basis`` = (q, q', q'', q''', q'''', known inputs...); the
    constants below are read off them: F = M q'' + V q' + G + F_c sign(q'), and with a motor
    tau = r F + J q''/r + b q'/r, omega = q'/r, i = tau/k_t.
    """

    axis: AxisGraph
    model: LinearModel
    inverse: InverseModel
    rows: dict[str, np.ndarray]
    known_values: dict[str, float]  # per known source: its value (gravity) or magnitude (Coulomb)
    M: float
    V: float
    G: float
    Fc: float
    r: float = math.nan
    J: float = math.nan
    b: float = math.nan
    k_t: float = math.nan
    R_w: float = math.nan

    @property
    def motor(self) -> str:
        return self.axis.motor

    def const(self, row: np.ndarray) -> float:
        """The constant part of a row: gravity's coefficient times m3 g."""
        inv = self.inverse
        out = 0.0
        for k, name in enumerate(inv.known):
            if name == self.axis.gravity:
                out += row[len(inv.basis) - len(inv.known) + k] * self.known_values[name]
        return out

    def coulomb_coef(self, row: np.ndarray) -> float:
        """The coefficient of sign(q') in a row (Coulomb friction)."""
        inv = self.inverse
        for k, name in enumerate(inv.known):
            if name == self.axis.coulomb:
                return row[len(inv.basis) - len(inv.known) + k] * self.known_values[name]
        return 0.0


def _coef(row: np.ndarray, j: int) -> float:
    v = float(row[j])
    return 0.0 if abs(v) < 1e-300 else v


@functools.lru_cache(maxsize=64)
def _axis_dynamics_cached(machine: Machine, i: int, motor: str) -> AxisDynamics:
    ag = axis_graph(machine, i, motor)
    rep = assign_causality(ag.graph, ag.storage_order)
    model = numeric_model(ag.graph, ag.values, report=rep)
    inv = inverse_model(model, (ag.carriage, "f"), [ag.drive])
    rows = {"force": inv.coefficients(ag.force, "e"), "velocity": inv.coefficients(ag.carriage, "f")}
    if ag.motor != "none":
        rows["torque"] = inv.coefficients(ag.torque, "e")
        rows["omega"] = inv.coefficients(ag.torque, "f")
        rows["current"] = inv.coefficients(ag.current, "f")
        rows["voltage"] = inv.coefficients(ag.voltage, "e")
    for k, row in rows.items():
        if abs(row[4]) > 1e-9 * max(1.0, np.abs(row).max()):
            raise InputError(f"axis {AXIS_NAMES[i]}: the {k} needs q'''' (not sampled)")
    known_values = {}
    for name in inv.known:
        if name == ag.gravity:
            known_values[name] = ag.graph[name].numeric(ag.values)
        elif name == ag.coulomb:
            known_values[name] = machine.axes[i].coulomb_N
        else:
            raise InputError(f"axis {AXIS_NAMES[i]}: unknown known input {name}")
    ad = AxisDynamics(ag, model, inv, rows, known_values, M=0.0, V=0.0, G=0.0, Fc=0.0)
    f = rows["force"]
    ad.M, ad.V, ad.G, ad.Fc = _coef(f, 2), _coef(f, 1), ad.const(f), ad.coulomb_coef(f)
    if ag.motor != "none":
        ad.r = 1.0 / _coef(rows["omega"], 1)  # omega = q' / r
        tq = rows["torque"]
        ad.J = ad.r * (_coef(tq, 2) - ad.r * ad.M)  # tau_q'' = r M + J / r
        ad.b = ad.r * (_coef(tq, 1) - ad.r * ad.V)  # tau_q'  = r V + b / r
        ad.k_t = _coef(tq, 2) / _coef(rows["current"], 2)  # i = tau / k_t
        ad.R_w = ag.graph[f"Rw{i + 1}"].numeric(ag.values)
    return ad


def axis_dynamics(machine: Machine, i: int, motor: str | bool = True) -> AxisDynamics:
    """The derived model of axis ``i`` (cached per machine): ``motor`` True = the machine's kind."""
    kind = "none" if motor in (False, None, "none") else (machine.axes[i].motor.kind if motor is True else motor)
    return _axis_dynamics_cached(machine, i, kind)


def gantry_matrices(machine: Machine) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """M, V (3x3 diagonal) and G (3,) of F = M q'' + V q' + G, read off the paper's graphs."""
    ads = [axis_dynamics(machine, i, False) for i in range(3)]
    return (np.diag([a.M for a in ads]), np.diag([a.V for a in ads]), np.array([a.G for a in ads]))
