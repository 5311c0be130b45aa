"""What the dynamics needs of a machine file, checked with the key named; array shapes."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..errors import InputError
from ..machine import Machine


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


def _as_n3(a, name: str, n: int | None = None) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3 or (n is not None and arr.shape[0] != n):
        raise ValueError(f"{name}: expected shape (n, 3), got {arr.shape}")
    return arr
