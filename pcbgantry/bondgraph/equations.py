"""State equations of a linear bond graph, numeric (numpy) and symbolic (sympy).

Assembly. Every bond k has two unknowns, e_k and f_k. Each bond end contributes one equation
(a junction with n bonds gives n, a two-port 2, a one-port 1), so there are 2N equations in
the 2N unknowns z = (e, f), with right-hand sides linear in

- x: the energy variables of the storage elements in integral causality (the states),
- u: the source values (Se efforts, Sf flows), the inputs,
- w: for each storage in derivative causality, its energy-variable rate (dp/dt, the effort, for
  an I; dq/dt, the flow, for a C), taken as an extra unknown input.

A storage in derivative causality drops its constitutive law f = p / I and gets e = w instead.
Solving the junction structure gives z = Zx x + Zu u + Zw w, the integral states' rates
x' = A0 x + B0 u + F0 w, and the derivative storages' co-energy variables (the flow of a
dependent I) y_d = Cd x + Du u. Since w = I_d dy_d/dt,

    (1 - F0 I_d Cd) x' = A0 x + B0 u + F0 I_d Du u'

which is the descriptor form ``E x' = A x + B u + B1 u'``: the dependent inertias fold into E
(a rotor J tied through a TF(r) to a carriage m gives E = 1 + m r^2 / J on p_J, i.e. the
equivalent inertia J + m r^2 at the motor).

``inverse_model`` inverts the descriptor system for a measured flow (the carriage velocity q'):
every effort and flow becomes a linear combination of the jet (q, q', q'', q''', q'''') and the
known inputs (gravity, Coulomb friction), which is what inverse dynamics evaluates per sample.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
import sympy as sp

from .causality import CausalityReport, assign_causality
from .elements import C, Element, GY, I, OneJunction, R, Se, Sf, Storage, TF, ZeroJunction
from .graph import Bond, BondGraph, ports


class EquationError(ValueError):
    """The junction structure cannot be solved (singular) or the model needs what is missing."""


@dataclass
class _Rows:
    n_bonds: int
    rows: list[tuple[dict[int, Any], dict[tuple[str, int], Any]]] = field(default_factory=list)

    def add(self, lhs: dict[int, Any], rhs: dict[tuple[str, int], Any] | None = None) -> None:
        self.rows.append((lhs, rhs or {}))


def _assemble(graph: BondGraph, rep: CausalityReport, par) -> dict:
    """The 2N equations, state-rate selectors and dependent co-energy selectors.

    ``par(el)`` gives an element's parameter (float or sympy)."""
    N = len(graph.bonds)
    bi = {id(b): k for k, b in enumerate(graph.bonds)}
    E = lambda b: bi[id(b)]  # noqa: E731  index of e_b in z
    F = lambda b: N + bi[id(b)]  # noqa: E731  index of f_b in z
    states = [graph[n] for n in rep.states]
    deriv = [graph[n] for n in rep.derivative]
    sources = graph.sources
    xi = {id(s): i for i, s in enumerate(states)}
    wi = {id(s): i for i, s in enumerate(deriv)}
    ui = {id(s): i for i, s in enumerate(sources)}
    rows = _Rows(N)
    rate: list[dict[int, Any]] = []  # x_i' = sum coef * z
    cosel: list[tuple[dict[int, Any], Any]] = []  # (y_d as sum coef * z, storage parameter)

    for el in graph.elements:
        if isinstance(el, (OneJunction, ZeroJunction)):
            b0 = el.bonds[0]
            same = E if isinstance(el, ZeroJunction) else F
            summed = F if isinstance(el, ZeroJunction) else E
            for b in el.bonds[1:]:
                rows.add({same(b): 1, same(b0): -1})
            rows.add({summed(b): b.sign_at(el) for b in el.bonds})
        elif isinstance(el, (TF, GY)):
            p1, p2 = ports(el)
            n = par(el)
            if isinstance(el, TF):  # e1 = n e2, f2 = n f1
                rows.add({E(p1): 1, E(p2): -n})
                rows.add({F(p2): 1, F(p1): -n})
            else:  # e1 = n f2, e2 = n f1
                rows.add({E(p1): 1, F(p2): -n})
                rows.add({E(p2): 1, F(p1): -n})
        else:
            b = el.bonds[0]
            s = b.sign_at(el)
            if isinstance(el, Se):
                rows.add({E(b): 1}, {("u", ui[id(el)]): 1})
            elif isinstance(el, Sf):
                rows.add({F(b): -s}, {("u", ui[id(el)]): 1})  # flow out of the source = u
            elif isinstance(el, R):
                rows.add({E(b): 1, F(b): -s * par(el)})
            elif isinstance(el, I):
                if id(el) in xi:  # f = p / I ; p' = e
                    rows.add({F(b): s}, {("x", xi[id(el)]): 1 / par(el)})
                    rate.append({E(b): 1})
                else:  # derivative: e = w = d(I f)/dt
                    rows.add({E(b): 1}, {("w", wi[id(el)]): 1})
                    cosel.append(({F(b): s}, par(el)))
            elif isinstance(el, C):
                if id(el) in xi:  # e = q / C ; q' = f
                    rows.add({E(b): 1}, {("x", xi[id(el)]): 1 / par(el)})
                    rate.append({F(b): s})
                else:  # derivative: f = w = d(C e)/dt
                    rows.add({F(b): s}, {("w", wi[id(el)]): 1})
                    cosel.append(({E(b): 1}, par(el)))
    return dict(rows=rows, rate=rate, cosel=cosel, states=states, deriv=deriv, sources=sources, N=N)


