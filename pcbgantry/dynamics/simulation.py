"""Direct simulation: one axis stepped per control period (``AxisSimulator``, for a simulated
CAN drive) or three axes over a whole trajectory (``simulate``), on the kernels of kernels.py."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..machine import Machine
from .bank import _Bank
from .kernels import _ServoAxis, _StepperAxis
from .validate import _as_n3


class StepResult(NamedTuple):
    """One control period's outcome; a tuple too: (position, velocity, torque, current, fault, lost)."""

    position_m: float
    velocity_m_s: float
    torque_Nm: float
    current_A: float
    fault: bool
    lost_steps: int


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
