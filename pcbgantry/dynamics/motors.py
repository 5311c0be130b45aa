"""Motor torque envelopes (design.md section 3), vectorised over speed.

Stepper (current-driven, chopper driver at supply V_s): the largest phase current at rotor speed
omega satisfies (R I + K_m omega)^2 + (N_r omega L I)^2 <= V_s^2, capped at the rated current I_r;
the pull-out torque is T_po(omega) = K_m I(omega).

DC servo: the current the supply can push against the back emf, (V_s - k_e |omega|) / R, capped at
the rated current: T(omega) = k_t min(I_r, max(0, (V_s - k_e |omega|) / R)). (k_e = k_t in SI.)
"""

from __future__ import annotations

import numpy as np

from ..machine import Motor


def stepper_current_limit(motor: Motor, omega_rad_s) -> np.ndarray:
    """Largest phase current (A) at speed omega: root of the envelope quadratic, capped at I_r."""
    w = np.abs(np.asarray(omega_rad_s, dtype=float))
    Rw, L, K, Vs = (motor.winding_resistance_ohm, motor.winding_inductance_H,
                    motor.torque_constant_Nm_A, motor.supply_voltage_V)
    X = motor.rotor_teeth * w * L  # winding reactance at the electrical frequency N_r omega
    a = Rw * Rw + X * X
    bh = Rw * K * w  # half the linear coefficient
    c = K * K * w * w - Vs * Vs
    disc = np.maximum(bh * bh - a * c, 0.0)
    current = (-bh + np.sqrt(disc)) / a
    return np.clip(current, 0.0, motor.rated_current_A)


def stepper_pullout_torque(motor: Motor, omega_rad_s) -> np.ndarray:
    """T_po(omega) = K_m I(omega) (N m)."""
    return motor.torque_constant_Nm_A * stepper_current_limit(motor, omega_rad_s)


def servo_current_limit(motor: Motor, omega_rad_s) -> np.ndarray:
    w = np.abs(np.asarray(omega_rad_s, dtype=float))
    i = (motor.supply_voltage_V - motor.torque_constant_Nm_A * w) / motor.winding_resistance_ohm
    return np.clip(i, 0.0, motor.rated_current_A)


def available_torque(motor: Motor, omega_rad_s) -> np.ndarray:
    """The torque the motor can give at speed omega (N m), by motor kind."""
    if motor.kind == "stepper":
        return stepper_pullout_torque(motor, omega_rad_s)
    return motor.torque_constant_Nm_A * servo_current_limit(motor, omega_rad_s)