@dataclass
class LinearModel:
    """``E x' = A x + B u + B1 u'`` and every bond variable ``z = Zx x + Zu u + Zdx x' + Zdu u'``.

    Matrices are numpy arrays (``numeric``) or sympy matrices (``symbolic``). ``z`` holds the
    efforts of all bonds, then their flows, in bond order.
    """

    graph: BondGraph
    report: CausalityReport
    states: list[Storage]
    inputs: list[Element]
    E: Any
    A: Any
    B: Any
    B1: Any
    Zx: Any
    Zu: Any
    Zdx: Any
    Zdu: Any
    symbolic: bool = False

    @property
    def state_symbols(self) -> list[sp.Symbol]:
        return [s.energy_symbol for s in self.states]

    @property
    def input_symbols(self) -> list[sp.Expr]:
        return [sp.Symbol(s.name) for s in self.inputs]

    def input_index(self, name: str) -> int:
        return [s.name for s in self.inputs].index(name)

    def row(self, bond: Bond | str, var: str) -> tuple[Any, Any, Any, Any]:
        """(Zx, Zu, Zdx, Zdu) rows of one bond's effort (``'e'``) or flow (``'f'``)."""
        b = self.graph.bond(bond) if isinstance(bond, str) else bond
        k = self.graph.bonds.index(b) + (0 if var == "e" else len(self.graph.bonds))
        if self.symbolic:
            return self.Zx[k, :], self.Zu[k, :], self.Zdx[k, :], self.Zdu[k, :]
        return self.Zx[k], self.Zu[k], self.Zdx[k], self.Zdu[k]

    def explicit(self) -> tuple[np.ndarray, np.ndarray]:
        """x' = Ae x + Be u (numeric, needs B1 = 0)."""
        if self.symbolic:
            Ei = self.E.inv()
            return sp.simplify(Ei * self.A), sp.simplify(Ei * self.B)
        if np.any(self.B1):
            raise EquationError("the model has input derivatives (B1 != 0); explicit form needs u'")
        return np.linalg.solve(self.E, self.A), np.linalg.solve(self.E, self.B)

    def equations(self) -> list[sp.Eq]:
        """The state equations as sympy equalities (symbolic models only)."""
        if not self.symbolic:
            raise EquationError("equations() needs a symbolic model")
        x = sp.Matrix(self.state_symbols)
        xd = sp.Matrix([sp.Symbol(f"d{s}/dt") for s in self.state_symbols])
        u = sp.Matrix(self.input_symbols)
        ud = sp.Matrix([sp.Symbol(f"d{s}/dt") for s in self.input_symbols])
        lhs = self.E * xd
        rhs = self.A * x + self.B * u + self.B1 * ud
        syms = list(x) + list(u) + list(ud) + list(xd)
        return [sp.Eq(collect_linear(lhs[i], syms), collect_linear(rhs[i], syms)) for i in range(len(self.states))]


