"""The per-axis direct-dynamics kernels in plain floats: the servo's cascade (with the closed
loop's exact linear map over whole trajectories) and the stepper's sub-step loop (the rotor's
nonlinear detent torque held over each exact ZOH sub-step). Built from a ``_Bank`` (bank.py)."""

from __future__ import annotations

import math
import operator
from typing import TYPE_CHECKING

import numpy as np

from .motors import envelope_constants, phase_current, stepper_rated_current_speed

if TYPE_CHECKING:
    from .bank import _Bank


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
        self.env = envelope_constants(mo)  # (R, L, K_m, V_s, I_r, N_r) for motors.phase_current
        self.Rw, self.Km, self.Ir = self.env[0], self.env[2], self.env[4]
        # below this speed the envelope's current is >= I_r (the formula is decreasing in omega),
        # so min(..., I_r) = I_r exactly: the square root is skipped there (margin 1e-9)
        self.w_cap = stepper_rated_current_speed(mo) * (1 - 1e-9)
        self.damp = mo.driver_damping * self.Km / self.Rw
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
        imax = phase_current(om if om >= 0.0 else -om, *self.env)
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
            env, Ir, w_cap, damp = self.env, self.Ir, self.w_cap, self.damp
            p00, p01, p10, p11 = self.P
            gi0, gi1 = self.gi
            gk0, gk1 = self.gk
            gc0, gc1 = self.gcl
            cv0, cv1, dvi, dvk, dvc = self.cv
            fc, kq = self.fc, Nr / r
            coulomb = bool(self.cj)
            sin = math.sin
            for k in range(0, len(ang), N):
                for a in ang[k:k + N]:
                    vel = cv0 * s0 + cv1 * s1 + dvi * ui + dvk + dvc * uc
                    w = abs(vel / r)
                    imax = Ir if w < w_cap else phase_current(w, *env)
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
