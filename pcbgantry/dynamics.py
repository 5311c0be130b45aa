"""The gantry's bond graphs, inverse and direct dynamics, and motor feasibility.

Everything numeric here is read off the bond graph (pcbgantry.bondgraph), not typed in:

- ``axis_graph`` builds one axis: the paper's Se(F) - 1 [I(m carried), R(v), Se(gravity) on Z]
  (Figs. 2-4), or with its motor and transmission
  Se(V) - 1_elec [R_w, I(L)] - GY(k_t) - 1_rot [I(J), R(b)] - TF(r) - 1_lin [I(m), R(v), Se(G)],
  a stepper being current-driven: Sf(i) - 1_elec [...] (so its L is in derivative causality and
  the source's effort is the voltage the driver must find).
- ``axis_dynamics`` runs SCAP, folds the dependent inertias (E x' = A x + B u) and inverts the
  model for the carriage velocity: every effort and flow becomes a row of coefficients on the jet
  (q, q', q'', q''') plus the known inputs (gravity, Coulomb). M, V, G, J, r, b, k_t are read off
  those rows; ``inverse_dynamics`` evaluates the rows per sample (vectorised numpy).
- ``AxisSimulator`` / ``simulate``: direct dynamics with the exact zero-order hold of the graph's
  linear model (augmented-matrix exponential, once per step size), a PID position loop for the
  servo, and an open-loop stepper that loses steps when its load asks more than the pull-out
  torque (the rotor's nonlinear detent torque is an input held over each sub-step).
- ``transmission_factor``: the transmission's efficiency eta as a loss that follows the power's
  direction (the motor gives F / eta driving, F eta back-driven), outside the linear graph like
  Coulomb friction; eta = 1 is the graph's lossless TF.
- ``check_feasibility``, ``motor_accel_limit``, ``axis_limits_from_motors``,
  ``path_limits_from_motors``: required torque against available torque with a margin.

Sign conventions (the paper's slips, design.md section 3): q3 is measured upward (Z up). The
gravity effort source takes power from the 1-junction when the head rises (bond 1 -> Se, effort
m3 g), so F3 = m3 q3'' + v3 q3' + m3 g. The paper's eq. 19 (- m3 g) and eq. 34 (G = m3 (0, 0, -g))
measure q3 downward, its eq. 29 (M (q'' + g)) upward: we take the upward form. Eq. 29 also writes
q' where V q' is meant (eq. 30 defines V), and eqs. 12/16 write the damper as v3 f4 / v3 q'
where it is v3 q3'. Here every damper is R(v_i) on axis i's own 1-junction: e = v_i q_i'.
"""

from __future__ import annotations

import functools
import math
import operator
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Sequence

import numpy as np
import sympy as sp
from scipy.linalg import expm

from .bondgraph import (GY, TF, BondGraph, C, I, OneJunction, R, Se, Sf, ZeroJunction, assign_causality,
                        inverse_model, numeric_model, symbolic_model)
from .bondgraph.equations import InverseModel, LinearModel, collect_linear
from .errors import InputError
from .machine import Machine
from .motors import available_torque

# ------------------------------------------------------------------------------------------------
# Numerical settings (the physical parameters are all in the machine file)

DEFAULT_MARGIN = 0.6  # required torque <= margin * available torque
SERVO_SUBSTEPS = 10  # current-loop updates per control period (10 kHz at a 1 ms cycle)
STEPPER_SUBSTEPS = 10  # sub-steps per control period for the stepper's nonlinear torque

AXIS_NAMES = ("X", "Y", "Z")
GRAVITY_AXIS = 2  # joint 3 (machine Z) works against gravity (design.md section 2)


# ------------------------------------------------------------------------------------------------
# Validation


def validate_for_dynamics(machine: Machine, path: str | None = None, motors: bool = True) -> Machine:
    """Check what the dynamics needs; raise InputError naming the key. Returns the machine."""
    where = path or getattr(machine, "source", None) or "<machine>"

    def num(v: Any, key: str, positive: bool = True) -> float:
        if v is None or isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InputError(f"{key} = {v!r}: a finite number is needed for the dynamics", where)
        if positive and v <= 0:
            raise InputError(f"{key} = {v}: must be positive for the dynamics", where)
        if not positive and v < 0:
            raise InputError(f"{key} = {v}: must not be negative", where)
        return float(v)

    if len(machine.axes) != 3:
        raise InputError(f"the gantry has 3 axes, the machine lists {len(machine.axes)}", where)
    num(machine.gravity_m_s2, "gravity_m_s2", positive=False)
    for a in machine.axes:
        k = f"axes.{a.name.lower()}."
        num(a.link_mass_kg, k + "link_mass_kg")
        num(a.viscous_Ns_m, k + "viscous_Ns_m", positive=False)
        num(a.coulomb_N, k + "coulomb_N", positive=False)
        if not motors:
            continue
        m, t = a.motor, a.transmission
        if m is None:
            raise InputError(f"{k}motor: missing (the motor model needs it)", where)
        if t is None:
            raise InputError(f"{k}transmission: missing (the motor model needs it)", where)
        if m.kind not in ("stepper", "servo"):
            raise InputError(f"{k}motor.kind = {m.kind!r}: 'stepper' or 'servo'", where)
        for name in ("torque_constant_Nm_A", "rated_current_A", "winding_resistance_ohm",
                     "winding_inductance_H", "supply_voltage_V"):
            num(getattr(m, name, None), f"{k}motor.{name}")
        num(getattr(m, "rotor_inertia_kg_m2", None), f"{k}motor.rotor_inertia_kg_m2", positive=False)
        num(getattr(m, "rotor_viscous_Nm_s_rad", None), f"{k}motor.rotor_viscous_Nm_s_rad", positive=False)
        if m.kind == "stepper":
            num(getattr(m, "rotor_teeth", None), f"{k}motor.rotor_teeth")
            num(getattr(m, "full_steps_per_rev", None), f"{k}motor.full_steps_per_rev")
            num(getattr(m, "microsteps", None), f"{k}motor.microsteps")
        num(getattr(t, "mm_per_rev", None), f"{k}transmission.mm_per_rev")
    return machine


# ------------------------------------------------------------------------------------------------
# The graphs


@dataclass
class AxisGraph:
    """One axis's bond graph with its parameter values and the names of the bonds of interest."""

    graph: BondGraph
    values: dict  # sympy symbol -> number, from the machine
    index: int
    motor: str  # "none" | "servo" | "stepper"
    drive: str  # the drive source's name (F1, V1 or i1)
    carriage: str  # bond into the carriage inertia (its flow is q')
    force: str  # bond whose effort is the drive force on the carriage
    torque: str | None = None  # bond whose effort is the motor torque (GY -> 1_rot)
    current: str | None = None  # bond whose flow is the winding current (1_elec -> GY)
    voltage: str | None = None  # bond whose effort is the terminal voltage (source -> 1_elec)
    winding: str | None = None  # bond into R_w (copper loss e f)
    gravity: str | None = None  # gravity source name
    coulomb: str | None = None  # Coulomb source name
    storage_order: list[str] = field(default_factory=list)


def _sym(name: str) -> sp.Symbol:
    return sp.Symbol(name, positive=True)


def axis_graph(machine: Machine, i: int, motor: str | bool = False, compliance: bool = False,
               coulomb: bool | None = None) -> AxisGraph:
    """The bond graph of axis ``i`` (0, 1, 2).

    ``motor``: False / "none" (the paper's graph), True (the machine's motor kind), "servo" or
    "stepper". ``compliance`` adds the belt/screw as a C between the TF and the carriage.
    ``coulomb``: an Se for Coulomb friction (default: when the machine's coulomb_N > 0).
    """
    n = i + 1
    ax = machine.axes[i]
    kind = "none" if motor in (False, None, "none") else (ax.motor.kind if motor is True else str(motor))
    if kind not in ("none", "servo", "stepper"):
        raise InputError(f"motor model {kind!r}: 'none', 'servo' or 'stepper'")
    if coulomb is None:
        coulomb = ax.coulomb_N > 0
    ms = [_sym(f"m{k + 1}") for k in range(3)]
    values: dict = {ms[k]: machine.axes[k].link_mass_kg for k in range(3)}
    v, g = _sym(f"v{n}"), _sym("g")
    values[v] = ax.viscous_Ns_m
    values[g] = machine.gravity_m_s2
    name = AXIS_NAMES[i]
    G = BondGraph(f"axis {name} ({kind})")
    lin = OneJunction(f"1_lin{n}")
    carried = sum(ms[i:])  # X carries m1+m2+m3, Y m2+m3, Z m3 (eqs. 28, 23, 19)
    ag = AxisGraph(G, values, i, kind, drive="", carriage=f"carriage{n}", force="")
    if kind == "none":
        G.connect(Se(f"F{n}"), lin, name=f"drive{n}")
        ag.drive, ag.force = f"F{n}", f"drive{n}"
    else:
        mo, tr = ax.motor, ax.transmission
        Rw, L, kt, J, b, r = (_sym(f"R{n}"), _sym(f"L{n}"), _sym(f"k_t{n}"), _sym(f"J{n}"),
                              _sym(f"b{n}"), _sym(f"r{n}"))
        values.update({Rw: mo.winding_resistance_ohm, L: mo.winding_inductance_H,
                       kt: mo.torque_constant_Nm_A, J: mo.rotor_inertia_kg_m2,
                       b: mo.rotor_viscous_Nm_s_rad, r: tr.radius_m})
        elec, rot = OneJunction(f"1_elec{n}"), OneJunction(f"1_rot{n}")
        if kind == "servo":
            G.connect(Se(f"V{n}"), elec, name=f"supply{n}")
            ag.drive = f"V{n}"
        else:  # current-driven stepper: the driver is a flow source
            G.connect(Sf(f"i{n}"), elec, name=f"supply{n}")
            ag.drive = f"i{n}"
        G.connect(elec, R(f"Rw{n}", Rw), name=f"winding{n}")
        G.connect(elec, I(f"L{name}", L), name=f"inductance{n}")
        G.connect(elec, GY(f"GY{n}", kt), name=f"gy_in{n}")
        G.connect(f"GY{n}", rot, name=f"gy_out{n}")
        G.connect(rot, I(f"J{name}", J), name=f"rotor{n}")
        G.connect(rot, R(f"b{n}", b), name=f"bearing{n}")
        G.connect(rot, TF(f"TF{n}", r), name=f"tf_in{n}")
        if compliance:
            k_s = tr.stiffness_N_m
            cs = _sym(f"c{n}")
            values[cs] = 1.0 / k_s
            j0 = ZeroJunction(f"0_belt{n}")
            G.connect(f"TF{n}", j0, name=f"tf_out{n}")
            G.connect(j0, C(f"belt{name}", cs), name=f"belt{n}")
            G.connect(j0, lin, name=f"belt_out{n}")
            ag.force = f"belt_out{n}"
        else:
            G.connect(f"TF{n}", lin, name=f"tf_out{n}")
            ag.force = f"tf_out{n}"
        ag.torque, ag.current, ag.voltage, ag.winding = f"gy_out{n}", f"gy_in{n}", f"supply{n}", f"winding{n}"
        ag.storage_order = [f"L{name}", f"J{name}"]  # the rotor keeps the state; the carriage folds in
    G.connect(lin, I(name, carried), name=ag.carriage)
    G.connect(lin, R(f"v{n}", v), name=f"damper{n}")  # e = v_n q_n' (not v3 f4 / v3 q', eqs. 12/16)
    if i == GRAVITY_AXIS:
        # Z up: gravity takes power as the head rises (bond 1 -> Se), effort m3 g. The paper's
        # eq. 13 adds e2 = G = m3 g into the junction, which is q3 measured downward (eq. 19).
        G.connect(lin, Se(f"G{n}", ms[2] * g), name=f"gravity{n}")
        ag.gravity = f"G{n}"
    if coulomb:
        fc = _sym(f"F_c{n}")
        values[fc] = ax.coulomb_N
        G.connect(lin, Se(f"Fc{n}", fc * sp.Symbol(f"sgn(q{n}')")), name=f"coulomb{n}")
        ag.coulomb = f"Fc{n}"
    return ag