def collect_linear(expr: sp.Expr, syms: Sequence[sp.Expr]) -> sp.Expr:
    """A linear expression written as sum(simplified coefficient * symbol), symbols in order."""
    expr = sp.expand(expr)
    terms = sp.collect(expr, list(syms), evaluate=False)
    out = sp.S.Zero
    for s_ in list(syms) + [sp.S.One]:
        if s_ in terms:
            out += sp.factor(sp.simplify(terms[s_])) * s_
    return out


def _values_par(values: Mapping | None):
    return lambda el: el.numeric(values)


def numeric_model(graph: BondGraph, values: Mapping | None = None, report: CausalityReport | None = None,
                  storage_order: list[str] | None = None) -> LinearModel:
    """Numeric descriptor model of a linear graph; ``values`` maps parameter symbols to numbers."""
    rep = report or assign_causality(graph, storage_order)
    asm = _assemble(graph, rep, _values_par(values))
    N = asm["N"]
    nx, nu, nw = len(asm["states"]), len(asm["sources"]), len(asm["deriv"])
    G = np.zeros((2 * N, 2 * N))
    H = {"x": np.zeros((2 * N, nx)), "u": np.zeros((2 * N, nu)), "w": np.zeros((2 * N, nw))}
    for r, (lhs, rhs) in enumerate(asm["rows"].rows):
        for k, c in lhs.items():
            G[r, k] += c
        for (kind, j), c in rhs.items():
            H[kind][r, j] += c
    _check_square(G, graph, asm)
    try:
        sol = np.linalg.solve(G, np.hstack([H["x"], H["u"], H["w"]]))
    except np.linalg.LinAlgError:
        raise EquationError(_singular_message(G, graph)) from None
    Zx, Zu, Zw = sol[:, :nx], sol[:, nx:nx + nu], sol[:, nx + nu:]
    S = np.zeros((nx, 2 * N))
    for i, sel in enumerate(asm["rate"]):
        for k, c in sel.items():
            S[i, k] = c
    Cs = np.zeros((nw, 2 * N))
    scale = np.zeros(nw)
    for d, (sel, p) in enumerate(asm["cosel"]):
        for k, c in sel.items():
            Cs[d, k] = c
        scale[d] = p
    A0, B0, F0 = S @ Zx, S @ Zu, S @ Zw
    Cd, Du, Dw = Cs @ Zx, Cs @ Zu, Cs @ Zw
    if nw and np.any(np.abs(Dw) > 1e-12 * max(1.0, np.abs(Cd).max(initial=0))):
        raise EquationError("a derivative-causality storage depends on another one's rate "
                            f"({', '.join(rep.derivative)}); not supported")
    Dg = np.diag(scale)
    E = np.eye(nx) - F0 @ Dg @ Cd
    B1 = F0 @ Dg @ Du
    return LinearModel(graph, rep, asm["states"], asm["sources"], E, A0, B0, B1,
                       Zx, Zu, Zw @ Dg @ Cd, Zw @ Dg @ Du, symbolic=False)


