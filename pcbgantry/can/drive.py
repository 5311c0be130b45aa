"""Simulated CiA 402 drives: one per node, an SDO server over the EDS, PDOs, CSP on SYNC, axis dynamics.

Why not canopen's LocalNode: it does not keep PDO data and the object dictionary in step and has no
SYNC consumer, and a CSP drive is exactly "latch on RPDO, act on SYNC". So the drive here parses
the shipped EDS with ``canopen.objectdictionary.import_od`` (types, access, defaults) and does the
SDO server, PDO glue, NMT and heartbeat itself, over one python-can bus.

Entry points:

- ``DriveSimulator(bus, nodes, machine, motor_model)`` with ``.run(stop_event)`` (blocking) or
  ``.start()`` / ``.stop()`` (a thread). One receive loop serves every node of the process.
- ``run_drive_sim(bus, nodes, machine, motor_model, stop_event)``: what ``pcbgantry drive-sim``
  calls; returns when ``stop_event`` is set (the CLI sets it on SIGINT/SIGTERM).

SYNC watchdog: a drive in CSP, Operation enabled, with a communication cycle period 0x1006 set
faults (EMCY 0x8100, CiA 301 communication error; reaction by 0x6007) when no SYNC came for
``sync_timeout_periods`` periods, judged when nothing is waiting in its receive queue.

Axis dynamics sit behind one small protocol, ``AxisModel.step(target_m, dt) -> (pos_m, vel_m_s,
torque_Nm)``, built in one place, ``make_axis_model``. The direct-dynamics simulator of
``pcbgantry.dynamics`` plugs in there by name ("dynamics").
"""

from __future__ import annotations

import logging
import math
import operator
import struct
import threading
import time
from dataclasses import dataclass
from typing import Callable, Iterable, Protocol

import can
import numpy as np
from canopen import objectdictionary as cood
from scipy.linalg import expm

from ..dynamics.motors import envelope_constants, phase_current
from . import protocol as p

log = logging.getLogger(__name__)
_data_frame = p.Frame.data_frame

# ==============================================================================================
# Axis models


class AxisModel(Protocol):
    """One axis seen from the drive: the target is where the axis should be at the end of the step
    (CSP: the drive interpolates linearly from the previous target over one interpolation period)."""

    def reset(self, position_m: float) -> None:
        """At rest at ``position_m`` (called when the drive enters Operation enabled)."""

    def step(self, target_m: float, dt: float) -> tuple[float, float, float]:
        """Advance by ``dt``; return (position m, velocity m/s, motor torque N m)."""


@dataclass(frozen=True)
class AxisParams:
    """An axis reduced to what the drive's model needs, rotor inertia folded into the mass
    (the TF ties rotor and carriage rigidly: m_eq = m + J / r^2, design.md section 3)."""

    mass_kg: float  # equivalent mass at the carriage
    viscous_Ns_m: float  # carriage viscous + rotor b / r^2
    load_N: float  # constant load: m3 g on Z (Z up), 0 on X and Y
    radius_m: float  # TF modulus r, m/rad
    torque_limit_Nm: float
    motor: object  # machine.Motor (stepper envelope)

    @classmethod
    def from_machine(cls, machine, axis_index: int) -> "AxisParams":
        ax = machine.axes[axis_index]
        r = ax.transmission.radius_m
        m_eq = machine.carried_mass_kg(axis_index) + ax.motor.rotor_inertia_kg_m2 / r ** 2
        c = ax.viscous_Ns_m + ax.motor.rotor_viscous_Nm_s_rad / r ** 2
        load = machine.carried_mass_kg(axis_index) * machine.gravity_m_s2 if axis_index == 2 else 0.0
        return cls(m_eq, c, load, r, ax.motor.holding_torque_Nm, ax.motor)


class ServoAxis:
    """Mass + viscous friction + constant load under a PID position loop with velocity feedforward.

    The loop is analog-like (a drive's inner loops run far faster than the SYNC cycle), so the
    closed loop is integrated exactly with a zero-order hold on the augmented state
    [x, v, integral of error, reference, reference slope, 1] (design.md section 3: exact, one
    matrix exponential per step size). Gains put a triple pole at -2 pi bandwidth. The force is
    capped at the motor's torque limit; a saturated step holds that force (exact too).
    """

    def __init__(self, params: AxisParams, bandwidth_hz: float = 40.0):
        self.p = params
        w = 2.0 * math.pi * bandwidth_hz
        m, c = params.mass_kg, params.viscous_Ns_m
        self.kp = 3.0 * m * w * w
        self.ki = m * w ** 3
        self.kd = max(0.0, 3.0 * m * w - c)
        self.f_max = params.torque_limit_Nm / params.radius_m
        self._phi: dict[float, list[list[float]]] = {}
        self.reset(0.0)

    def reset(self, position_m: float) -> None:
        self.x = position_m
        self.v = 0.0
        self.z = 0.0
        self.r = position_m
        self.force = self.p.load_N

    def _rows(self, dt: float) -> list[list[float]]:
        rows = self._phi.get(dt)
        if rows is None:
            m, c, g = self.p.mass_kg, self.p.viscous_Ns_m, self.p.load_N
            kp, ki, kd = self.kp, self.ki, self.kd
            a = np.zeros((6, 6))
            a[0, 1] = 1.0
            # m v' = kp (r - x) + ki z + kd (w - v) + c w + g_ff - c v - g, with g_ff = g
            a[1, :] = [-kp / m, -(kd + c) / m, ki / m, kp / m, (kd + c) / m, 0.0]
            a[2, 0], a[2, 3] = -1.0, 1.0
            a[3, 4] = 1.0
            rows = expm(a * dt)[:3].tolist()
            self._phi[dt] = rows
        return rows

    def _force(self, x, v, z, r, w) -> float:
        return (self.kp * (r - x) + self.ki * z + self.kd * (w - v) + self.p.viscous_Ns_m * w
                + self.p.load_N)

    def step(self, target_m: float, dt: float) -> tuple[float, float, float]:
        x, v, z, r = self.x, self.v, self.z, self.r
        w = (target_m - r) / dt
        f0 = self._force(x, v, z, r, w)
        f_max = self.f_max
        if abs(f0) <= f_max:
            # the exact step: the first three rows of the transition matrix times the state
            # (its last column, for the constant 1, is zero: the feedforward cancels the load)
            (a0, a1, a2, a3, a4, _), (b0, b1, b2, b3, b4, _), (c0, c1, c2, c3, c4, _) = self._rows(dt)
            x, v, z = (a0 * x + a1 * v + a2 * z + a3 * r + a4 * w,
                       b0 * x + b1 * v + b2 * z + b3 * r + b4 * w,
                       c0 * x + c1 * v + c2 * z + c3 * r + c4 * w)
            self.x, self.v, self.z = x, v, z
            force = self.force = self._force(x, v, z, target_m, w)
            if abs(force) > f_max:
                force = math.copysign(f_max, force)
        else:
            # Saturated: the force is held at the limit over the step; the integral is frozen
            # (anti-windup). m v' = F - c v - g has a closed form.
            f = math.copysign(f_max, f0)
            m, c, g = self.p.mass_kg, self.p.viscous_Ns_m, self.p.load_N
            if c > 0:
                v_inf = (f - g) / c
                e = math.exp(-c * dt / m)
                x = x + v_inf * dt + (v - v_inf) * (m / c) * (1.0 - e)
                v = v_inf + (v - v_inf) * e
            else:
                acc = (f - g) / m
                x = x + v * dt + 0.5 * acc * dt * dt
                v = v + acc * dt
            self.x, self.v = x, v
            force = self.force = f
        self.r = target_m
        return x, v, force * self.p.radius_m