# ------------------------------------------------------------------------------------------------
# The derived model of one axis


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


# ------------------------------------------------------------------------------------------------
# Inverse dynamics


@dataclass
class Loads:
    """Per-sample loads, arrays of shape (n, 3) (axes X, Y, Z) in SI; None without motors."""

    t: np.ndarray
    qd: np.ndarray
    force_N: np.ndarray
    power_mech_W: np.ndarray
    torque_Nm: np.ndarray | None = None
    omega_rad_s: np.ndarray | None = None
    current_A: np.ndarray | None = None
    voltage_V: np.ndarray | None = None
    power_elec_W: np.ndarray | None = None
    copper_loss_W: np.ndarray | None = None
    axes: tuple[str, ...] = AXIS_NAMES
    motor_kinds: tuple[str, ...] = ("none", "none", "none")

    @property
    def motors(self) -> bool:
        return self.torque_Nm is not None

    def summary(self) -> list[dict[str, float]]:
        """Per axis: peaks, RMS (time-weighted) and energies (trapezoid, signed and absolute)."""
        return LoadStats().add(self).summary()


class LoadStats:
    """Peaks, RMS and energies of loads given a block of samples at a time (consecutive blocks
    of one trajectory, in time order): peaks are maxima of |y|, and the trapezoid integrals
    of y, |y| and y^2 are summed block by block, the interval between two blocks bridged from
    the previous block's last sample, so the result equals one pass over all samples."""

    # (summary key, Loads field, statistic, needs motors), in the summary's order
    STATS = (
        ("peak_force_N", "force_N", "peak", False), ("rms_force_N", "force_N", "rms", False),
        ("peak_power_W", "power_mech_W", "peak", False), ("energy_mech_J", "power_mech_W", "energy", False),
        ("energy_mech_abs_J", "power_mech_W", "energy_abs", False),
        ("peak_torque_Nm", "torque_Nm", "peak", True), ("rms_torque_Nm", "torque_Nm", "rms", True),
        ("peak_current_A", "current_A", "peak", True), ("rms_current_A", "current_A", "rms", True),
        ("peak_voltage_V", "voltage_V", "peak", True), ("peak_speed_rad_s", "omega_rad_s", "peak", True),
        ("peak_power_elec_W", "power_elec_W", "peak", True), ("energy_elec_J", "power_elec_W", "energy", True),
        ("energy_elec_abs_J", "power_elec_W", "energy_abs", True), ("copper_loss_J", "copper_loss_W", "energy", True),
    )
    INTEGRAND = {"rms": lambda y: y * y, "energy": lambda y: y, "energy_abs": np.abs}

    def __init__(self):
        self.value: dict[str, np.ndarray] = {}  # per key: running peak or integral, (3,)
        self.last: dict[str, np.ndarray] = {}  # per integral: the previous block's last integrand
        self.t_first = self.t_last = None
        self.axes, self.motor_kinds, self.motors = AXIS_NAMES, ("none",) * 3, False

    def add(self, loads: Loads, integrate: bool = True) -> "LoadStats":
        """Take a block of samples; ``integrate=False``: extra samples off the time grid (the
        profile's knots), for the peaks only."""
        self.axes, self.motor_kinds, self.motors = loads.axes, loads.motor_kinds, loads.motors
        t = loads.t
        if not len(t):
            return self
        for key, field, stat, motor in self.STATS:
            if motor and not loads.motors:
                continue
            y = getattr(loads, field)
            if stat == "peak":
                p = np.abs(y).max(axis=0)
                self.value[key] = np.maximum(self.value[key], p) if key in self.value else p
                continue
            if not integrate:
                continue
            y = self.INTEGRAND[stat](y)
            total = np.trapezoid(y, t, axis=0) if len(t) > 1 else np.zeros(y.shape[1])
            if key in self.last:
                total += 0.5 * (self.last[key] + y[0]) * (t[0] - self.t_last)
            self.value[key] = self.value.get(key, 0.0) + total
            self.last[key] = y[-1].copy()
        if integrate:
            self.t_first = t[0] if self.t_first is None else self.t_first
            self.t_last = t[-1]
        return self

    def summary(self) -> list[dict[str, float]]:
        """Per axis: peaks, RMS (time-weighted: the root of the integral of y^2 over the span;
        a single sample's is its magnitude) and energies (signed and absolute)."""
        T = float(self.t_last - self.t_first) if self.t_first is not None else 0.0
        out: dict[str, np.ndarray] = {}
        for key, field, stat, motor in self.STATS:
            if motor and not self.motors:
                continue
            v = self.value.get(key, np.zeros(3))
            if stat == "rms":
                v = np.sqrt(v / T) if T > 0 else self.value.get("peak" + key[3:], np.zeros(3))
            out[key] = v
        return [dict(axis=self.axes[k], motor=self.motor_kinds[k], **{key: float(v[k]) for key, v in out.items()})
                for k in range(3)]


def _as_n3(a, name: str, n: int | None = None) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3 or (n is not None and arr.shape[0] != n):
        raise ValueError(f"{name}: expected shape (n, 3), got {arr.shape}")
    return arr


_ROW_KEYS_MOTOR = ("force", "torque", "current", "voltage", "omega")
_CHUNK = 2048  # samples per block: the block's jet and outputs stay in cache
_BLAS_SINGLE_THREAD_MNK = 200_000  # below OpenBLAS's threading threshold for a product


def _row_table(ads: list[AxisDynamics], keys: Sequence[str]) -> np.ndarray:
    """(axes, outputs, 5) coefficients on (q', q'', q''', 1, sign q'), read off the graph rows."""
    tab = np.zeros((len(ads), len(keys), 5))
    for a, ad in enumerate(ads):
        for k, key in enumerate(keys):
            row = ad.rows[key]
            tab[a, k] = (_coef(row, 1), _coef(row, 2), _coef(row, 3), ad.const(row), ad.coulomb_coef(row))
    return tab


_INVERSE_TABLES: dict = {}  # (id(machine), motors) -> (machine, tables): hashing a Machine
#   (nested frozen dataclasses) costs more than a small trajectory's evaluation


def _inverse_tables(machine: Machine, motors) -> tuple[np.ndarray, np.ndarray | None, tuple, dict]:
    """(row table, winding resistances or None, motor kinds, gemm weights by order), cached."""
    key = (id(machine), motors)
    hit = _INVERSE_TABLES.get(key)
    if hit is not None and hit[0] is machine:
        return hit[1]
    with_motors = motors is not False
    ads = [axis_dynamics(machine, i, motors) for i in range(3)]
    tab = _row_table(ads, _ROW_KEYS_MOTOR if with_motors else ("force",))
    Rw = np.array([a.R_w for a in ads]) if with_motors else None
    val = (tab, Rw, tuple(a.motor for a in ads), {})
    if len(_INVERSE_TABLES) >= 32:
        _INVERSE_TABLES.pop(next(iter(_INVERSE_TABLES)))
    _INVERSE_TABLES[key] = (machine, val)  # holds the machine: its id is not reused meanwhile
    return val


def _gemm_weights(tab: np.ndarray, orders: int, coulomb: bool) -> np.ndarray:
    """The row table as one matrix W: output row k * axes + a is W[k * axes + a] @ X with the
    jet X = (q'_X, q'_Y, q'_Z, q''_X.., [q'''_X..], 1, [sign q'_X..]) (``orders`` = 2 or 3)."""
    na, nk = tab.shape[:2]
    W = np.zeros((nk * na, orders * na + 1 + (na if coulomb else 0)))
    for a in range(na):
        for k in range(nk):
            r = k * na + a
            for j in range(orders):
                W[r, j * na + a] = tab[a, k, j]
            W[r, orders * na] = tab[a, k, 3]
            if coulomb:
                W[r, orders * na + 1 + a] = tab[a, k, 4]
    return W