def symbolic_model(graph: BondGraph, report: CausalityReport | None = None,
                   storage_order: list[str] | None = None, simplify: bool = True) -> LinearModel:
    """The same model with sympy parameters (each element's ``symbol``)."""
    rep = report or assign_causality(graph, storage_order)
    asm = _assemble(graph, rep, lambda el: el.symbol)
    N = asm["N"]
    states, sources, deriv = asm["states"], asm["sources"], asm["deriv"]
    z = [b.effort for b in graph.bonds] + [b.flow for b in graph.bonds]
    xs = [s.energy_symbol for s in states]
    us = [sp.Symbol(s.name) for s in sources]
    ws = [sp.Symbol(f"w_{s.name}") for s in deriv]
    sym = {"x": xs, "u": us, "w": ws}
    eqs = []
    for lhs, rhs in asm["rows"].rows:
        eqs.append(sum(c * z[k] for k, c in lhs.items()) - sum(c * sym[kind][j] for (kind, j), c in rhs.items()))
    sol = sp.linsolve(eqs, z)
    if not sol:
        raise EquationError(f"the junction structure of '{graph.name}' has no solution")
    (zs,) = list(sol)
    if any(v.free_symbols & set(z) for v in zs):
        raise EquationError(f"the junction structure of '{graph.name}' is under-determined")
    zs = sp.Matrix(zs)
    Zx = zs.jacobian(xs) if xs else sp.zeros(2 * N, 0)
    Zu = zs.jacobian(us) if us else sp.zeros(2 * N, 0)
    Zw = zs.jacobian(ws) if ws else sp.zeros(2 * N, 0)
    S = sp.zeros(len(xs), 2 * N)
    for i, sel in enumerate(asm["rate"]):
        for k, c in sel.items():
            S[i, k] = c
    Cs = sp.zeros(len(ws), 2 * N)
    scale = []
    for d, (sel, p) in enumerate(asm["cosel"]):
        for k, c in sel.items():
            Cs[d, k] = c
        scale.append(p)
    A0, B0, F0 = S * Zx, S * Zu, S * Zw
    Cd, Du = Cs * Zx, Cs * Zu
    Dg = sp.diag(*scale) if scale else sp.zeros(0, 0)
    E = sp.eye(len(xs)) - F0 * Dg * Cd
    B1 = F0 * Dg * Du
    simp = (lambda M: M.applyfunc(sp.simplify)) if simplify else (lambda M: M)
    return LinearModel(graph, rep, states, sources, simp(E), simp(A0), simp(B0), simp(B1),
                       simp(Zx), simp(Zu), simp(Zw * Dg * Cd), simp(Zw * Dg * Du), symbolic=True)


def _check_square(G: np.ndarray, graph: BondGraph, asm: dict) -> None:
    if G.shape[0] != G.shape[1]:
        raise EquationError(f"{G.shape[0]} equations for {G.shape[1]} unknowns in '{graph.name}'")


def _singular_message(G: np.ndarray, graph: BondGraph) -> str:
    # which bond variables are undetermined: the null space of G
    _, s, vt = np.linalg.svd(G)
    null = vt[s < 1e-12 * s.max()] if s.size else vt
    N = len(graph.bonds)
    names = set()
    for v in null:
        for k in np.nonzero(np.abs(v) > 1e-9)[0]:
            b = graph.bonds[k % N]
            names.update([b.tail.name, b.head.name])
    return (f"the junction structure of '{graph.name}' is singular (undetermined efforts/flows around "
            f"{', '.join(sorted(names))})")


# ------------------------------------------------------------------------------------------------
# Inverse model: every bond variable as a combination of the jet of a measured flow


JET_NAMES = ("q", "qd", "qdd", "qddd", "qdddd")


@dataclass
class InverseModel:
    """Bond variables as ``coef @ basis`` with basis = (q, q', q'', q''', q'''', known inputs...).

    ``known`` names the known input sources (their values are basis entries: gravity's Se value
    m3 g, the Coulomb Se value F_c sign(q')). ``drives`` are the sources solved for.
    """

    model: LinearModel
    basis: tuple[str, ...]
    known: list[str]
    drives: list[str]
    X: Any  # states on the basis
    U: Any  # all inputs on the basis (drives solved, known = unit columns)

    def coefficients(self, bond: Bond | str, var: str) -> Any:
        zx, zu, zdx, zdu = self.model.row(bond, var)
        Sh = _shift(len(self.basis), sp if self.model.symbolic else np)
        if self.model.symbolic:
            out = zx * self.X + zu * self.U + zdx * self.X * Sh + zdu * self.U * Sh
            return out.applyfunc(sp.simplify)
        return zx @ self.X + zu @ self.U + zdx @ self.X @ Sh + zdu @ self.U @ Sh

    def input_coefficients(self, name: str) -> Any:
        j = self.model.input_index(name)
        return self.U[j, :] if self.model.symbolic else self.U[j]

    def expression(self, coef: Any, jet_symbols: Sequence[sp.Expr], known_values: Mapping[str, sp.Expr] | None = None) -> sp.Expr:
        """A coefficient row as a sympy expression in the given jet symbols and known inputs."""
        kv = known_values or {}
        basis = list(jet_symbols) + [kv.get(k, sp.Symbol(k)) for k in self.known]
        return sp.expand(sum(sp.sympify(coef[i]) * basis[i] for i in range(len(basis))))