class StepperAxis:
    """An open-loop stepper: the rotor follows the commanded field while the torque the move asks
    for stays within the pull-out torque at that speed, and loses steps otherwise.

    Pull-out (design.md section 3, pcbgantry.dynamics.motors): the largest current at mechanical
    speed w satisfies (R I + K w)^2 + (N_r w L I)^2 <= V^2, capped at the rated current; T_po = K I.
    After a stall the rotor stands until the command slows to a crawl, then locks again on the
    field a whole number of electrical cycles (4 full steps) away: the steps are lost.
    The position reported is the rotor's (as with an encoder), so the drive's following-error
    window catches lost steps.
    """

    RESYNC_SPEED_M_S = 0.002

    def __init__(self, params: AxisParams, margin: float = 1.0):
        self.p = params
        self.margin = margin
        mot = params.motor
        mm_per_rev = params.radius_m * 2.0 * math.pi
        self.electrical_cycle_m = 4.0 * mm_per_rev / mot.full_steps_per_rev
        self._envelope = envelope_constants(mot)
        self.reset(0.0)

    def reset(self, position_m: float) -> None:
        self.r = position_m
        self.w = 0.0
        self.offset = 0.0
        self.stalled = False
        self.x = position_m
        self.lost_m = 0.0

    def pull_out_torque_Nm(self, omega: float) -> float:
        """The motor's pull-out torque at ``omega`` (rad/s): pcbgantry.dynamics.motors' envelope."""
        return self.p.motor.torque_constant_Nm_A * phase_current(abs(float(omega)), *self._envelope)

    def step(self, target_m: float, dt: float) -> tuple[float, float, float]:
        w = (target_m - self.r) / dt
        acc = (w - self.w) / dt
        force = self.p.mass_kg * acc + self.p.viscous_Ns_m * w + self.p.load_N
        torque = force * self.p.radius_m
        self.r, self.w = target_m, w
        if self.stalled:
            if abs(w) <= self.RESYNC_SPEED_M_S:
                cyc = self.electrical_cycle_m
                self.offset = round((self.x - target_m) / cyc) * cyc
                self.stalled = False
            else:
                return self.x, 0.0, 0.0
        available = self.pull_out_torque_Nm(w / self.p.radius_m) * self.margin
        if abs(torque) > available:
            self.stalled = True
            self.lost_m += abs(target_m + self.offset - self.x)
            return self.x, 0.0, math.copysign(available, torque)
        self.x = target_m + self.offset
        return self.x, w, torque


AxisModelFactory = Callable[[object, int], AxisModel]


def _servo(machine, axis_index: int) -> AxisModel:
    return ServoAxis(AxisParams.from_machine(machine, axis_index))


def _stepper(machine, axis_index: int) -> AxisModel:
    return StepperAxis(AxisParams.from_machine(machine, axis_index))


class _DynamicsAxis:
    """pcbgantry.dynamics' direct-dynamics simulator (the bond-graph axis with its motor) as an axis
    model: ``AxisSimulator(machine, axis_index, motor_model, dt).step(target_m) -> StepResult``.
    Built at the first step, when the period is known; rebuilt if the period changes."""

    def __init__(self, machine, axis_index: int, kind: str | None = None):
        self.machine, self.axis_index = machine, axis_index
        self.kind = kind or machine.axes[axis_index].motor.kind
        self.sim = None
        self.dt = None
        self.position_m = 0.0
        self.r = 0.0
        self.lost_steps = 0

    def reset(self, position_m: float) -> None:
        self.position_m = self.r = position_m
        if self.sim is not None:
            self.sim.reset(position_m)

    def step(self, target_m: float, dt: float) -> tuple[float, float, float]:
        if self.sim is None or dt != self.dt:
            from pcbgantry.dynamics import AxisSimulator  # noqa: PLC0415 (heavy: only when asked for)

            self.sim = AxisSimulator(self.machine, self.axis_index, self.kind, dt, position_m=self.position_m)
            self.dt = dt
        out = self.sim.step(target_m)
        self.r = target_m
        self.position_m = float(out[0])
        if len(out) > 5:
            self.lost_steps = int(out[5])
        return self.position_m, float(out[1]), float(out[2])


# The one place where an axis model is chosen by name; a new model is one new entry.
AXIS_MODELS: dict[str, AxisModelFactory] = {
    "servo": _servo,
    "stepper": _stepper,
    "dynamics": _DynamicsAxis,  # the machine's motor kind, through pcbgantry.dynamics
    "dynamics-servo": lambda machine, i: _DynamicsAxis(machine, i, "servo"),
    "dynamics-stepper": lambda machine, i: _DynamicsAxis(machine, i, "stepper"),
}


def make_axis_model(machine, axis_index: int, motor_model: str = "auto") -> AxisModel:
    """The axis model for ``machine.axes[axis_index]``: "servo", "stepper", "dynamics", or "auto"
    (the machine's motor kind)."""
    name = machine.axes[axis_index].motor.kind if motor_model == "auto" else motor_model
    try:
        factory = AXIS_MODELS[name]
    except KeyError:
        raise ValueError(f"unknown axis model {name!r} (known: auto, {', '.join(AXIS_MODELS)})") from None
    return factory(machine, axis_index)


# ==============================================================================================
# Object dictionary values over the EDS


# No SYNC for this many communication cycle periods (0x1006) trips the SYNC watchdog. CANopenNode
# uses 1.5; the default is more lenient because the host here is a Python process on a
# general-purpose OS, whose SYNC is a few ms late now and then (design.md section 6).
SYNC_TIMEOUT_PERIODS = 5.0


class SdoAbort(Exception):
    def __init__(self, code: int):
        super().__init__(f"SDO abort 0x{code:08X}")
        self.code = code


