"""The vectorised direct-dynamics reference: a bank of axes of one motor model stepped together
(a PID position loop with a PI current loop for the servo; the open-loop stepper that loses steps
when its load asks more than the pull-out torque; the force-driven mechanical axis). The float
kernels (kernels.py) are built from a bank and run the same steps per axis."""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from ..errors import InputError
from ..machine import Machine
from .gantry import _sym
from .model import _coef
from .motors import envelope_constants, phase_current
from .plant import _discrete_plant, initial_state, plant_model
from .validate import validate_for_dynamics

SERVO_SUBSTEPS = 10  # current-loop updates per control period (10 kHz at a 1 ms cycle)
STEPPER_SUBSTEPS = 10  # sub-steps per control period for the stepper's nonlinear torque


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
        env = envelope_constants(self.motors[a])
        Rw, Km = env[0], env[2]
        damp = self.motors[a].driver_damping * Km / Rw
        dj = self.drive_j[a]
        cj = [j for (ax, j) in self.coul_j if ax == a]
        fc = float(self.coul_mag[a])
        N = self.substeps
        sin = math.sin
        for j in range(1, N + 1):
            th = th_old + (th_new - th_old) * (j / N)
            th = round((th - th0) / mu) * mu + th0
            vel = sum(Cv[i] * s[i] for i in range(ns)) + sum(Dv[i] * u[i] for i in range(nu))
            imax = phase_current(abs(vel / r), *env)
            u[dj] = imax * sin(Nr * (th - s[-1] / r)) - damp * vel / r
            for k in cj:
                u[k] = fc * (1.0 if vel > 0 else -1.0 if vel < 0 else 0.0)
            s = [sum(Phi[i][k] * s[k] for k in range(ns)) + sum(G1[i][k] * u[k] for k in range(nu))
                 for i in range(ns)]
        self.s[a] = s
        self.u[a] = u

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