def _evaluate(tab: np.ndarray, qd: np.ndarray, qdd: np.ndarray, qddd: np.ndarray | None,
              out: np.ndarray, Rw: np.ndarray | None, weights: dict | None = None) -> None:
    """out[k, a, :] = row k of axis a on the jet. Per cache-sized block the jet is gathered once
    into X (jet rows x block: the only transpose of the (n, 3) inputs) and every output row
    comes out of one small matrix product W @ X (BLAS), written straight into ``out`` (each
    output's samples contiguous). out[nk] gets the mechanical power F q'; with motors
    out[nk+1], out[nk+2] get V i and R i^2 (in-cache products on the block)."""
    n = qd.shape[0]
    na, nk = tab.shape[:2]
    orders = 3 if (qddd is not None and bool(tab[:, :, 2].any())) else 2
    coulomb = bool(tab[:, :, 4].any())
    W = None if weights is None else weights.get(orders)
    if W is None:
        W = _gemm_weights(tab, orders, coulomb)
        if weights is not None:
            weights[orders] = W
    jet = (qd, qdd, qddd)[:orders]
    flat = out.reshape(out.shape[0] * na, n)  # rows (output, axis)
    X = np.empty((W.shape[1], min(n, _CHUNK)))
    # output rows per product: OpenBLAS splits a product over threads above m n k = 262144;
    # on a shared machine the threads' hand-offs (and their spinning afterwards) cost more
    # than the split saves, so each product stays below that
    rows = max(1, _BLAS_SINGLE_THREAD_MNK // (W.shape[1] * X.shape[1]))
    X[orders * na] = 1.0
    for s0 in range(0, n, _CHUNK):
        s1 = min(n, s0 + _CHUNK)
        x = X[:, :s1 - s0]
        for j, arr in enumerate(jet):
            x[j * na:(j + 1) * na] = arr[s0:s1].T
        if coulomb:
            np.sign(x[:na], out=x[orders * na + 1:])
        for r0 in range(0, nk * na, rows):
            r1 = min(nk * na, r0 + rows)
            np.matmul(W[r0:r1], x, out=flat[r0:r1, s0:s1])
        np.multiply(out[0, :, s0:s1], x[:na], out=out[nk, :, s0:s1])
        if Rw is not None:
            i_ = out[2, :, s0:s1]
            np.multiply(out[3, :, s0:s1], i_, out=out[nk + 1, :, s0:s1])
            cu = out[nk + 2, :, s0:s1]
            np.multiply(i_, Rw[:, None], out=cu)
            cu *= i_


def transmission_factor(eta: float, force, qd) -> np.ndarray:
    """F_motor / F at the TF for transmission efficiency eta: 1 / eta where the motor drives the
    carriage (F q' >= 0: power flows to the load, the loss is taken from the motor), eta where the
    load back-drives it (F q' < 0: the loss is taken from the power coming back). The loss
    |F q'| (1/eta - 1) or |F q'| (1 - eta) is never negative (a dissipation, like an R), and
    eta = 1 is the lossless TF of the graph. At rest (q' = 0) the motor drives (holds)."""
    return np.where(np.asarray(force) * np.asarray(qd) < 0, eta, 1.0 / eta)


def _transmission_loss(machine: Machine, motors, tab: np.ndarray, out: np.ndarray, qd, qdd, qddd) -> None:
    """Add the transmission loss (Transmission.efficiency) to the motor-side outputs in ``out``.

    The loss depends on the sign of the power through the TF, so it stays outside the linear
    graph (as Coulomb friction does): the torque at the TF's rotor side is r F k instead of r F
    (k = transmission_factor), so tau, i = tau / k_t and V = R i + L di/dt + k_e omega gain
    r F (k - 1), that over k_t, and R and L times that current (dF/dt = V q2 + M q3, q2 and q3
    the acceleration and jerk, from the graph's force row; k is constant between sign changes)."""
    nk = tab.shape[1]
    for a, ax in enumerate(machine.axes):
        eta = ax.transmission.efficiency
        if eta == 1.0:
            continue
        ad = axis_dynamics(machine, a, motors)
        F = out[0, a]
        extra = transmission_factor(eta, F, qd[:, a]) - 1.0
        extra *= ad.r / ad.k_t  # the current the loss needs per newton at the carriage
        di = extra * F
        ddi = extra * (tab[a, 0, 0] * qdd[:, a] + tab[a, 0, 1] * qddd[:, a])
        L = ad.axis.values[_sym(f"L{a + 1}")]
        out[1, a] += ad.k_t * di
        out[2, a] += di
        out[3, a] += ad.R_w * di + L * ddi
        np.multiply(out[3, a], out[2, a], out=out[nk + 1, a])
        np.multiply(out[2, a], out[2, a], out=out[nk + 2, a])
        out[nk + 2, a] *= ad.R_w


def inverse_dynamics(machine: Machine, t, qd, qdd, qddd=None, motors: bool | str = True) -> Loads:
    """Loads along a sampled trajectory (arrays (n, 3) in SI; t (n,)).

    Force F = M q'' + V q' + G (+ F_c sign q'); with motors the torque tau = r F + J q''/r + b q'/r,
    current i = tau / k_t, voltage V = R i + L di/dt + k_e omega (L di/dt from the jerk q'''), all
    as rows of the graph's inverse model. Powers: mechanical F q', electrical V i, copper R i^2.
    """
    t = np.asarray(t, dtype=float)
    n = t.shape[0]
    qd = _as_n3(qd, "qd", n)
    qdd = _as_n3(qdd, "qdd", n)
    with_motors = motors not in (False, None, "none")
    if with_motors and qddd is None:
        raise ValueError("inverse dynamics with motors needs the jerk q''' (L di/dt)")
    if qddd is not None:
        qddd = _as_n3(qddd, "qddd", n)
    tab, Rw, kinds, weights = _inverse_tables(machine, motors if with_motors else False)
    nk = tab.shape[1]
    out = np.empty((nk + (3 if with_motors else 1), 3, n))
    _evaluate(tab, qd, qdd, qddd, out, Rw, weights)
    if with_motors:
        _transmission_loss(machine, motors, tab, out, qd, qdd, qddd)
    # (n, 3) views of the (output, axis, sample) block: each axis's samples stay contiguous
    loads = Loads(t, qd, out[0].T, out[nk].T, motor_kinds=kinds)
    if with_motors:
        loads.torque_Nm, loads.current_A, loads.voltage_V, loads.omega_rad_s = (
            out[1].T, out[2].T, out[3].T, out[4].T)
        loads.power_elec_W, loads.copper_loss_W = out[nk + 1].T, out[nk + 2].T
    return loads


# ------------------------------------------------------------------------------------------------
# Symbolic equations for display (the paper derived its equations with Maple)


def _pretty(e) -> str:
    return sp.sstr(e)


def equations_text(machine: Machine, motors: bool = False) -> str:
    """The derived equations of motion, per axis: the graph, SCAP's report, the state equations
    (E x' = A x + B u, dependent inertias folded) and the inverse form F = M q'' + V q' + G."""
    validate_for_dynamics(machine, motors=motors)
    out = ["Equations of motion derived from the bond graphs (sympy).",
           "Z is up: F3 = m3 q3'' + v3 q3' + m3 g (the paper's eq. 19 has -m3 g: q3 measured down).", ""]
    for i in range(3):
        n = i + 1
        ag = axis_graph(machine, i, True if motors else False)
        rep = assign_causality(ag.graph, ag.storage_order)
        sm = symbolic_model(ag.graph, report=rep)
        paper = ("eq. 28", "eq. 23", "eq. 19, Z up")[i]
        out.append(f"== axis {AXIS_NAMES[i]} (joint {n}, {ag.graph.name}; the paper's {paper}) ==")
        for b in ag.graph.bonds:
            out.append(f"  bond {b.name}: {b.tail.kind}({b.tail.name}) -> {b.head.kind}({b.head.name}), "
                       f"effort set by {b.effort_by.name}")
        out.append("  causality: " + str(rep).replace("\n", "; "))
        out.append("  state equations:")
        for eq in sm.equations():
            out.append(f"    {_pretty(eq.lhs)} = {_pretty(eq.rhs)}")
        inv = inverse_model(sm, (ag.carriage, "f"), [ag.drive])
        q = [sp.Symbol(f"q{n}"), sp.Symbol(f"q{n}'"), sp.Symbol(f"q{n}''"), sp.Symbol(f"q{n}'''"),
             sp.Symbol(f"q{n}''''")]
        known = {}
        for name in inv.known:
            known[name] = ag.graph[name].symbol
        expr = lambda row: collect_linear(inv.expression(row, q, known), q[1:])  # noqa: E731
        out.append("  inverse dynamics:")
        out.append(f"    F{n} = {_pretty(expr(inv.coefficients(ag.force, 'e')))}")
        if ag.motor != "none":
            out.append(f"    tau{n} = {_pretty(expr(inv.coefficients(ag.torque, 'e')))}")
            out.append(f"    i{n} = {_pretty(expr(inv.coefficients(ag.current, 'f')))}")
            out.append(f"    V{n} = {_pretty(expr(inv.coefficients(ag.voltage, 'e')))}")
        ad = axis_dynamics(machine, i, True if motors else False)
        nums = f"    numbers: M = {ad.M:.6g} kg, V = {ad.V:.6g} N s/m, G = {ad.G:.6g} N"
        if ag.motor != "none":
            nums += (f", r = {ad.r * 1e3:.6g} mm/rad, J = {ad.J:.6g} kg m^2, b = {ad.b:.6g} N m s/rad, "
                     f"k_t = {ad.k_t:.6g} N m/A, J + m r^2 = {ad.J + ad.M * ad.r ** 2:.6g} kg m^2")
        out.append(nums)
        out.append("")
    return "\n".join(out)


# ------------------------------------------------------------------------------------------------
# Direct dynamics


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


class StepResult(NamedTuple):
    """One control period's outcome; a tuple too: (position, velocity, torque, current, fault, lost)."""

    position_m: float
    velocity_m_s: float
    torque_Nm: float
    current_A: float
    fault: bool
    lost_steps: int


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


class _Bank:
    """A bank of axes of one motor model, stepped together (vectorised across axes)."""

    def __init__(self, machine: Machine, axes: Sequence[int], motor_model: str, dt: float,
                 gains: dict | None = None, substeps: int | None = None):
        validate_for_dynamics(machine, motors=motor_model != "force")
        self.machine, self.axes, self.kind, self.dt = machine, list(axes), motor_model, float(dt)
        if motor_model not in ("servo", "stepper", "force"):
            raise InputError(f"motor model {motor_model!r}: 'servo', 'stepper' or 'force'")
        model_kind = "none" if motor_model == "force" else motor_model
        self.pms = [plant_model(machine, i, model_kind) for i in self.axes]
        self.k = len(self.axes)
        self.substeps = substeps or {"stepper": STEPPER_SUBSTEPS, "servo": SERVO_SUBSTEPS}.get(motor_model, 1)
        h = self.dt / self.substeps
        disc = [_discrete_plant(machine, i, model_kind, h) for i in self.axes]
        self.Phi = np.stack([d[0] for d in disc])
        self.nu = max(d[1].shape[1] for d in disc)  # axes differ in inputs (gravity on Z): pad
        pad = lambda a: np.pad(a, [(0, 0)] * (a.ndim - 1) + [(0, self.nu - a.shape[-1])])  # noqa: E731
        self.G1 = np.stack([pad(d[1]) for d in disc])
        self.ns = self.Phi.shape[1]
        self.names = [[s.name for s in pm.ad.model.inputs] for pm in self.pms]
        self.drive_j = [nm.index(pm.ad.axis.drive) for nm, pm in zip(self.names, self.pms)]
        self.u_const = np.zeros((self.k, self.nu))
        self.coul_j, self.coul_mag = [], np.zeros(self.k)
        for a, (nm, pm) in enumerate(zip(self.names, self.pms)):
            ad = pm.ad
            for j, n_ in enumerate(nm):
                if n_ == ad.axis.gravity:
                    self.u_const[a, j] = ad.known_values[n_]
                if n_ == ad.axis.coulomb:
                    self.coul_j.append((a, j))
                    self.coul_mag[a] = ad.known_values[n_]
        self.Cv = np.stack([pm.Cy["velocity"] for pm in self.pms])
        self.Dv = np.stack([pad(pm.Dy["velocity"]) for pm in self.pms])
        key = "torque" if model_kind != "none" else "force"
        self.Ct = np.stack([pm.Cy[key] for pm in self.pms])
        self.Dt = np.stack([pad(pm.Dy[key]) for pm in self.pms])
        self.Ci = np.stack([pm.Cy.get("current", np.zeros(self.ns)) for pm in self.pms])
        self.Co = np.stack([pm.Cy.get("omega", np.zeros(self.ns)) for pm in self.pms])
        self.Do = np.stack([pad(pm.Dy.get("omega", np.zeros(self.nu))) for pm in self.pms])
        self.i_rated = np.array([machine.axes[i].motor.rated_current_A for i in self.axes])
        self.following_error_m = np.array([machine.axes[i].motor.following_error_mm / 1e3 for i in self.axes])
        self.v_supply = np.array([machine.axes[i].motor.supply_voltage_V for i in self.axes])
        self.Di = np.stack([pad(pm.Dy.get("current", np.zeros(self.nu))) for pm in self.pms])
        ads = [pm.ad for pm in self.pms]
        self.ads = ads
        self.gains = self._gains(gains)
        self.h = h
        if self.kind == "servo":
            self._servo_maps()
            self.ff_rows = np.array([(_coef(ad.rows["current"], 1), _coef(ad.rows["current"], 2),
                                      ad.const(ad.rows["current"]), ad.coulomb_coef(ad.rows["current"]))
                                     for ad in self.ads])
        self.reset(np.zeros(self.k))

    # -- controller design from the graph's inverse rows -------------------------------------

    def _gains(self, gains: dict | None) -> dict[str, np.ndarray]:
        g = dict(gains or {})
        if self.kind != "servo":
            return {k: np.asarray(v, dtype=float) for k, v in g.items()}
        # Cascade, as servo drives are built: a PI current loop at the sub-step rate, a PID
        # position loop at the control period giving the current reference. With the current
        # loop ideal, the graph's current row i = c1 q' + c2 q'' + const is the plant:
        # c2 s^3 + (c1 + kd) s^2 + kp s + ki = c2 (s + w)^3 places three poles at -w.
        c1 = np.array([_coef(ad.rows["current"], 1) for ad in self.ads])
        c2 = np.array([_coef(ad.rows["current"], 2) for ad in self.ads])
        motors = [self.machine.axes[i].motor for i in self.axes]
        w = 2 * math.pi * np.asarray(g.get("bandwidth_hz", [mo.position_loop_hz for mo in motors]), dtype=float)
        kp = np.asarray(g.get("kp", 3 * c2 * w * w), dtype=float) * np.ones(self.k)
        kd = np.asarray(g.get("kd", np.maximum(3 * c2 * w - c1, 0.0)), dtype=float) * np.ones(self.k)
        ki = np.asarray(g.get("ki", c2 * w ** 3), dtype=float) * np.ones(self.k)
        # current loop: L di/dt + R i = V - k_e omega; PI with its zero on the winding pole
        # (kpi = L wc, kii = R wc) gives a first-order current response at wc; k_e omega fed forward
        wc = 2 * math.pi * np.asarray(g.get("current_loop_hz", [mo.current_loop_hz for mo in motors]), dtype=float)
        Lw = np.array([ad.axis.values[_sym(f"L{ad.axis.index + 1}")] for ad in self.ads], dtype=float)
        Rw = np.array([ad.R_w for ad in self.ads])
        ke = np.array([ad.k_t for ad in self.ads])
        ff = float(g.get("feedforward", 1.0))
        return {"kp": kp, "kd": kd, "ki": ki, "ff": np.full(self.k, ff), "kpi": Lw * wc, "kii": Rw * wc,
                "ke": ke}

    # -- servo: the sub-step loop as one linear map per control period ------------------------

    def _servo_substep(self, a: int, z: np.ndarray, w: np.ndarray) -> np.ndarray:
        """One current-loop sub-step of axis ``a`` without saturation: z = (s, i_int),
        w = (i_ref, inputs with the drive entry unused). Returns (z', V)."""
        g = self.gains
        ns = self.ns
        s, ii = z[:ns], z[ns]
        u = w[1:].copy()
        u[self.drive_j[a]] = 0.0
        e = w[0] - self.Ci[a] @ s - self.Di[a] @ u
        ii = ii + e * self.h
        V = g["kpi"][a] * e + g["kii"][a] * ii + g["ke"][a] * (self.Co[a] @ s + self.Do[a] @ u)
        u[self.drive_j[a]] = V
        s = self.Phi[a] @ s + self.G1[a] @ u
        return np.append(s, ii), V

    def _servo_maps(self) -> None:
        N, nz, nw = self.substeps, self.ns + 1, self.nu + 1
        self.AN = np.zeros((self.k, nz, nz))
        self.BN = np.zeros((self.k, nz, nw))
        self.VK = np.zeros((self.k, N, nz))
        self.VL = np.zeros((self.k, N, nw))
        for a in range(self.k):
            # the sub-step is linear in (z, w): its matrices from unit vectors
            A1 = np.zeros((nz, nz)); B1 = np.zeros((nz, nw)); cA = np.zeros(nz); cB = np.zeros(nw)
            for j in range(nz):
                A1[:, j], cA[j] = self._servo_substep(a, np.eye(nz)[j], np.zeros(nw))
            for j in range(nw):
                B1[:, j], cB[j] = self._servo_substep(a, np.zeros(nz), np.eye(nw)[j])
            Ak, Bk = np.eye(nz), np.zeros((nz, nw))  # z_j = Ak z0 + Bk w
            for j in range(N):
                self.VK[a, j], self.VL[a, j] = cA @ Ak, cA @ Bk + cB  # V at sub-step j
                Ak, Bk = A1 @ Ak, A1 @ Bk + B1
            self.AN[a], self.BN[a] = Ak, Bk

    def reset(self, position_m) -> None:
        p = np.asarray(position_m, dtype=float) * np.ones(self.k)
        self.s = np.zeros((self.k, self.ns))
        if self.kind == "servo":  # start in equilibrium (the winding holds gravity on Z)
            for a, ad in enumerate(self.ads):
                self.s[a, :-1] = initial_state(ad)
        self.s[:, -1] = p
        self.integral = np.zeros(self.k)
        self.i_integral = np.zeros(self.k)
        if self.kind == "servo":  # the current integrator holds the equilibrium voltage
            cur = np.einsum("ks,ks->k", self.Ci, self.s) + np.einsum("ku,ku->k", self.Di, self.u_const)
            self.i_integral = cur * np.array([ad.R_w for ad in self.ads]) / self.gains["kii"]
        self.prev_target = p.copy()
        self.prev_vref = np.zeros(self.k)
        self.prev_aref = np.zeros(self.k)
        self.u = self.u_const.copy()
        self.lost = np.zeros(self.k, dtype=int)
        self.fault = np.zeros(self.k, dtype=bool)
        if self.kind == "stepper":
            self.r = np.array([ad.r for ad in self.ads])
            self.theta_cmd = p / self.r
            self.theta0 = self.theta_cmd.copy()
            mo = [self.machine.axes[i].motor for i in self.axes]
            self.Nr = np.array([m.rotor_teeth for m in mo], dtype=float)
            self.micro = np.array([2 * math.pi / (m.full_steps_per_rev * m.microsteps) for m in mo])
            self.steps_per_cycle = np.array([m.full_steps_per_rev / m.rotor_teeth for m in mo])
            self.motors = mo
            self.k_m = np.array([m.torque_constant_Nm_A for m in mo])
            self.R_w = np.array([m.winding_resistance_ohm for m in mo])
            self.L_w = np.array([m.winding_inductance_H for m in mo])
            self.V_s = np.array([m.supply_voltage_V for m in mo])
            self.I_r = np.array([m.rated_current_A for m in mo])

    def _stepper_axis(self, a: int, th_old: float, th_new: float) -> None:
        """The sub-steps of one stepper axis in plain floats (a 2-state model: numpy's per-call
        cost would dominate). Each sub-step holds the driver current
        i = I(omega) sin(N_r (theta_cmd - theta)) - damping K_m omega / R_w (the detent torque
        K_m I(omega) sin(...) through the graph's GY) and the Coulomb sign: exact ZOH per sub-step."""
        if not hasattr(self, "_lists"):
            self._lists = [(self.Phi[k].tolist(), self.G1[k].tolist(), self.Cv[k].tolist(), self.Dv[k].tolist())
                           for k in range(self.k)]
        Phi, G1, Cv, Dv = self._lists[a]
        s, u = self.s[a].tolist(), self.u[a].tolist()
        ns, nu = len(s), len(u)
        r, Nr, mu, th0 = float(self.r[a]), float(self.Nr[a]), float(self.micro[a]), float(self.theta0[a])
        Rw, Lw, Km, Vs, Ir = (float(x[a]) for x in (self.R_w, self.L_w, self.k_m, self.V_s, self.I_r))
        damp = self.machine.axes[self.axes[a]].motor.driver_damping * Km / Rw
        dj = self.drive_j[a]
        cj = [j for (ax, j) in self.coul_j if ax == a]
        fc = float(self.coul_mag[a])
        N = self.substeps
        sqrt, sin = math.sqrt, math.sin
        for j in range(1, N + 1):
            th = th_old + (th_new - th_old) * (j / N)
            th = round((th - th0) / mu) * mu + th0
            vel = sum(Cv[i] * s[i] for i in range(ns)) + sum(Dv[i] * u[i] for i in range(nu))
            w = abs(vel / r)
            X = Nr * w * Lw
            aa = Rw * Rw + X * X
            bh = Rw * Km * w
            c = (Km * w) ** 2 - Vs * Vs
            imax = min(max((-bh + sqrt(max(bh * bh - aa * c, 0.0))) / aa, 0.0), Ir)
            u[dj] = imax * sin(Nr * (th - s[-1] / r)) - damp * vel / r
            for k in cj:
                u[k] = fc * (1.0 if vel > 0 else -1.0 if vel < 0 else 0.0)
            s = [sum(Phi[i][k] * s[k] for k in range(ns)) + sum(G1[i][k] * u[k] for k in range(nu))
                 for i in range(ns)]
        self.s[a] = s
        self.u[a] = u

    def _imax(self, omega: np.ndarray) -> np.ndarray:
        """The stepper envelope's current (motors.stepper_current_limit) for all axes at once."""
        w = np.abs(omega)
        X = self.Nr * w * self.L_w
        a = self.R_w ** 2 + X * X
        bh = self.R_w * self.k_m * w
        c = (self.k_m * w) ** 2 - self.V_s ** 2
        return np.clip((-bh + np.sqrt(np.maximum(bh * bh - a * c, 0.0))) / a, 0.0, self.I_r)

    def _velocity(self) -> np.ndarray:
        return np.einsum("ks,ks->k", self.Cv, self.s) + np.einsum("ku,ku->k", self.Dv, self.u)

    def _advance(self) -> None:
        self.s = np.einsum("kij,kj->ki", self.Phi, self.s) + np.einsum("kij,kj->ki", self.G1, self.u)

    def _set_coulomb(self, v: np.ndarray) -> None:
        for a, j in self.coul_j:
            self.u[a, j] = self.coul_mag[a] * np.sign(v[a])

    def step(self, target, drive=None) -> dict[str, np.ndarray]:
        """Advance one control period towards ``target`` (m, per axis)."""
        target = np.asarray(target, dtype=float) * np.ones(self.k)
        q = self.s[:, -1].copy()
        v = self._velocity()
        self._set_coulomb(v)
        ar = np.arange(self.k)
        if self.kind == "force":
            self.u[ar, self.drive_j] = 0.0 if drive is None else drive
            self._advance()
        elif self.kind == "servo":
            g = self.gains
            vref = (target - self.prev_target) / self.dt
            aref = (vref - self.prev_vref) / self.dt
            err = target - q
            self.integral += err * self.dt
            # feedforward: the graph's current row on the target's differences
            c = self.ff_rows
            iff = c[:, 0] * vref + c[:, 1] * aref + c[:, 2] + c[:, 3] * np.sign(vref)
            iref = g["kp"] * err + g["kd"] * (vref - v) + g["ki"] * self.integral + g["ff"] * iff
            isat = np.clip(iref, -self.i_rated, self.i_rated)
            self.integral -= np.where(iref != isat, err * self.dt, 0.0)  # anti-windup: hold it
            h = self.dt / self.substeps
            self._set_coulomb(v)  # held over the period on the fast path
            z = np.concatenate([self.s, self.i_integral[:, None]], axis=1)
            w = np.concatenate([isat[:, None], self.u], axis=1)
            Vj = np.einsum("knz,kz->kn", self.VK, z) + np.einsum("knw,kw->kn", self.VL, w)
            fast = bool((np.abs(Vj) <= self.v_supply[:, None]).all())
            if fast:  # no saturation inside the period: one linear map (exact)
                z = np.einsum("kij,kj->ki", self.AN, z) + np.einsum("kij,kj->ki", self.BN, w)
                self.s, self.i_integral = z[:, :-1], z[:, -1].copy()
                self.u[ar, self.drive_j] = Vj[:, -1]
            for _ in range(0 if fast else self.substeps):
                cur = np.einsum("ks,ks->k", self.Ci, self.s) + np.einsum("ku,ku->k", self.Di, self.u)
                om = np.einsum("ks,ks->k", self.Co, self.s) + np.einsum("ku,ku->k", self.Do, self.u)
                ei = isat - cur
                self.i_integral += ei * h
                V = g["kpi"] * ei + g["kii"] * self.i_integral + g["ke"] * om
                Vsat = np.clip(V, -self.v_supply, self.v_supply)
                self.i_integral -= np.where(V != Vsat, ei * h, 0.0)
                self.u[ar, self.drive_j] = Vsat
                self._set_coulomb(self._velocity())
                self._advance()
            self.prev_vref, self.prev_aref = vref, aref
            self.fault |= np.abs(target - self.s[:, -1]) > self.following_error_m
        else:  # stepper: field angle ramps to the (microstep-quantised) target over the sub-steps
            th_new = np.round((target / self.r - self.theta0) / self.micro) * self.micro + self.theta0
            for a in range(self.k):
                self._stepper_axis(a, float(self.theta_cmd[a]), float(th_new[a]))
            self.theta_cmd = th_new
            slip = np.round(self.Nr * (self.theta_cmd - self.s[:, -1] / self.r) / (2 * math.pi))
            self.lost = (slip * self.steps_per_cycle).astype(int)
            self.fault = self.lost != 0
        self.prev_target = target
        pos = self.s[:, -1].copy()
        vel = self._velocity()
        tq = np.einsum("ks,ks->k", self.Ct, self.s) + np.einsum("ku,ku->k", self.Dt, self.u)
        cur = np.einsum("ks,ks->k", self.Ci, self.s) + np.einsum("ku,ku->k", self.Di, self.u)
        return {"position_m": pos, "velocity_m_s": vel, "torque_Nm": tq, "current_A": cur,
                "fault": self.fault.copy(), "lost_steps": self.lost.copy()}


# -- per-axis kernels in plain floats ------------------------------------------------------------
# A control period of one axis touches a handful of numbers: numpy's per-call cost (~1 us) would
# dominate, so the step runs on Python floats and precomputed tuples. Axes are independent (each
# has its own graph and loop), so a whole trajectory runs axis by axis.


def _dot(row, vec) -> float:
    return sum(map(operator.mul, row, vec))


def _sgn(x: float) -> float:
    return 1.0 if x > 0 else -1.0 if x < 0 else 0.0


_SERVO_LTI_CACHE: dict[tuple, dict] = {}


class _ServoAxis:
    """One servo axis of a bank: the cascade of _Bank.step (PID position loop at the control
    period, PI current loop over the sub-steps; the unsaturated period as one exact linear map),
    in floats. ``run`` covers a whole trajectory with the closed loop's LTI map where nothing
    saturates (checked per period) and the exact step where something does."""

    BLOCK = 16  # periods per block of the linear map
    WINDOW_BLOCKS = 32  # blocks per window at most (grows from one while nothing saturates);
    #   with these sizes every BLAS call stays below OpenBLAS's threading threshold, which on a
    #   shared machine costs more than it saves

    def __init__(self, bank: "_Bank", a: int):
        g = bank.gains
        self.ns, self.nu, self.N = bank.ns, bank.nu, bank.substeps
        self.dt, self.h = bank.dt, bank.h
        self.following_error_m = float(bank.following_error_m[a])
        tl = lambda x: tuple(float(v) for v in x)  # noqa: E731
        self.Cv, self.Dv, self.Ct, self.Dt = tl(bank.Cv[a]), tl(bank.Dv[a]), tl(bank.Ct[a]), tl(bank.Dt[a])
        self.Ci, self.Di, self.Co, self.Do = tl(bank.Ci[a]), tl(bank.Di[a]), tl(bank.Co[a]), tl(bank.Do[a])
        self.Phi = tuple(tl(r) for r in bank.Phi[a])
        self.G1 = tuple(tl(r) for r in bank.G1[a])
        self.AN = tuple(tl(r) for r in bank.AN[a])
        self.BN = tuple(tl(r) for r in bank.BN[a])
        self.VKL = tuple(tl(np.concatenate([bank.VK[a, j], bank.VL[a, j]])) for j in range(self.N))
        self.dj = bank.drive_j[a]
        self.cj = tuple(j for (ax, j) in bank.coul_j if ax == a)
        self.fc = float(bank.coul_mag[a])
        self.kp, self.kd, self.ki, self.ff = (float(g[k][a]) for k in ("kp", "kd", "ki", "ff"))
        self.kpi, self.kii, self.ke = (float(g[k][a]) for k in ("kpi", "kii", "ke"))
        self.c = tl(bank.ff_rows[a])
        self.Ir, self.Vs = float(bank.i_rated[a]), float(bank.v_supply[a])
        self._lti = None
        # the unsaturated period on zw = (s, i_int, i_ref, u) as one matrix: the sub-steps'
        # voltages (N rows), then (s, i_int) after the period, then velocity, torque, current
        ns, nzw, N = self.ns, self.ns + 2 + self.nu, self.N
        Vr = np.array(self.VKL)
        Z = np.concatenate([bank.AN[a], bank.BN[a]], axis=1)
        U = np.zeros((self.nu, nzw))  # u after the period: the drive holds the last voltage
        for j in range(self.nu):
            U[j] = Vr[-1] if j == self.dj else np.eye(nzw)[ns + 2 + j]
        outs = [np.array(C) @ Z[:ns] + np.array(D) @ U for C, D in ((self.Cv, self.Dv), (self.Ct, self.Dt),
                                                                   (self.Ci, self.Di))]
        self.M = np.concatenate([Vr, Z, np.array(outs)])
        self._out = None

    # state: s (ns), u (nu), ii (current integral), I (position integral), pt, pv, fault
    def load(self, bank: "_Bank", a: int) -> None:
        self.s, self.u = bank.s[a].tolist(), bank.u[a].tolist()
        self.ii, self.I = float(bank.i_integral[a]), float(bank.integral[a])
        self.pt, self.pv = float(bank.prev_target[a]), float(bank.prev_vref[a])
        self.fault = bool(bank.fault[a])
        self._out = None

    def outputs(self) -> tuple[float, float, float, float]:
        s, u = self.s, self.u
        if self._out is not None:  # the fast period's outputs, from the same matrix product
            return (s[-1], *self._out)
        return (s[-1], _dot(self.Cv, s) + _dot(self.Dv, u), _dot(self.Ct, s) + _dot(self.Dt, u),
                _dot(self.Ci, s) + _dot(self.Di, u))

    def step(self, T: float) -> None:
        s, u, dt = self.s, self.u, self.dt
        v = _dot(self.Cv, s) + _dot(self.Dv, u)
        for j in self.cj:
            u[j] = self.fc * _sgn(v)
        vref = (T - self.pt) / dt
        aref = (vref - self.pv) / dt
        err = T - s[-1]
        self.I += err * dt
        c = self.c
        iff = c[0] * vref + c[1] * aref + c[2] + c[3] * _sgn(vref)
        iref = self.kp * err + self.kd * (vref - v) + self.ki * self.I + self.ff * iff
        isat = min(max(iref, -self.Ir), self.Ir)
        if iref != isat:
            self.I -= err * dt  # anti-windup: hold it
        N, ns = self.N, self.ns
        y = (self.M @ (s + [self.ii, isat] + u)).tolist()  # one small product (numpy's call
        #   cost is below that of ~100 Python multiply-adds)
        Vj = y[:N]
        Vs = self.Vs
        if max(Vj) <= Vs and min(Vj) >= -Vs:  # no saturation inside the period: one linear map
            self.s, self.ii = y[N:N + ns], y[N + ns]
            u[self.dj] = Vj[-1]
            self._out = y[N + ns + 1:]
        else:
            self._out = None
            h, Phi, G1 = self.h, self.Phi, self.G1
            for _ in range(self.N):
                ei = isat - (_dot(self.Ci, s) + _dot(self.Di, u))
                om = _dot(self.Co, s) + _dot(self.Do, u)
                self.ii += ei * h
                V = self.kpi * ei + self.kii * self.ii + self.ke * om
                Vsat = min(max(V, -Vs), Vs)
                if V != Vsat:
                    self.ii -= ei * h
                u[self.dj] = Vsat
                if self.cj:
                    sg = self.fc * _sgn(_dot(self.Cv, s) + _dot(self.Dv, u))
                    for j in self.cj:
                        u[j] = sg
                s = [_dot(p, s) + _dot(g_, u) for p, g_ in zip(Phi, G1)]
            self.s = s
        self.pv, self.pt = vref, T
        self.fault = self.fault or abs(T - self.s[-1]) > self.following_error_m

    # -- whole trajectories ----------------------------------------------------------------
    # X = (s, ii, I, pt, pv, u); one unsaturated period is X+ = A X + B r with
    # r = (target, 1, sign(target - pt), sign(q') assumed for Coulomb), and the checks
    # (i_ref, V at each sub-step, q' at the period's start) are C X + D r.

    def _pack(self) -> np.ndarray:
        return np.array(self.s + [self.ii, self.I, self.pt, self.pv] + self.u)

    def _unpack(self, X: np.ndarray) -> None:
        ns = self.ns
        x = X.tolist()
        self.s, self.ii, self.I, self.pt, self.pv, self.u = (x[:ns], x[ns], x[ns + 1], x[ns + 2], x[ns + 3],
                                                             x[ns + 4:])
        self._out = None

    def _linear_step(self, X: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``step`` without clipping, with the signs given: (X+, checks). Linear in (X, r)."""
        self._unpack(X)
        T, one, sv, sq = r.tolist()
        s, u, dt, c = self.s, self.u, self.dt, self.c
        v = _dot(self.Cv, s) + _dot(self.Dv, u)
        for j in self.cj:
            u[j] = self.fc * sq
        vref = (T - self.pt) / dt
        aref = (vref - self.pv) / dt
        err = T - s[-1]
        self.I += err * dt
        iref = (self.kp * err + self.kd * (vref - v) + self.ki * self.I
                + self.ff * (c[0] * vref + c[1] * aref + c[2] * one + c[3] * sv))
        zw = s + [self.ii, iref] + u
        Vj = [_dot(rw, zw) for rw in self.VKL]
        z = [_dot(rw, zw[:self.ns + 1]) + _dot(b, zw[self.ns + 1:]) for rw, b in zip(self.AN, self.BN)]
        self.s, self.ii = z[:-1], z[-1]
        u[self.dj] = Vj[-1]
        self.pv, self.pt = vref, T
        return self._pack(), np.array([iref, v] + Vj)

    def _key(self) -> tuple:
        """Everything the linear period depends on (all floats and tuples: the cache key)."""
        return (self.ns, self.nu, self.N, self.dt, self.h, self.Cv, self.Dv, self.Ct, self.Dt, self.Ci,
                self.Di, self.Co, self.Do, self.Phi, self.G1, self.AN, self.BN, self.VKL, self.dj, self.cj,
                self.fc, self.kp, self.kd, self.ki, self.ff, self.kpi, self.kii, self.ke, self.c, self.Ir,
                self.Vs, self.BLOCK)

    def _build_lti(self) -> None:
        """The period's matrices from unit vectors, then the block map: for a block of BLOCK
        periods from state X0 with targets T_m and target-direction signs S_m,
        y = Mx X0 + MT T + MS S + M1 + sign(q') Mq holds the block's last state, every
        period's checks and every period's outputs (position, velocity, torque, current)."""
        saved = (list(self.s), list(self.u), self.ii, self.I, self.pt, self.pv, self.fault)
        nX, nr = self.ns + 4 + self.nu, 4
        cols = [self._linear_step(e, np.zeros(nr)) for e in np.eye(nX)]
        A, C = np.array([x for x, _ in cols]).T, np.array([k for _, k in cols]).T
        cols = [self._linear_step(np.zeros(nX), e) for e in np.eye(nr)]
        B, D = np.array([x for x, _ in cols]).T, np.array([k for _, k in cols]).T
        self.s, self.u, self.ii, self.I, self.pt, self.pv, self.fault = saved
        ns, nb, nc = self.ns, self.BLOCK, C.shape[0]
        Yo = np.zeros((4, nX))  # outputs on X: position, velocity, torque, current
        Yo[0, ns - 1] = 1.0
        for k, (cs, cu) in enumerate(((self.Cv, self.Dv), (self.Ct, self.Dt), (self.Ci, self.Di)), start=1):
            Yo[k, :ns], Yo[k, ns + 4:] = cs, cu
        # X_m = Xx X0 + Xr r (r = the block's inputs, period-major), propagated period by period
        Xx, Xr = np.eye(nX), np.zeros((nX, nb * nr))
        chk, out = [], []
        for m in range(nb):
            Em = np.zeros((nr, nb * nr))
            Em[:, m * nr:(m + 1) * nr] = np.eye(nr)
            chk.append((C @ Xx, C @ Xr + D @ Em))
            Xx, Xr = A @ Xx, A @ Xr + B @ Em
            out.append((Yo @ Xx, Yo @ Xr))
        Mx = np.concatenate([Xx] + [c[0] for c in chk] + [o[0] for o in out])
        Mr = np.concatenate([Xr] + [c[1] for c in chk] + [o[1] for o in out]).reshape(-1, nb, nr)
        self._lti = dict(Mx=Mx, MT=np.ascontiguousarray(Mr[:, :, 0]), M1=Mr[:, :, 1].sum(axis=1),
                         MS=np.ascontiguousarray(Mr[:, :, 2]), Mq=Mr[:, :, 3].sum(axis=1), nX=nX, nc=nc)

    def run(self, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Step through ``targets`` (n,): returns outputs (n, 4) (position, velocity, torque,
        current) after each period and the fault flags (n,). Windows of blocks run on the
        closed loop's linear map; where a period's checks fail (the current reference or a
        sub-step's voltage at its limit, or q' changing sign under Coulomb friction) the
        periods from the start of that block through the failing one run the exact step."""
        if self._lti is None:
            key = self._key()
            self._lti = _SERVO_LTI_CACHE.get(key)
            if self._lti is None:
                self._build_lti()
                if len(_SERVO_LTI_CACHE) >= 64:
                    _SERVO_LTI_CACHE.pop(next(iter(_SERVO_LTI_CACHE)))
                _SERVO_LTI_CACHE[key] = self._lti
        L = self._lti
        n = len(targets)
        nX, nc, nb = L["nX"], L["nc"], self.BLOCK
        Y = np.empty((n, 4))
        F = np.empty(n, dtype=bool)
        targets = np.asarray(targets, dtype=float)
        S = np.sign(targets - np.concatenate([[self.pt], targets[:-1]]))
        k, nblk_next = 0, 1
        coulomb = bool(self.cj)
        Mx = L["Mx"]
        while k < n:
            nblk = min(nblk_next, -(-(n - k) // nb))
            w = min(nblk * nb, n - k)
            RT, RS = np.zeros((nblk, nb)), np.zeros((nblk, nb))
            RT.reshape(-1)[:w], RS.reshape(-1)[:w] = targets[k:k + w], S[k:k + w]
            sq = _sgn(_dot(self.Cv, self.s) + _dot(self.Dv, self.u))
            forced = RT @ L["MT"].T + RS @ L["MS"].T + (L["M1"] + sq * L["Mq"])
            x = self._pack()
            starts = []
            for b in range(nblk):
                starts.append(x)
                forced[b] += Mx @ x
                x = forced[b, :nX]
            chk = forced[:, nX:nX + nb * nc].reshape(nblk * nb, nc)[:w]
            bad = (np.abs(chk[:, 0]) > self.Ir) | (np.abs(chk[:, 2:]) > self.Vs).any(axis=1)
            if coulomb:
                bad |= np.sign(chk[:, 1]) != sq
            j = int(np.argmax(bad)) if bad.any() else w
            ok = j if j == w else j - j % nb  # periods taken from the map: whole blocks
            if ok:
                Y[k:k + ok] = forced[:, nX + nb * nc:].reshape(nblk * nb, 4)[:ok]
                pos_err = np.abs(targets[k:k + ok] - Y[k:k + ok, 0]) > self.following_error_m
                F[k:k + ok] = np.logical_or.accumulate(pos_err) | self.fault
                self.fault = bool(F[k + ok - 1])
            self._unpack(x if ok == w else starts[ok // nb])
            for i in range(k + ok, k + j + 1 if j < w else k + ok):  # the exact steps
                self.step(float(targets[i]))
                Y[i] = self.outputs()
                F[i] = self.fault
            k += j + 1 if j < w else w
            nblk_next = 1 if j < w else min(2 * nblk, self.WINDOW_BLOCKS)
        return Y, F


class _StepperAxis:
    """One stepper axis of a bank, in floats: per sub-step the driver current
    i = I(omega) sin(N_r (theta_cmd - theta)) - damping K_m omega / R_w (the detent torque
    K_m I(omega) sin(...) through the graph's GY) and the Coulomb sign are held over an exact ZOH
    sub-step of the 2-state model (rotor momentum, carriage position)."""

    def __init__(self, bank: "_Bank", a: int):
        if bank.ns != 2:
            raise ValueError("the stepper model has two states (rotor momentum, carriage position)")
        mo = bank.motors[a]
        self.r, self.Nr = float(bank.r[a]), float(bank.Nr[a])
        self.mu, self.spc = float(bank.micro[a]), float(bank.steps_per_cycle[a])
        self.Rw, self.Lw, self.Km = mo.winding_resistance_ohm, mo.winding_inductance_H, mo.torque_constant_Nm_A
        self.Vs, self.Ir = mo.supply_voltage_V, mo.rated_current_A
        Rw, Km, Vs, Ir, X = self.Rw, self.Km, self.Vs, self.Ir, self.Nr * self.Lw * self.Ir
        # below this speed the envelope's current is >= I_r (the formula is decreasing in omega),
        # so min(..., I_r) = I_r exactly: the square root is skipped there (margin 1e-9)
        qa, qb, qc = Km * Km + X * X, 2 * Rw * Ir * Km, (Rw * Ir) ** 2 - Vs * Vs
        self.w_cap = (0.0 if qc >= 0 else (-qb + math.sqrt(qb * qb - 4 * qa * qc)) / (2 * qa)) * (1 - 1e-9)
        self.damp = mo.driver_damping * Km / Rw
        self.N = bank.substeps
        dj = bank.drive_j[a]
        cj = [j for (ax, j) in bank.coul_j if ax == a]
        self.dj, self.cj = dj, cj
        self.fc = float(bank.coul_mag[a]) if cj else 0.0
        Phi, G1, uc = bank.Phi[a], bank.G1[a], bank.u_const[a]
        col_sum = lambda M, i, js: float(sum(M[i, j] for j in js))  # noqa: E731
        self.P = (float(Phi[0, 0]), float(Phi[0, 1]), float(Phi[1, 0]), float(Phi[1, 1]))
        self.gi = (float(G1[0, dj]), float(G1[1, dj]))
        self.gk = (float(G1[0] @ uc), float(G1[1] @ uc))  # the constant inputs (gravity)
        self.gcl = (col_sum(G1, 0, cj), col_sum(G1, 1, cj))  # Coulomb
        Dv = bank.Dv[a]
        self.cv = (float(bank.Cv[a, 0]), float(bank.Cv[a, 1]), float(Dv[dj]), float(Dv @ uc),
                   float(sum(Dv[j] for j in cj)))
        self.rigid = (self.cv[1:] == (0.0, 0.0, 0.0, 0.0) and self.P[1] == 0.0 and self.P[3] == 1.0)
        self._rigid = self._rigid_constants()
        self.out_rows = [(tuple(float(x) for x in C[a]), float(D[a, dj]), float(D[a] @ uc),
                          float(sum(D[a, j] for j in cj)))
                         for C, D in ((bank.Cv, bank.Dv), (bank.Ct, bank.Dt), (bank.Ci, bank.Di))]

    def load(self, bank: "_Bank", a: int) -> None:
        self.s0, self.s1 = (float(x) for x in bank.s[a])
        self.ui = float(bank.u[a, self.dj])
        self.uc = float(bank.u[a, self.cj[0]]) if self.cj else 0.0
        self.th0, self.th = float(bank.theta0[a]), float(bank.theta_cmd[a])
        self.lost, self.fault = 0, False

    def outputs(self) -> tuple[float, float, float, float]:
        s0, s1, ui, uc = self.s0, self.s1, self.ui, self.uc
        return (s1,) + tuple(C[0] * s0 + C[1] * s1 + di * ui + dk + dc * uc for C, di, dk, dc in self.out_rows)

    def quantise(self, target):
        """The field angle for a target position (microstep-quantised), floats or arrays."""
        if isinstance(target, float):
            return round((target / self.r - self.th0) / self.mu) * self.mu + self.th0
        return np.round((np.asarray(target) / self.r - self.th0) / self.mu) * self.mu + self.th0

    def substep_angles(self, th_new) -> list[float] | memoryview:
        """N_r times the field angle at each sub-step of each period (flat, period-major): the
        angle ramps from the previous command to ``th_new`` (per period), microstep-quantised.
        One flat list, not a list per period: thousands of live lists would set off the
        garbage collector's full passes inside the loop."""
        fr = [j / self.N for j in range(1, self.N + 1)]
        mu, th0, Nr = self.mu, self.th0, self.Nr
        if isinstance(th_new, float):  # one period (AxisSimulator.step): floats
            to = self.th
            if th_new == to:  # holding: every sub-step at the commanded angle (as computed below)
                return [Nr * to] * self.N
            return [Nr * (round((to + (th_new - to) * f - th0) / mu) * mu + th0) for f in fr]
        th_new = np.asarray(th_new, dtype=float)
        th_old = np.concatenate([[self.th], th_new[:-1]])
        sub = th_old[:, None] + (th_new - th_old)[:, None] * np.array(fr)
        # a memoryview: iterating it makes each float as the loop reaches it (no 20k-float list)
        return memoryview(np.ascontiguousarray(Nr * (np.round((sub - th0) / mu) * mu + th0)).reshape(-1))

    def _rigid_constants(self) -> tuple:
        """The sub-step of the usual structure (velocity = cv0 p, the position integrates it, no
        Coulomb) at the rated current (below w_cap), linear in (s0, sin(angle)):
        s0' = (p00 - gi0 damp cw) s0 + gi0 I_r sin + gk0, likewise s1, carried as the
        electrical angle z = N_r s1 / r (saves a product per sub-step); cw = cv0 / r."""
        p00, _, p10, _ = self.P
        gi0, gi1 = self.gi
        gk0, gk1 = self.gk
        kq, cw, damp, Ir = self.Nr / self.r, self.cv[0] / self.r, self.damp, self.Ir
        q00, h0 = p00 - gi0 * damp * cw, gi0 * Ir
        c10, c1, ck1 = kq * (p10 - gi1 * damp * cw), kq * gi1 * Ir, kq * gk1
        lo, hi = (-self.w_cap / abs(cw), self.w_cap / abs(cw)) if cw else (-math.inf, math.inf)
        # a period starting with |s0| < safe stays below w_cap at every sub-step (|q00| <= 1 and
        # |sin| <= 1: s0 moves by at most |h0| + |gk0| a sub-step), so it needs no check
        safe = (hi - self.N * (abs(h0) + abs(gk0))) * (1 - 1e-9) if abs(q00) <= 1.0 else -math.inf
        return kq, cw, q00, h0, gk0, c10, c1, ck1, lo, hi, safe, gk0 != 0.0 or ck1 != 0.0

    def _above_cap(self, a: float, s0: float, z: float) -> tuple[float, float, float]:
        """A sub-step of the rigid loop above w_cap: the envelope's current (below I_r)."""
        kq, cw = self.Nr / self.r, self.cv[0] / self.r
        om = cw * s0
        w = om if om >= 0.0 else -om
        X = self.Nr * self.Lw * w
        aa = self.Rw * self.Rw + X * X
        bh = self.Rw * self.Km * w
        c = (self.Km * w) ** 2 - self.Vs * self.Vs
        imax = min(max((-bh + math.sqrt(max(bh * bh - aa * c, 0.0))) / aa, 0.0), self.Ir)
        ui = imax * math.sin(a - z) - self.damp * om
        p00, _, p10, _ = self.P
        return (p00 * s0 + self.gi[0] * ui + self.gk[0], z + kq * (p10 * s0 + self.gi[1] * ui + self.gk[1]), ui)

    def run_angles(self, th_new, record: bool = False):
        """Advance one control period per commanded field angle (a float: one period, or an
        array); with ``record`` the state (s0, s1, ui, uc) after each period, as lists."""
        s0, s1, ui, uc = self.s0, self.s1, self.ui, self.uc
        rec0, rec1, reci, recc = [], [], [], []
        ang = self.substep_angles(th_new)
        N = self.N
        if self.rigid and not self.cj:
            kq, cw, q00, h0, gk0, c10, c1, ck1, lo, hi, safe, gravity = self._rigid
            sin, above_cap = math.sin, self._above_cap
            z = kq * s1
            t = None
            for k in range(0, len(ang), N):
                if -safe < s0 < safe:  # no sub-step of this period can reach w_cap
                    if gravity:
                        for a in ang[k:k + N]:
                            t = sin(a - z)
                            z += c10 * s0 + c1 * t + ck1
                            s0 = q00 * s0 + h0 * t + gk0
                    else:  # the same without the constant terms (X and Y)
                        for a in ang[k:k + N]:
                            t = sin(a - z)
                            z += c10 * s0 + c1 * t
                            s0 = q00 * s0 + h0 * t
                else:
                    for a in ang[k:k + N]:
                        if lo < s0 < hi:  # |omega| < w_cap
                            t = sin(a - z)
                            z += c10 * s0 + c1 * t + ck1
                            s0 = q00 * s0 + h0 * t + gk0
                        else:
                            s0, z, ui = above_cap(a, s0, z)
                            t = None
                if t is not None:  # the current held over the period's last sub-step
                    ui = self.Ir * t - self.damp * cw * ((s0 - h0 * t - gk0) / q00)
                if record:
                    rec0.append(s0)
                    rec1.append(z)
                    reci.append(ui)
            s1 = z / kq
            if record:
                rec1 = (np.array(rec1) / kq).tolist()
                recc = [uc] * len(rec0)
        else:
            r, Nr = self.r, self.Nr
            Rw, Lw, Km, Vs, Ir, w_cap, damp = self.Rw, self.Lw, self.Km, self.Vs, self.Ir, self.w_cap, self.damp
            Rw2, RwKm, Vs2, NrLw = Rw * Rw, Rw * Km, Vs * Vs, Nr * Lw
            p00, p01, p10, p11 = self.P
            gi0, gi1 = self.gi
            gk0, gk1 = self.gk
            gc0, gc1 = self.gcl
            cv0, cv1, dvi, dvk, dvc = self.cv
            fc, kq = self.fc, Nr / r
            coulomb = bool(self.cj)
            sqrt, sin = math.sqrt, math.sin
            for k in range(0, len(ang), N):
                for a in ang[k:k + N]:
                    vel = cv0 * s0 + cv1 * s1 + dvi * ui + dvk + dvc * uc
                    w = abs(vel / r)
                    if w < w_cap:
                        imax = Ir
                    else:
                        X = NrLw * w
                        aa = Rw2 + X * X
                        bh = RwKm * w
                        c = (Km * w) ** 2 - Vs2
                        imax = min(max((-bh + sqrt(max(bh * bh - aa * c, 0.0))) / aa, 0.0), Ir)
                    ui = imax * sin(a - kq * s1) - damp * vel / r
                    if coulomb:
                        uc = fc * (1.0 if vel > 0 else -1.0 if vel < 0 else 0.0)
                    s0, s1 = (p00 * s0 + p01 * s1 + gi0 * ui + gc0 * uc + gk0,
                              p10 * s0 + p11 * s1 + gi1 * ui + gc1 * uc + gk1)
                if record:
                    rec0.append(s0)
                    rec1.append(s1)
                    reci.append(ui)
                    recc.append(uc)
        self.s0, self.s1, self.ui, self.uc = s0, s1, ui, uc
        th_last = th_new if isinstance(th_new, float) else float(th_new[-1])
        self.th = th_last
        slip = round(self.Nr * (th_last - s1 / self.r) / (2 * math.pi))
        self.lost = int(slip * self.spc)
        self.fault = self.lost != 0
        return (rec0, rec1, reci, recc) if record else None

    def run(self, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Outputs (n, 4) after each period, lost steps (n,) and faults (n,)."""
        th = self.quantise(targets)
        s0, s1, ui, uc = (np.array(x) for x in self.run_angles(th, record=True))
        Y = np.empty((len(targets), 4))
        Y[:, 0] = s1
        for k, (C, di, dk, dc) in enumerate(self.out_rows, start=1):
            Y[:, k] = C[0] * s0 + C[1] * s1 + di * ui + dk + dc * uc
        slip = np.round(self.Nr * (th - s1 / self.r) / (2 * math.pi))
        lost = (slip * self.spc).astype(int)
        return Y, lost, lost != 0


class AxisSimulator:
    """One simulated axis, stepped per control period (for a simulated CAN drive).

    ``motor_model``: "servo" (DC motor, PID position loop on the voltage, with feedforward from the
    target's differences), "stepper" (open loop; loses steps past its pull-out torque) or
    "force" (the paper's mechanical axis driven by a force, ``step(target, force)``).
    ``step(target_position_m) -> StepResult``; torque_Nm is the motor torque (force for "force").
    """

    def __init__(self, machine: Machine, axis_index: int, motor_model: str = "servo", dt: float = 1e-3,
                 gains: dict | None = None, substeps: int | None = None, position_m: float = 0.0):
        self.bank = _Bank(machine, [axis_index], motor_model, dt, gains, substeps)
        self.axis_index = axis_index
        self.dt = dt
        self.kernel = {"servo": _ServoAxis, "stepper": _StepperAxis}.get(motor_model, lambda b, a: None)(self.bank, 0)
        self.reset(position_m)

    def reset(self, position_m: float = 0.0) -> None:
        self.bank.reset(np.array([position_m]))
        if self.kernel is not None:
            self.kernel.load(self.bank, 0)

    def step(self, target_position_m: float, force_N: float | None = None) -> StepResult:
        kn = self.kernel
        if kn is None:
            r = self.bank.step(np.array([target_position_m]), None if force_N is None else np.array([force_N]))
            return StepResult(float(r["position_m"][0]), float(r["velocity_m_s"][0]), float(r["torque_Nm"][0]),
                              float(r["current_A"][0]), bool(r["fault"][0]), int(r["lost_steps"][0]))
        if isinstance(kn, _ServoAxis):
            kn.step(float(target_position_m))
            return StepResult(*kn.outputs(), kn.fault, 0)
        kn.run_angles(kn.quantise(float(target_position_m)))
        return StepResult(*kn.outputs(), kn.fault, kn.lost)


@dataclass
class SimResult:
    t: np.ndarray
    q: np.ndarray  # (n, 3) m
    qd: np.ndarray
    torque_Nm: np.ndarray
    current_A: np.ndarray
    lost_steps: np.ndarray  # (n, 3) int
    fault: np.ndarray  # (n, 3) bool


def simulate(machine: Machine, t, q_target, motor_model: str = "servo", gains: dict | None = None,
             substeps: int | None = None) -> SimResult:
    """Whole-trajectory direct simulation of the three axes following ``q_target`` (n, 3) sampled
    at the uniform times ``t``; the first sample is the start position. The axes are independent:
    each runs its own kernel over the whole trajectory (servo: the closed loop's exact linear map
    in blocks, the exact nonlinear step where a limit is reached; stepper: the sub-step loop in
    floats)."""
    t = np.asarray(t, dtype=float)
    qt = _as_n3(q_target, "q_target", len(t))
    dt = float(t[1] - t[0])
    bank = _Bank(machine, [0, 1, 2], motor_model, dt, gains, substeps)
    bank.reset(qt[0])
    n = len(t)
    out = {k: np.zeros((n, 3)) for k in ("q", "qd", "torque_Nm", "current_A")}
    lost = np.zeros((n, 3), dtype=int)
    fault = np.zeros((n, 3), dtype=bool)
    out["q"][0] = qt[0]
    if motor_model in ("servo", "stepper") and n > 1:
        def run_axis(a: int):
            kn = (_ServoAxis if motor_model == "servo" else _StepperAxis)(bank, a)
            kn.load(bank, a)
            if motor_model == "servo":
                Y, F = kn.run(qt[1:, a])
                return Y, None, F
            return kn.run(qt[1:, a])

        for a in range(3):  # the axes are independent
            Y, L, F = run_axis(a)
            if L is not None:
                lost[1:, a] = L
            for c, key in enumerate(("q", "qd", "torque_Nm", "current_A")):
                out[key][1:, a] = Y[:, c]
            fault[1:, a] = F
    else:
        for k in range(1, n):
            r = bank.step(qt[k])
            out["q"][k], out["qd"][k] = r["position_m"], r["velocity_m_s"]
            out["torque_Nm"][k], out["current_A"][k] = r["torque_Nm"], r["current_A"]
            lost[k], fault[k] = r["lost_steps"], r["fault"]
    return SimResult(t, out["q"], out["qd"], out["torque_Nm"], out["current_A"], lost, fault)


# ------------------------------------------------------------------------------------------------
# Feasibility and limits for the planner


@dataclass
class Feasibility:
    """Required against available torque per sample: ok when |tau| <= margin * T_avail(omega)."""

    margin: float
    required_Nm: np.ndarray  # (n, 3)
    available_Nm: np.ndarray  # (n, 3)
    ratio: np.ndarray  # (n, 3) |required| / (margin * available); > 1 is infeasible
    infeasible_samples: np.ndarray  # sample indices
    infeasible_moves: np.ndarray  # move indices (when a move index per sample was given)

    @property
    def ok(self) -> bool:
        return self.infeasible_samples.size == 0

    def summary(self) -> list[dict]:
        worst = self.ratio.max(axis=0) if self.ratio.size else np.zeros(3)
        return [dict(axis=AXIS_NAMES[k], worst_ratio=float(worst[k]),
                     infeasible_samples=int((self.ratio[:, k] > 1).sum())) for k in range(3)]


def check_feasibility(machine: Machine, loads: Loads, move_index=None, margin: float = DEFAULT_MARGIN) -> Feasibility:
    """The verdict (never an exception for an infeasible plan)."""
    if not loads.motors:
        raise ValueError("feasibility needs loads computed with motors")
    if not 0 < margin <= 1:
        raise InputError(f"margin = {margin}: must be in (0, 1]")
    avail = np.empty_like(loads.torque_Nm)
    for k in range(3):
        avail[:, k] = available_torque(machine.axes[k].motor, loads.omega_rad_s[:, k])
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.abs(loads.torque_Nm) / (margin * avail)
    ratio = np.where(np.isnan(ratio), 0.0, ratio)
    bad = np.nonzero((ratio > 1.0).any(axis=1))[0]
    moves = np.zeros(0, dtype=int)
    if move_index is not None:
        mi = np.asarray(move_index)
        moves = np.unique(mi[bad]).astype(int)
    return Feasibility(margin, loads.torque_Nm, avail, ratio, bad, moves)


def motor_accel_limit(machine: Machine, axis: int, speed_m_s, margin: float = DEFAULT_MARGIN) -> np.ndarray:
    """The largest acceleration (m/s^2, >= 0) axis ``axis`` can give at speed ``speed_m_s``
    (vectorised): a <= (margin T_avail(omega) - |tau_v v| - |tau_G| - |tau_c|) / tau_a, the torque
    row of the graph (tau = tau_a q'' + tau_v q' + tau_G + tau_c sign q'); in force terms
    a <= (F_available - V q' - G) / M_eq with M_eq = M + J / r^2."""
    ad = axis_dynamics(machine, axis, True)
    row = ad.rows["torque"]
    v = np.abs(np.asarray(speed_m_s, dtype=float))
    T = available_torque(machine.axes[axis].motor, v / ad.r)
    # accelerating, the motor drives: the carriage's share r F of the torque row grows by
    # 1 / eta (transmission_factor); the rotor's own J and b terms do not
    lossy = 1.0 / machine.axes[axis].transmission.efficiency - 1.0
    tau_v = _coef(row, 1) + lossy * ad.r * ad.V
    tau_a = _coef(row, 2) + lossy * ad.r * ad.M
    need = np.abs(tau_v) * v + (abs(ad.const(row)) + abs(ad.coulomb_coef(row))) * (1.0 + lossy)
    return np.maximum((margin * T - need) / tau_a, 0.0)


def motor_top_speed(machine: Machine, axis: int, margin: float = DEFAULT_MARGIN) -> float:
    """The speed (m/s) where the available acceleration falls to zero (bisection)."""
    lo, hi = 0.0, 1.0
    while motor_accel_limit(machine, axis, hi, margin) > 0 and hi < 1e3:
        hi *= 2
    if motor_accel_limit(machine, axis, 0.0, margin) <= 0:
        return 0.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if motor_accel_limit(machine, axis, mid, margin) > 0:
            lo = mid
        else:
            hi = mid
    return lo


def axis_limits_from_motors(machine: Machine, margin: float = DEFAULT_MARGIN,
                            speed_fraction: float = 0.8) -> list[tuple[float, float]]:
    """Conservative constant limits per axis (v_max m/s, a_max m/s^2): v_max = min(configured,
    speed_fraction x the motor's top speed); a_max = the motor limit at v_max, so any
    acceleration up to a_max is feasible at every speed up to v_max."""
    out = []
    for k, ax in enumerate(machine.axes):
        v = min(ax.v_max_mm_s / 1000.0, speed_fraction * motor_top_speed(machine, k, margin))
        out.append((v, float(motor_accel_limit(machine, k, v, margin))))
    return out


def path_limits_from_motors(machine: Machine, direction, peak_speed_m_s, margin: float = DEFAULT_MARGIN):
    """Per move: the largest path acceleration the motors allow at the move's peak path speed,
    and the largest path speed (where some acceleration is left), for unit ``direction`` (n, 3)
    and path speeds (n,). Returns (a_max (n,), v_max (n,)) in m/s^2 and m/s."""
    u = np.abs(_as_n3(direction, "direction"))
    vp = np.asarray(peak_speed_m_s, dtype=float) * np.ones(len(u))
    a = np.full(len(u), np.inf)
    vmax = np.full(len(u), np.inf)
    for k in range(3):
        on = u[:, k] > 1e-12
        if not on.any():
            continue
        ak = motor_accel_limit(machine, k, vp[on] * u[on, k], margin)
        a[on] = np.minimum(a[on], ak / u[on, k])
        vt = motor_top_speed(machine, k, margin)
        vmax[on] = np.minimum(vmax[on], vt / u[on, k])
    return a, vmax