# Object dictionary keys (index, subindex) of the hot path, built once
K_ABORT_CONNECTION = (p.OD_ABORT_CONNECTION, 0)
K_COB_ID_EMCY = (p.OD_COB_ID_EMCY, 0)
K_COB_ID_SYNC = (p.OD_COB_ID_SYNC, 0)
K_CONTROLWORD = (p.OD_CONTROLWORD, 0)
K_CYCLE_PERIOD = (p.OD_CYCLE_PERIOD, 0)
K_ERROR_CODE = (p.OD_ERROR_CODE, 0)
K_ERROR_REGISTER = (p.OD_ERROR_REGISTER, 0)
K_FOLLOWING_ERROR_ACTUAL = (p.OD_FOLLOWING_ERROR_ACTUAL, 0)
K_FOLLOWING_ERROR_TIMEOUT = (p.OD_FOLLOWING_ERROR_TIMEOUT, 0)
K_FOLLOWING_ERROR_WINDOW = (p.OD_FOLLOWING_ERROR_WINDOW, 0)
K_HEARTBEAT_TIME = (p.OD_HEARTBEAT_TIME, 0)
K_INTERPOLATION_PERIOD_1 = (p.OD_INTERPOLATION_PERIOD, 1)
K_INTERPOLATION_PERIOD_2 = (p.OD_INTERPOLATION_PERIOD, 2)
K_MODES_DISPLAY = (p.OD_MODES_DISPLAY, 0)
K_MODES_OF_OPERATION = (p.OD_MODES_OF_OPERATION, 0)
K_MOTOR_RATED_TORQUE = (p.OD_MOTOR_RATED_TORQUE, 0)
K_POSITION_ACTUAL = (p.OD_POSITION_ACTUAL, 0)
K_POSITION_DEMAND = (p.OD_POSITION_DEMAND, 0)
K_QUICK_STOP_DECELERATION = (p.OD_QUICK_STOP_DECELERATION, 0)
K_QUICK_STOP_OPTION = (p.OD_QUICK_STOP_OPTION, 0)
K_STATUSWORD = (p.OD_STATUSWORD, 0)
K_TARGET_POSITION = (p.OD_TARGET_POSITION, 0)
K_TORQUE_ACTUAL = (p.OD_TORQUE_ACTUAL, 0)
K_VELOCITY_ACTUAL = (p.OD_VELOCITY_ACTUAL, 0)

_STATE_BITS = {
    "NOT READY TO SWITCH ON": 0x00,
    "SWITCH ON DISABLED": 0x40,
    "READY TO SWITCH ON": 0x21 | p.SW_VOLTAGE_ENABLED,
    "SWITCHED ON": 0x23 | p.SW_VOLTAGE_ENABLED,
    "OPERATION ENABLED": 0x27 | p.SW_VOLTAGE_ENABLED,
    "QUICK STOP ACTIVE": 0x07 | p.SW_VOLTAGE_ENABLED,
    "FAULT REACTION ACTIVE": 0x0F | p.SW_VOLTAGE_ENABLED,
    "FAULT": 0x08,
}


# statusword per state: the state bits, remote (bit 9), and bit 5 = quick stop NOT active
_SW_BASE = {
    state: bits | p.SW_REMOTE | (0 if state in ("QUICK STOP ACTIVE", "FAULT", "SWITCH ON DISABLED",
                                               "NOT READY TO SWITCH ON") else p.SW_QUICK_STOP)
    for state, bits in _STATE_BITS.items()
}


@dataclass
class _Pdo:
    """A PDO channel as currently configured (rebuilt whenever 0x14xx-0x1Axx change)."""

    cob_id: int
    trans_type: int
    keys: tuple[tuple[int, int], ...]
    fmt: struct.Struct
    values_of: Callable[[dict], tuple]  # the mapped objects' values from the OD values, in order
    latched: bytes | None = None  # RPDO: data waiting for SYNC
    csp: bool = False  # the CSP RPDO1 layout (controlword, target position): a fast path
    sync_count: int = 0  # TPDO: SYNCs since the last transmission
    last_sent: bytes | None = None


_STRUCT_CODES = {
    cood.BOOLEAN: "?", cood.INTEGER8: "b", cood.UNSIGNED8: "B", cood.INTEGER16: "h",
    cood.UNSIGNED16: "H", cood.INTEGER32: "i", cood.UNSIGNED32: "I",
}


def _values_getter(keys: tuple[tuple[int, int], ...]) -> Callable[[dict], tuple]:
    """``values -> (values[k] for k in keys)`` as a tuple, in one call (itemgetter returns a bare
    value for one key and needs at least one)."""
    if not keys:
        return lambda values: ()
    if len(keys) == 1:
        get = operator.itemgetter(keys[0])
        return lambda values: (get(values),)
    return operator.itemgetter(*keys)