def _shift(nb: int, lib):
    """b' = Sh b for row vectors used as coef @ b: (coef Sh)[j+1] = coef[j] for the jet part."""
    if lib is sp:
        Sh = sp.zeros(nb, nb)
    else:
        Sh = np.zeros((nb, nb))
    # basis b = (d0..d4, known...); d_j' = d_{j+1}; d4' unrepresentable; known' = 0.
    # For a coefficient row c (c b), d/dt (c b) = c b' = c Sh b with Sh[j, j+1] = 1 ... as column
    # vectors b' = Sh^T-free form: write X b' = X Sh b with Sh[j, j+1] meaning d_j' = d_{j+1}.
    # X b' = sum_j X[:, j] d_{j+1} -> coefficient of d_{j+1} is X[:, j]: (X Sh)[:, j+1] = X[:, j]
    # so Sh[j, j+1] = 1.
    for j in range(len(JET_NAMES) - 1):
        Sh[j, j + 1] = 1
    return Sh


def inverse_model(model: LinearModel, measured: tuple[Bond | str, str], drives: Sequence[str]) -> InverseModel:
    """Solve the descriptor system for the drive inputs given a measured flow (or effort).

    ``measured`` = (bond, 'f') of the carriage: its jet is q', q'', ... Every state and the drives
    come out as linear combinations of the jet of q and the known inputs (held constant).
    Raises EquationError when the drives need derivatives beyond q''' (a compliant chain).
    """
    bond, var = measured
    names = [s.name for s in model.inputs]
    for d in drives:
        if d not in names:
            raise EquationError(f"no source named '{d}' in the model")
    known = [n for n in names if n not in drives]
    nj, nk = len(JET_NAMES), len(known)
    nb = nj + nk
    nx, nu, nd = len(model.states), len(names), len(drives)
    dpos = [names.index(d) for d in drives]
    kpos = [names.index(k) for k in known]
    zx, zu, zdx, zdu = model.row(bond, var)
    if model.symbolic:
        return _inverse_symbolic(model, zx, zu, zdx, zdu, drives, known, dpos, kpos, nb)
    Sh = _shift(nb, np)
    Pd = np.zeros((nu, nd))
    Pd[dpos, range(nd)] = 1
    K = np.zeros((nu, nb))  # known inputs as unit basis columns
    for i, p in enumerate(kpos):
        K[p, nj + i] = 1
    E, A, B, B1 = model.E, model.A, model.B, model.B1
    Inb = np.eye(nb)
    # unknown vector v = [vec(X), vec(Ud)] (column-major)
    # (1) E X Sh - A X - B Pd U - B1 Pd U Sh = B K + B1 K Sh
    M1 = np.hstack([np.kron(Sh.T, E) - np.kron(Inb, A), -np.kron(Inb, B @ Pd) - np.kron(Sh.T, B1 @ Pd)])
    r1 = (B @ K + B1 @ K @ Sh).flatten("F")
    # (2) measured = d1:  zx X + zdx X Sh + zu Pd U + zdu Pd U Sh = e_d1 - zu K - zdu K Sh
    zx, zu, zdx, zdu = (np.atleast_2d(v) for v in (zx, zu, zdx, zdu))
    M2 = np.hstack([np.kron(Inb, zx) + np.kron(Sh.T, zdx), np.kron(Inb, zu @ Pd) + np.kron(Sh.T, zdu @ Pd)])
    target = np.zeros((1, nb))
    target[0, 1] = 1.0
    r2 = (target - zu @ K - zdu @ K @ Sh).flatten("F")
    # (3) nothing may depend on q'''' except through a derivative: X[:, d4] = 0, U[:, d4] = 0
    nv = nx * nb + nd * nb
    M3 = np.zeros((nx + nd, nv))
    for i in range(nx):
        M3[i, 4 * nx + i] = 1
    for i in range(nd):
        M3[nx + i, nx * nb + 4 * nd + i] = 1
    Mall = np.vstack([M1, M2, M3])
    rall = np.concatenate([r1, r2, np.zeros(nx + nd)])
    v = _solve_equilibrated(Mall, rall)
    res = np.abs(Mall @ v - rall).max(initial=0.0)
    scale = max(1.0, np.abs(Mall).max(), np.abs(rall).max())
    if res > 1e-8 * scale:
        raise EquationError("inverse model: the drives need derivatives of the trajectory beyond q''' "
                            "(a compliant chain); use the rigid model for inverse dynamics")
    if np.linalg.matrix_rank(Mall) < nv:
        raise EquationError("inverse model: the drives are not determined by the measured flow")
    X = v[:nx * nb].reshape((nx, nb), order="F")
    Ud = v[nx * nb:].reshape((nd, nb), order="F")
    U = Pd @ Ud + K
    basis = JET_NAMES + tuple(known)
    return InverseModel(model, basis, known, list(drives), X, U)


def _solve_equilibrated(M: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Least squares with row and column equilibration and two steps of iterative refinement:
    the parameters span many decades (L = 3e-3 H, J = 8e-6 kg m^2), plain lstsq loses digits."""
    keep = np.abs(M).max(axis=1) > 0
    M, r = M[keep], r[keep]
    dr = 1.0 / np.abs(M).max(axis=1)
    Mr = M * dr[:, None]
    cmax = np.abs(Mr).max(axis=0)
    dc = 1.0 / np.where(cmax > 0, cmax, 1.0)
    Ms = Mr * dc[None, :]
    rs = r * dr
    y, *_ = np.linalg.lstsq(Ms, rs, rcond=None)
    for _ in range(2):
        dy, *_ = np.linalg.lstsq(Ms, rs - Ms @ y, rcond=None)
        y = y + dy
    return y * dc


def _inverse_symbolic(model, zx, zu, zdx, zdu, drives, known, dpos, kpos, nb) -> InverseModel:
    nx, nu, nd = len(model.states), len(model.inputs), len(drives)
    nj = len(JET_NAMES)
    Sh = _shift(nb, sp)
    X = sp.Matrix(nx, nb, lambda i, j: sp.Symbol(f"X_{i}_{j}"))
    Ud = sp.Matrix(nd, nb, lambda i, j: sp.Symbol(f"U_{i}_{j}"))
    U = sp.zeros(nu, nb)
    for i, p in enumerate(dpos):
        U[p, :] = Ud[i, :]
    for i, p in enumerate(kpos):
        U[p, nj + i] = 1
    eqs = list(model.E * X * Sh - model.A * X - model.B * U - model.B1 * U * Sh)
    target = sp.zeros(1, nb)
    target[0, 1] = 1
    eqs += list(zx * X + zu * U + zdx * X * Sh + zdu * U * Sh - target)
    eqs += list(X[:, 4]) + list(Ud[:, 4])
    unknowns = list(X) + list(Ud)
    sol = sp.linsolve(eqs, unknowns)
    if not sol:
        raise EquationError("inverse model: the drives need derivatives beyond q''' (compliant chain)")
    (vals,) = list(sol)
    sub = dict(zip(unknowns, vals))
    if any(v.free_symbols & set(unknowns) for v in vals):
        raise EquationError("inverse model: the drives are not determined by the measured flow")
    Xs = X.subs(sub).applyfunc(sp.simplify)
    Us = U.subs(sub).applyfunc(sp.simplify)
    return InverseModel(model, JET_NAMES + tuple(known), known, list(drives), Xs, Us)