class DriveNode:
    """One simulated CiA 402 drive (one node, one axis)."""

    def __init__(self, node_id: int, machine, axis_index: int, send: Callable[[int, bytes], None],
                 motor_model: str = "auto", eds: str | None = None, initial_mm: float = 0.0,
                 rpdo_loss_limit: int = 50, clock: Callable[[], float] = time.monotonic,
                 sync_timeout_periods: float = SYNC_TIMEOUT_PERIODS):
        self.node_id = node_id
        self.axis_index = axis_index
        self.machine = machine
        self._send = send
        self._clock = clock
        self.od = cood.import_od(str(eds or p.eds_path()), node_id=node_id)
        self.increments_per_mm = float(machine.axes[axis_index].increments_per_mm)
        self.model = make_axis_model(machine, axis_index, motor_model)
        self.rpdo_loss_limit = rpdo_loss_limit
        self.sync_timeout_periods = sync_timeout_periods
        self.sync_losses = 0
        self.position_m = initial_mm / 1000.0
        self.velocity_m_s = 0.0
        self.torque_Nm = 0.0
        self.alive = True
        self.jammed = False  # fault injection: the axis hits an obstacle and stops dead
        self.frames_in = 0
        self.malformed = 0
        self.sync_count = 0
        self._vars: dict[tuple[int, int], cood.ODVariable] = {}
        for obj in self.od.values():
            if isinstance(obj, cood.ODVariable):
                self._vars[(obj.index, 0)] = obj
            else:
                for sub in obj.values():
                    self._vars[(obj.index, sub.subindex)] = sub
        self.values: dict[tuple[int, int], object] = {}
        self._reset_values(communication_only=False)
        self.values[K_MOTOR_RATED_TORQUE] = int(round(
            machine.axes[axis_index].motor.holding_torque_Nm * 1000.0))
        self.state = "NOT READY TO SWITCH ON"
        self.nmt_state = p.NMT_STATE_BOOTUP
        self._cw_prev = 0
        self._fault_code = 0
        self._fe_time_s = 0.0
        self._last_target = self._target_before = 0  # the two previous targets (extrapolation)
        self._rpdo_fresh = False
        self._rpdo_missed = 0
        self._qs_velocity = 0.0
        self._sdo: dict | None = None  # segmented transfer in progress
        self._next_heartbeat = math.inf
        self._sync_deadline = math.inf  # SYNC watchdog: armed by a SYNC in Operation enabled
        self.on_reconfigure: Callable[[], None] | None = None
        self.on_reschedule: Callable[[], None] | None = None  # a timer moved earlier (heartbeat, watchdog)
        self._rebuild()
        self._update_position_objects()

    # ---------------------------------------------------------------- object dictionary values

    def _reset_values(self, communication_only: bool) -> None:
        for key, var in self._vars.items():
            if communication_only and not 0x1000 <= key[0] < 0x2000:
                continue
            d = var.default
            if d is None:
                d = "" if var.data_type == cood.VISIBLE_STRING else 0
            self.values[key] = d

    def _var(self, index: int, sub: int) -> cood.ODVariable:
        var = self._vars.get((index, sub))
        if var is None:
            if index not in self.od:
                raise SdoAbort(p.SDO_ABORT_NO_OBJECT)
            raise SdoAbort(p.SDO_ABORT_NO_SUBINDEX)
        return var

    def get(self, index: int, sub: int = 0):
        return self.values[(index, sub)]

    def _pdo_struct(self, keys) -> struct.Struct:
        return struct.Struct("<" + "".join(_STRUCT_CODES[self._vars[k].data_type] for k in keys))

    def _mapped(self, map_index: int) -> tuple[tuple[int, int], ...]:
        n = self.values[(map_index, 0)]
        keys = []
        for s in range(1, n + 1):
            entry = self.values[(map_index, s)]
            keys.append((entry >> 16, (entry >> 8) & 0xFF))
        return tuple(keys)

    def _channels(self, comm_base: int, map_base: int, rx: bool) -> list[_Pdo]:
        """The valid PDO channels whose communication objects start at ``comm_base``."""
        out = []
        for n in range(512):
            comm = comm_base + n
            if comm not in self.od:
                break
            cob = self.values[(comm, 1)]
            if cob & p.COB_ID_INVALID:
                continue
            keys = self._mapped(map_base + n)
            extra = {"csp": keys == (K_CONTROLWORD, K_TARGET_POSITION)} if rx else {}
            out.append(_Pdo(cob & 0x7FF, self.values[(comm, 2)], keys, self._pdo_struct(keys),
                            _values_getter(keys), **extra))
        return out

    def _rebuild(self) -> None:
        """PDO channels, SYNC and EMCY COB-IDs from the communication objects."""
        self.rpdos = {pdo.cob_id: pdo for pdo in self._channels(p.OD_RPDO_COMM, p.OD_RPDO_MAP, rx=True)}
        self.tpdos = self._channels(p.OD_TPDO_COMM, p.OD_TPDO_MAP, rx=False)
        self._event_tpdos = [t for t in self.tpdos if t.trans_type >= 254]
        self._sync_tpdos = [t for t in self.tpdos if t.trans_type <= 240]
        self.sync_cob_id = self.values[K_COB_ID_SYNC] & 0x7FF
        self.emcy_cob_id = self.values[K_COB_ID_EMCY] & 0x7FF
        self.sdo_rx = p.SDO_RX_BASE + self.node_id
        self.sdo_tx = p.SDO_TX_BASE + self.node_id
        value = self.values[K_INTERPOLATION_PERIOD_1]
        if value > 0:
            self.period_s = value * 10.0 ** self.values[K_INTERPOLATION_PERIOD_2]
        else:
            us = self.values[K_CYCLE_PERIOD]
            self.period_s = us * 1e-6 if us else 0.002
        self.cycle_period_s = self.values[K_CYCLE_PERIOD] * 1e-6  # 0 = not used: no SYNC watchdog
        self.cob_ids = frozenset([p.NMT_COB_ID, self.sync_cob_id, self.sdo_rx, *self.rpdos])
        if self.on_reconfigure is not None:
            self.on_reconfigure()

    # ---------------------------------------------------------------- NMT, heartbeat, EMCY

    def boot(self) -> None:
        """Power on (or reset): boot-up message, then pre-operational."""
        self.nmt_state = p.NMT_STATE_BOOTUP
        self._emit(p.HEARTBEAT_BASE + self.node_id, bytes([p.NMT_STATE_BOOTUP]))
        self.nmt_state = p.NMT_STATE_PRE_OPERATIONAL
        if self.state == "NOT READY TO SWITCH ON":
            self.state = "SWITCH ON DISABLED"  # transition 1: automatic after self-test
        self._schedule_heartbeat(self._clock())

    def _schedule_heartbeat(self, now: float) -> None:
        ms = self.values[K_HEARTBEAT_TIME]
        self._next_heartbeat = now + ms / 1000.0 if ms else math.inf
        if self.on_reschedule is not None:
            self.on_reschedule()

    def poll(self, now: float) -> float:
        """Send the heartbeat when due; return when the next timer (heartbeat or SYNC watchdog)
        is due."""
        if self.alive and now >= self._next_heartbeat:
            self._emit(p.HEARTBEAT_BASE + self.node_id, bytes([self.nmt_state]))
            ms = self.values[K_HEARTBEAT_TIME]
            # absolute schedule so the heartbeat does not drift; skip missed beats after a stall
            self._next_heartbeat = max(self._next_heartbeat + ms / 1000.0, now) if ms else math.inf
        return min(self._next_heartbeat, self._sync_deadline)

    # ---------------------------------------------------------------- SYNC watchdog

    def _arm_sync_watchdog(self) -> None:
        """On each SYNC: in CSP, Operation enabled and NMT OPERATIONAL with a communication cycle
        period 0x1006 set, the next SYNC is due within ``sync_timeout_periods`` periods. Armed by
        a SYNC (not by enabling), as CANopenNode does: the host may take its time between
        enabling a drive and the first SYNC."""
        if (self.cycle_period_s > 0 and self.sync_timeout_periods > 0 and self.state == "OPERATION ENABLED"
                and self.nmt_state == p.NMT_STATE_OPERATIONAL and self.values[K_MODES_DISPLAY] == p.MODE_CSP):
            was = self._sync_deadline
            self._sync_deadline = self._clock() + self.sync_timeout_periods * self.cycle_period_s
            if was == math.inf and self.on_reschedule is not None:
                self.on_reschedule()
        else:
            self._sync_deadline = math.inf

    def check_sync_timeout(self, now: float) -> bool:
        """Called when no frame is waiting for the drive (its receive queue is empty), so a SYNC
        still queued behind a stalled simulator thread is never taken for a lost one. True when
        the SYNC was lost: CiA 301 communication error EMCY 0x8100 (error register bit 4), and
        the reaction of 0x6007 (abort connection option code): 0 none, 1 fault, 2 disable voltage,
        3 quick stop."""
        if now <= self._sync_deadline:
            return False
        self._sync_deadline = math.inf  # reported once; the next SYNC in Operation enabled re-arms it
        if not self.alive or self.state != "OPERATION ENABLED" or self.nmt_state != p.NMT_STATE_OPERATIONAL:
            return False  # left Operation enabled by other means since the last SYNC
        self.sync_losses += 1
        code, register = p.EMCY_COMMUNICATION, p.ERR_REG_COMMUNICATION
        option = self.values[K_ABORT_CONNECTION]
        if option == 1:
            self._fault(code, register)  # FAULT, 0x603F and the EMCY
            return True
        self.values[K_ERROR_CODE] = code
        self._emergency(code, self.values[K_ERROR_REGISTER] | register)
        if option == 2:
            self.state = "SWITCH ON DISABLED"
        elif option == 3:
            self._enter_quick_stop()
        self._update_statusword()
        return True

    def _emergency(self, code: int, register: int) -> None:
        self.values[K_ERROR_REGISTER] = register
        if self.nmt_state in (p.NMT_STATE_OPERATIONAL, p.NMT_STATE_PRE_OPERATIONAL):
            self._emit(self.emcy_cob_id, p.pack_emcy(code, register))

    def _emit(self, can_id: int, data: bytes) -> None:
        if self.alive:
            self._send(can_id, data)

    def _nmt(self, data: bytes) -> None:
        if len(data) != 2:
            self.malformed += 1
            return
        cs, target = data[0], data[1]
        if target not in (0, self.node_id):
            return
        was_operational = self.nmt_state == p.NMT_STATE_OPERATIONAL
        if cs == p.NMT_START:
            self.nmt_state = p.NMT_STATE_OPERATIONAL
        elif cs == p.NMT_STOP:
            self.nmt_state = p.NMT_STATE_STOPPED
        elif cs == p.NMT_PRE_OPERATIONAL:
            self.nmt_state = p.NMT_STATE_PRE_OPERATIONAL
        elif cs in (p.NMT_RESET_NODE, p.NMT_RESET_COMMUNICATION):
            self._reset_values(communication_only=cs == p.NMT_RESET_COMMUNICATION)
            if cs == p.NMT_RESET_NODE:
                self.values[K_MOTOR_RATED_TORQUE] = int(round(
                    self.machine.axes[self.axis_index].motor.holding_torque_Nm * 1000.0))
                self.state = "NOT READY TO SWITCH ON"
                self._fault_code = 0
            self._sdo = None
            self._rebuild()
            self._update_position_objects()
            self.boot()
        else:
            self.malformed += 1
            return
        if was_operational and self.nmt_state != p.NMT_STATE_OPERATIONAL and self.state in (
                "OPERATION ENABLED", "QUICK STOP ACTIVE"):
            # Leaving OPERATIONAL ends the PDO stream the motion depends on: disable the power stage
            # (what 0x6007 "abort connection" = disable voltage does on a real drive).
            self.state = "SWITCH ON DISABLED"
        self._update_statusword()

    # ---------------------------------------------------------------- frame entry point

    def on_frame(self, msg: can.Message) -> None:
        """Handle one frame from the bus; frames for other nodes are ignored."""
        if not self.alive or msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return
        cid = msg.arbitration_id
        data = msg.data
        if cid == p.NMT_COB_ID:
            self.frames_in += 1
            self._nmt(bytes(data))
            return
        if self.nmt_state == p.NMT_STATE_STOPPED:
            return
        self.frames_in += 1
        if cid == self.sync_cob_id:
            if len(data) > 1:
                self.malformed += 1  # SYNC carries no data or a 1-byte counter
                return
            self._on_sync()
        elif cid in self.rpdos:
            if self.nmt_state != p.NMT_STATE_OPERATIONAL:
                return  # PDOs only in OPERATIONAL
            self._on_rpdo(self.rpdos[cid], bytes(data))
        elif cid == self.sdo_rx:
            self._on_sdo(bytes(data))
        else:
            self.frames_in -= 1
            return
        if self._event_tpdos:
            self._send_event_tpdos()

    # ---------------------------------------------------------------- PDOs

    def _on_rpdo(self, pdo: _Pdo, data: bytes) -> None:
        if len(data) != pdo.fmt.size:
            # CiA 301: a PDO of the wrong length is not processed, and the drive says so
            self.malformed += 1
            code = p.EMCY_PDO_LENGTH if len(data) < pdo.fmt.size else p.EMCY_PDO_LENGTH_EXCEEDED
            self._emergency(code, self.values[K_ERROR_REGISTER] | p.ERR_REG_COMMUNICATION)
            return
        if pdo.trans_type <= 240:
            pdo.latched = data  # synchronous: applied on the next SYNC
        else:
            self._apply_pdo(pdo, data)

    def _apply_pdo(self, pdo: _Pdo, data: bytes) -> None:
        for key, value in zip(pdo.keys, pdo.fmt.unpack(data)):
            if key == K_CONTROLWORD:
                self._controlword(value)
            else:
                self.values[key] = value
                if key == K_TARGET_POSITION:
                    self._rpdo_fresh = True
                elif key == K_MODES_OF_OPERATION:
                    self._set_mode(value)

    def _pack(self, pdo: _Pdo) -> bytes:
        return pdo.fmt.pack(*pdo.values_of(self.values))

    def _send_event_tpdos(self) -> None:
        if self.nmt_state != p.NMT_STATE_OPERATIONAL:
            return
        for pdo in self._event_tpdos:  # event-driven: on change
            data = self._pack(pdo)
            if data != pdo.last_sent:
                pdo.last_sent = data
                self._emit(pdo.cob_id, data)

    def _on_sync(self) -> None:
        self.sync_count += 1
        operational = self.nmt_state == p.NMT_STATE_OPERATIONAL
        if operational:
            for pdo in self.rpdos.values():
                if pdo.latched is not None:
                    data, pdo.latched = pdo.latched, None
                    if pdo.csp:  # the cyclic case, without the generic loop
                        cw, target = pdo.fmt.unpack(data)
                        if cw != self._cw_prev or self.state == "FAULT":
                            self._controlword(cw)
                        self.values[K_TARGET_POSITION] = target
                        self._rpdo_fresh = True
                    else:
                        self._apply_pdo(pdo, data)
        self._cycle(self.period_s)
        self._arm_sync_watchdog()
        if operational:
            for pdo in self._sync_tpdos:
                if pdo.trans_type == 0:  # acyclic synchronous: on SYNC when changed
                    data = self._pack(pdo)
                    if data != pdo.last_sent:
                        pdo.last_sent = data
                        self._emit(pdo.cob_id, data)
                else:
                    pdo.sync_count += 1
                    if pdo.sync_count >= pdo.trans_type:
                        pdo.sync_count = 0
                        data = self._pack(pdo)
                        pdo.last_sent = data
                        self._emit(pdo.cob_id, data)

    # ---------------------------------------------------------------- the CiA 402 state machine

    def _controlword(self, cw: int) -> None:
        if cw == self._cw_prev and self.state != "FAULT":
            return  # the cyclic RPDO repeats the same command every cycle: nothing to do
        self.values[K_CONTROLWORD] = cw
        rising_reset = bool(cw & 0x80) and not (self._cw_prev & 0x80)
        self._cw_prev = cw
        s = self.state
        if s == "FAULT":
            if rising_reset:
                self._fault_code = 0
                self.values[K_ERROR_CODE] = 0
                self._fe_time_s = 0.0
                self.state = "SWITCH ON DISABLED"  # transition 15
                self._emergency(p.EMCY_ERROR_RESET, 0)
        elif s == "FAULT REACTION ACTIVE" or cw & 0x80:
            pass  # bit 7 set outside FAULT: no command (CiA 402 table 27)
        elif cw & 0x02 == 0:  # disable voltage (bit 1 = 0), transitions 7, 9, 10, 12
            self.state = "SWITCH ON DISABLED"
        elif cw & 0x06 == 0x02:  # quick stop (bit 2 = 0, bit 1 = 1)
            if s == "OPERATION ENABLED":
                self._enter_quick_stop()  # transition 11
            elif s in ("READY TO SWITCH ON", "SWITCHED ON"):
                self.state = "SWITCH ON DISABLED"  # transitions 7, 10
        elif cw & 0x0F == 0x06:  # shutdown, transitions 2, 6, 8
            if s in ("SWITCH ON DISABLED", "SWITCHED ON", "OPERATION ENABLED"):
                self.state = "READY TO SWITCH ON"
        elif cw & 0x0F == 0x07:  # switch on / disable operation, transitions 3, 5
            if s in ("READY TO SWITCH ON", "OPERATION ENABLED"):
                self.state = "SWITCHED ON"
        elif cw & 0x0F == 0x0F:  # enable operation, transitions 4, 16 (and 3 + 4)
            if s in ("SWITCHED ON", "READY TO SWITCH ON"):
                self._enable()
            elif s == "QUICK STOP ACTIVE" and self.values[K_QUICK_STOP_OPTION] >= 5:
                self._enable()
        self._update_statusword()

    def _enable(self) -> None:
        # The target starts where the axis is, so enabling never moves it.
        self.model.reset(self.position_m)
        actual = self._increments(self.position_m)
        self.values[K_TARGET_POSITION] = actual
        self._last_target = self._target_before = actual
        self._rpdo_fresh = False
        self._rpdo_missed = 0
        self._fe_time_s = 0.0
        self.state = "OPERATION ENABLED"

    def _enter_quick_stop(self) -> None:
        self._qs_velocity = self.velocity_m_s
        self.state = "QUICK STOP ACTIVE"

    def _fault(self, code: int, register: int) -> None:
        """Fault reaction: brake and hold (instant here), then FAULT, with an EMCY."""
        self._fault_code = code
        self.values[K_ERROR_CODE] = code
        self.velocity_m_s = 0.0
        self.state = "FAULT"
        self._emergency(code, register | p.ERR_REG_GENERIC)
        self._update_statusword()

    def _set_mode(self, mode: int) -> None:
        self.values[K_MODES_OF_OPERATION] = mode
        self.values[K_MODES_DISPLAY] = mode

    def _update_statusword(self) -> None:
        values = self.values
        sw = _SW_BASE[self.state]
        if values[K_MODES_DISPLAY] == p.MODE_CSP:
            if self.state == "OPERATION ENABLED":
                sw |= p.SW_FOLLOWING_TARGET
            if (abs(values[K_FOLLOWING_ERROR_ACTUAL]) > values[K_FOLLOWING_ERROR_WINDOW]
                    or self._fault_code == p.EMCY_FOLLOWING_ERROR):
                sw |= p.SW_FOLLOWING_ERROR
        values[K_STATUSWORD] = sw

    # ---------------------------------------------------------------- motion, once per SYNC

    def _increments(self, position_m: float) -> int:
        return int(round(position_m * 1000.0 * self.increments_per_mm))

    def _cycle(self, dt: float) -> None:
        state = self.state
        values = self.values
        if state == "OPERATION ENABLED" and values[K_MODES_DISPLAY] == p.MODE_CSP:
            if self._rpdo_fresh:
                target = values[K_TARGET_POSITION]
                self._rpdo_missed = 0
            else:
                # A lost set-point: extrapolate once from the last two targets (a single dropped
                # RPDO then costs nothing), hold after that (a master whose RPDOs bunch up must not
                # send the axis running), and fault when they stay away rpdo_loss_limit cycles.
                self._rpdo_missed += 1
                target = (2 * self._last_target - self._target_before if self._rpdo_missed == 1
                          else values[K_TARGET_POSITION])
                values[K_TARGET_POSITION] = target
                if self.rpdo_loss_limit and self._rpdo_missed > self.rpdo_loss_limit:
                    self._fault(p.EMCY_RPDO_TIMEOUT, p.ERR_REG_COMMUNICATION)
                    return
            self._rpdo_fresh = False
            self._target_before, self._last_target = self._last_target, target
            self._move(target / self.increments_per_mm / 1000.0, dt)
            values[K_POSITION_DEMAND] = target
            fe = target - values[K_POSITION_ACTUAL]
            values[K_FOLLOWING_ERROR_ACTUAL] = fe
            if abs(fe) > values[K_FOLLOWING_ERROR_WINDOW]:
                self._fe_time_s += dt
                if self._fe_time_s * 1000.0 >= values[K_FOLLOWING_ERROR_TIMEOUT]:
                    self._fault(p.EMCY_FOLLOWING_ERROR, p.ERR_REG_PROFILE)
                    return
            else:
                self._fe_time_s = 0.0
        elif state == "QUICK STOP ACTIVE":
            # Ramp down at the quick stop deceleration 0x6085, then stay (option 5-8) or disable (1-4).
            decel = self.values[K_QUICK_STOP_DECELERATION] / self.increments_per_mm / 1000.0
            v = self._qs_velocity
            dv = decel * dt
            v = 0.0 if abs(v) <= dv else v - math.copysign(dv, v)
            self._qs_velocity = v
            self._move(self.model_target_m() + v * dt, dt)
            if v == 0.0 and self.values[K_QUICK_STOP_OPTION] <= 4:
                self.state = "SWITCH ON DISABLED"
        else:
            self.velocity_m_s = 0.0
            self.torque_Nm = 0.0
            self._update_position_objects()
        self._update_statusword()

    def model_target_m(self) -> float:
        return getattr(self.model, "r", self.position_m)

    def _move(self, target_m: float, dt: float) -> None:
        if self.jammed:
            self.velocity_m_s = 0.0
        else:
            self.position_m, self.velocity_m_s, self.torque_Nm = self.model.step(target_m, dt)
        self._update_position_objects()

    def _update_position_objects(self) -> None:
        values = self.values
        k = 1000.0 * self.increments_per_mm
        values[K_POSITION_ACTUAL] = round(self.position_m * k)
        v = round(self.velocity_m_s * k)
        values[K_VELOCITY_ACTUAL] = v if -2 ** 31 <= v < 2 ** 31 else max(-2 ** 31, min(2 ** 31 - 1, v))
        t = round(self.torque_Nm * 1e6 / (values[K_MOTOR_RATED_TORQUE] or 1))  # per mille of 0x6076 (mN m)
        values[K_TORQUE_ACTUAL] = t if -32768 <= t <= 32767 else max(-32768, min(32767, t))

    # ---------------------------------------------------------------- SDO server

    def _sdo_reply(self, data: bytes) -> None:
        self._emit(self.sdo_tx, data)

    def _abort(self, index: int, sub: int, code: int) -> None:
        self._sdo = None
        self._sdo_reply(struct.pack("<BHBI", 0x80, index, sub, code))

    def _on_sdo(self, data: bytes) -> None:
        if len(data) != 8:
            # SDO frames are always 8 bytes; answer what can be answered
            self.malformed += 1
            if len(data) >= 4:
                index, sub = struct.unpack_from("<HB", data, 1)
                self._abort(index, sub, p.SDO_ABORT_COMMAND)
            return
        ccs = data[0] >> 5
        index, sub = struct.unpack_from("<HB", data, 1)
        try:
            if ccs == 1:
                self._sdo_download_initiate(data, index, sub)
            elif ccs == 2:
                self._sdo_upload_initiate(index, sub)
            elif ccs == 0:
                self._sdo_download_segment(data)
            elif ccs == 3:
                self._sdo_upload_segment(data)
            elif ccs == 4:
                self._sdo = None  # abort from the client: drop the transfer, no answer
            else:
                raise SdoAbort(p.SDO_ABORT_COMMAND)  # block transfers are not offered
        except SdoAbort as e:
            if self._sdo is not None and ccs in (0, 3):
                index, sub = self._sdo["index"], self._sdo["sub"]
            self._abort(index, sub, e.code)

    def _sdo_upload_initiate(self, index: int, sub: int) -> None:
        var = self._var(index, sub)
        if var.access_type == "wo":
            raise SdoAbort(p.SDO_ABORT_WRITE_ONLY)
        raw = var.encode_raw(self.values[(index, sub)])
        if len(raw) <= 4:
            cmd = 0x43 | ((4 - len(raw)) << 2)
            self._sdo_reply(struct.pack("<BHB", cmd, index, sub) + raw.ljust(4, b"\0"))
        else:
            self._sdo = {"kind": "upload", "index": index, "sub": sub, "data": raw, "pos": 0, "toggle": 0}
            self._sdo_reply(struct.pack("<BHBI", 0x41, index, sub, len(raw)))

    def _sdo_upload_segment(self, data: bytes) -> None:
        t = self._sdo
        if t is None or t["kind"] != "upload":
            raise SdoAbort(p.SDO_ABORT_COMMAND)
        toggle = (data[0] >> 4) & 1
        if toggle != t["toggle"]:
            raise SdoAbort(p.SDO_ABORT_TOGGLE)
        chunk = t["data"][t["pos"]:t["pos"] + 7]
        t["pos"] += len(chunk)
        last = t["pos"] >= len(t["data"])
        cmd = (toggle << 4) | ((7 - len(chunk)) << 1) | (1 if last else 0)
        self._sdo_reply(bytes([cmd]) + chunk.ljust(7, b"\0"))
        t["toggle"] ^= 1
        if last:
            self._sdo = None

    def _sdo_download_initiate(self, data: bytes, index: int, sub: int) -> None:
        var = self._var(index, sub)
        if var.access_type in ("ro", "const"):
            raise SdoAbort(p.SDO_ABORT_READ_ONLY)
        cmd = data[0]
        expedited, size_given = bool(cmd & 0x02), bool(cmd & 0x01)
        if expedited:
            n = 4 - ((cmd >> 2) & 0x03) if size_given else 4
            self._write(var, bytes(data[4:4 + n]), size_given)
            self._sdo_reply(struct.pack("<BHBI", 0x60, index, sub, 0))
        else:
            size = struct.unpack_from("<I", data, 4)[0] if size_given else None
            self._sdo = {"kind": "download", "index": index, "sub": sub, "data": b"", "size": size, "toggle": 0}
            self._sdo_reply(struct.pack("<BHBI", 0x60, index, sub, 0))

    def _sdo_download_segment(self, data: bytes) -> None:
        t = self._sdo
        if t is None or t["kind"] != "download":
            raise SdoAbort(p.SDO_ABORT_COMMAND)
        toggle = (data[0] >> 4) & 1
        if toggle != t["toggle"]:
            raise SdoAbort(p.SDO_ABORT_TOGGLE)
        n = 7 - ((data[0] >> 1) & 0x07)
        t["data"] += bytes(data[1:1 + n])
        self._sdo_reply(bytes([0x20 | (toggle << 4)]) + bytes(7))
        t["toggle"] ^= 1
        if data[0] & 0x01:
            self._sdo = None
            if t["size"] is not None and t["size"] != len(t["data"]):
                raise SdoAbort(p.SDO_ABORT_LENGTH)
            self._write(self._var(t["index"], t["sub"]), t["data"], True)

    def _write(self, var: cood.ODVariable, raw: bytes, size_given: bool) -> None:
        """Decode, check and store one SDO download; side effects of special objects."""
        key = (var.index, var.subindex)
        if var.data_type in _STRUCT_CODES:
            need = struct.calcsize(_STRUCT_CODES[var.data_type])
            if size_given and len(raw) != need:
                raise SdoAbort(p.SDO_ABORT_LENGTH_HIGH if len(raw) > need else p.SDO_ABORT_LENGTH_LOW)
            raw = raw[:need]
            if len(raw) < need:
                raise SdoAbort(p.SDO_ABORT_LENGTH_LOW)
        value = var.decode_raw(raw)
        if var.min is not None and value < var.min or var.max is not None and value > var.max:
            raise SdoAbort(p.SDO_ABORT_VALUE_RANGE)
        index, sub = key
        if 0x1400 <= index <= 0x1BFF:
            self._check_pdo_write(index, sub, value)
        elif index == p.OD_MODES_OF_OPERATION:
            if value not in (0, p.MODE_CSP):
                raise SdoAbort(p.SDO_ABORT_VALUE_RANGE)
        elif index == p.OD_INTERPOLATION_PERIOD and sub == 1 and value == 0:
            raise SdoAbort(p.SDO_ABORT_VALUE_RANGE)
        if index == p.OD_CONTROLWORD:
            self._controlword(value)
            return
        self.values[key] = value
        if index == p.OD_MODES_OF_OPERATION:
            self._set_mode(value)
            self._update_statusword()
        elif index == p.OD_HEARTBEAT_TIME:
            self._schedule_heartbeat(self._clock())
        elif index in (p.OD_COB_ID_SYNC, p.OD_COB_ID_EMCY, p.OD_CYCLE_PERIOD, p.OD_INTERPOLATION_PERIOD) \
                or 0x1400 <= index <= 0x1BFF:
            self._rebuild()  # PDO channels, COB-IDs and the CSP period follow the objects

    def _check_pdo_write(self, index: int, sub: int, value: int) -> None:
        """CiA 301 rules for changing a PDO: mappings change only while the PDO is invalid and
        its count is 0, and a valid PDO's COB-ID cannot move."""
        is_map = index >= 0x1600 and (index < 0x1800 or index >= 0x1A00)
        comm = index - 0x200 if is_map else index
        cob = self.values[(comm, 1)]
        valid = not cob & p.COB_ID_INVALID
        if not is_map:
            if sub == 1 and valid and not value & p.COB_ID_INVALID and (value & 0x7FF) != (cob & 0x7FF):
                raise SdoAbort(p.SDO_ABORT_VALUE_RANGE)
            if sub == 2 and 241 <= value <= 251:
                raise SdoAbort(p.SDO_ABORT_VALUE_RANGE)
            return
        if valid:
            raise SdoAbort(p.SDO_ABORT_DEVICE_STATE)
        if sub == 0:
            if value > 8:
                raise SdoAbort(p.SDO_ABORT_VALUE_RANGE)
            bits = 0
            rx = index < 0x1800
            for s in range(1, value + 1):
                entry = self.values[(index, s)]
                k = (entry >> 16, (entry >> 8) & 0xFF)
                var = self._vars.get(k)
                if var is None or not var.pdo_mappable or var.data_type not in _STRUCT_CODES:
                    raise SdoAbort(p.SDO_ABORT_NOT_MAPPABLE)
                if (entry & 0xFF) != len(var):
                    raise SdoAbort(p.SDO_ABORT_NOT_MAPPABLE)
                if rx and var.access_type not in ("rw", "rww", "wo"):
                    raise SdoAbort(p.SDO_ABORT_NOT_MAPPABLE)
                bits += entry & 0xFF
            if bits > 64:
                raise SdoAbort(p.SDO_ABORT_PDO_LENGTH)
        elif self.values[(index, 0)] != 0:
            raise SdoAbort(p.SDO_ABORT_DEVICE_STATE)


# ==============================================================================================
# The process: several nodes on one bus


class DriveSimulator:
    """Simulated drives for ``nodes`` (node i for machine axis i) on one python-can bus.

    One receive loop serves them all (fewer copies on python-can's ``virtual`` bus than one bus
    per node). ``run(stop_event)`` blocks; ``start()`` runs it on a thread, ``stop()`` joins it.
    """

    def __init__(self, bus: can.BusABC, nodes: Iterable[int] = p.AXIS_NODES, machine=None,
                 motor_model: str = "auto", eds: str | None = None,
                 initial_mm: Iterable[float] | None = None, rpdo_loss_limit: int = 50,
                 sync_timeout_periods: float = SYNC_TIMEOUT_PERIODS):
        if machine is None:
            from pcbgantry.machine import default_machine

            machine = default_machine()
        self.bus = bus
        self.machine = machine
        nodes = tuple(nodes)
        if not 1 <= len(nodes) <= len(machine.axes):
            raise ValueError(f"one node per axis: got {len(nodes)} nodes for {len(machine.axes)} axes")
        init = tuple(initial_mm) if initial_mm is not None else (0.0,) * len(nodes)
        self.drives: dict[int, DriveNode] = {
            n: DriveNode(n, machine, i, self._send, motor_model, eds, init[i], rpdo_loss_limit,
                         sync_timeout_periods=sync_timeout_periods)
            for i, n in enumerate(nodes)}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._booted = False
        self.errors = 0
        self.frames_out = 0
        self._routes: dict[int, list[DriveNode]] = {}
        self._rescheduled = True  # a drive's timer moved earlier: recompute the receive timeout
        for d in self.drives.values():
            d.on_reconfigure = self._route
            d.on_reschedule = self._reschedule
        self._route()

    def _reschedule(self) -> None:
        self._rescheduled = True

    def _route(self) -> None:
        """COB-ID -> the drives that take it, so a frame costs one lookup, not one per node."""
        routes: dict[int, list[DriveNode]] = {}
        for d in getattr(self, "drives", {}).values():
            for cid in d.cob_ids:
                routes.setdefault(cid, []).append(d)
        self._routes = routes

    def _send(self, can_id: int, data: bytes) -> None:
        try:
            self.bus.send(_data_frame(can_id, data))
            self.frames_out += 1
        except can.CanError as e:  # a full queue or a bus-off must not kill the simulated drives
            self.errors += 1
            log.warning("drive sim: send 0x%03X failed: %s", can_id, e)

    def kill(self, node: int) -> None:
        """Fault injection: the drive loses power (silent from now on: no heartbeat, no PDO)."""
        self.drives[node].alive = False

    def boot(self) -> None:
        """Power on every drive (boot-up message, pre-operational). ``run`` does it first."""
        for d in self.drives.values():
            d.boot()
        self._booted = True

    def service(self, timeout: float = 0.0) -> int:
        """Handle the frames already queued on the bus (waiting at most ``timeout`` for the first)
        and send due heartbeats, without a thread: for an in-process lockstep co-simulation, the
        host calls this after each cycle (``stream(..., on_cycle=sim.service)``). Returns the
        number of frames handled."""
        if not getattr(self, "_booted", False):
            self.boot()
        n = 0
        msg = self.bus.recv(timeout)
        while msg is not None:
            n += 1
            self._dispatch(msg)
            msg = self.bus.recv(0.0)
        now = time.monotonic()
        for d in self.drives.values():
            d.poll(now)
            d.check_sync_timeout(now)  # the queue is empty: a SYNC that is due has not come
        return n

    def _dispatch(self, msg: can.Message) -> None:
        for d in self._routes.get(msg.arbitration_id, ()):
            try:
                d.on_frame(msg)
            except Exception:  # noqa: BLE001 - a bad frame must never take the drive down
                self.errors += 1
                log.exception("drive %d: frame %s not handled", d.node_id, msg)

    def run(self, stop_event: threading.Event | None = None) -> None:
        stop_event = stop_event or self._stop
        self.boot()
        drives = list(self.drives.values())
        recv, dispatch, monotonic = self.bus.recv, self._dispatch, time.monotonic
        nxt = 0.0
        while not stop_event.is_set() and not self._stop.is_set():
            now = monotonic()
            if now >= nxt or self._rescheduled:  # a timer due, or one moved earlier
                self._rescheduled = False
                nxt = min(d.poll(now) for d in drives)
            try:
                msg = recv(min(0.05, max(0.0, nxt - now)))
            except can.CanError as e:
                self.errors += 1
                log.warning("drive sim: receive failed: %s", e)
                time.sleep(0.01)
                continue
            if msg is None:
                now = monotonic()
                for d in drives:
                    d.check_sync_timeout(now)  # nothing queued: a SYNC that is due has not come
                continue
            dispatch(msg)

    def start(self) -> "DriveSimulator":
        self._stop.clear()
        self._thread = threading.Thread(target=self.run, name="drive-sim", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> bool:
        """Stop the thread; True when it has ended (joined)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                return False
            self._thread = None
        return True

    def __enter__(self) -> "DriveSimulator":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def run_drive_sim(bus: can.BusABC, nodes: Iterable[int] = p.AXIS_NODES, machine=None,
                  motor_model: str = "auto", stop_event: threading.Event | None = None,
                  initial_mm: Iterable[float] | None = None,
                  sync_timeout_periods: float | None = None) -> DriveSimulator:
    """Simulate one CiA 402 drive per node on ``bus`` until ``stop_event`` is set (blocking).

    ``motor_model``: "auto" (each axis's motor kind), "servo", "stepper" or "dynamics".
    ``sync_timeout_periods``: the SYNC watchdog (None: ``SYNC_TIMEOUT_PERIODS``; 0: off).
    Returns the simulator (its drives' final state) once stopped.
    """
    sim = DriveSimulator(bus, nodes, machine, motor_model, initial_mm=initial_mm,
                         sync_timeout_periods=SYNC_TIMEOUT_PERIODS if sync_timeout_periods is None
                         else sync_timeout_periods)
    sim.run(stop_event or threading.Event())
    return sim
