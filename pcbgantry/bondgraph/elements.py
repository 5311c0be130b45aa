"""Bond-graph elements: sources, storages, resistors, two-ports and junctions.

Every element has a name and (except junctions) a parameter. A parameter is a number, a sympy
expression, or None (then the element's own symbol, ``sympy.Symbol(name)``, stands for it). The
same graph therefore serves the symbolic derivation (sympy expressions) and the numeric matrices
(the expressions evaluated with a ``values`` mapping from symbols to numbers).

Conventions (20-sim / Karnopp, Margolis and Rosenberg):

- A bond carries effort e and flow f; its half arrow (the power direction) points from its
  ``tail`` to its ``head``: e * f is the power flowing tail -> head.
- For a one-port, the "power-in" flow is +f when the bond points into it, -f when it points out.
- TF(n): port 1 is the bond into the TF, port 2 the bond out of it; e1 = n e2, f2 = n f1.
- GY(n): port 1 in, port 2 out; e1 = n f2, e2 = n f1.
- I(m): p = m f, e = dp/dt.  C(c): q = c e, f = dq/dt.  R(r): e = r f.
- Se: e = u.  Sf: f (out of the source) = u.
"""

from __future__ import annotations

from numbers import Real
from typing import Any, Mapping

import sympy as sp


class Element:
    """Base of every element. ``kind`` is one of Se, Sf, I, C, R, TF, GY, MTF, MGY, 0, 1."""

    kind = "?"
    max_ports: int | None = 1

    def __init__(self, name: str, parameter: Any = None):
        if not name or not isinstance(name, str):
            raise ValueError("an element needs a non-empty name")
        self.name = name
        self.parameter = parameter
        self.bonds: list = []  # filled by BondGraph.connect, in connection order

    # -- parameter -------------------------------------------------------------------------

    @property
    def symbol(self) -> sp.Expr:
        """The parameter as a sympy expression (the element's own symbol when none was given)."""
        if self.parameter is None:
            return sp.Symbol(self.name)
        if isinstance(self.parameter, sp.Basic):
            return self.parameter
        return sp.nsimplify(self.parameter) if isinstance(self.parameter, int) else sp.Float(self.parameter)

    def numeric(self, values: Mapping | None = None) -> float:
        """The parameter as a float; sympy parameters are evaluated with ``values``."""
        p = self.parameter
        if isinstance(p, Real) and not isinstance(p, bool):
            return float(p)
        expr = self.symbol
        if values:
            expr = expr.subs(values)
        try:
            return float(expr)
        except TypeError:
            free = ", ".join(sorted(str(s) for s in expr.free_symbols))
            raise ValueError(f"element '{self.name}': parameter {self.symbol} has no value for {free}") from None

    def __repr__(self) -> str:
        p = "" if self.parameter is None else f", {self.parameter}"
        return f"{self.kind}({self.name!r}{p})"


class Source(Element):
    """An effort or flow source. Its value (the parameter) is an input of the state equations; a
    source with a fixed value (gravity m3 g) is still an input column, with ``known`` True."""

    @property
    def known(self) -> bool:
        return self.parameter is not None


class Se(Source):
    kind = "Se"


class Sf(Source):
    kind = "Sf"


class Storage(Element):
    """An energy-storing one-port (I or C): its energy variable is a state in integral causality."""

    energy_prefix = "?"

    @property
    def energy_symbol(self) -> sp.Symbol:
        return sp.Symbol(f"{self.energy_prefix}_{self.name}")


class I(Storage):
    """Inertia: momentum p = I f, effort e = dp/dt (mass, rotor inertia, inductance)."""

    kind = "I"
    energy_prefix = "p"


class C(Storage):
    """Capacitance (compliance): displacement q = C e, flow f = dq/dt (spring 1/k, capacitor)."""

    kind = "C"
    energy_prefix = "q"


class R(Element):
    """Resistor: e = R f with f the power-in flow (damper, winding resistance)."""

    kind = "R"


class TwoPort(Element):
    max_ports = 2

    @property
    def modulated(self) -> bool:
        return False


class TF(TwoPort):
    """Transformer of modulus n: e1 = n e2, f2 = n f1 (pulley radius, lead / 2 pi, gear ratio)."""

    kind = "TF"


class GY(TwoPort):
    """Gyrator of modulus n: e1 = n f2, e2 = n f1 (motor torque constant: V = k w, T = k i)."""

    kind = "GY"


class MTF(TF):
    """Modulated transformer: the modulus is an expression of a signal (sympy); numeric matrices
    evaluate it at the operating point given in ``values``."""

    kind = "MTF"

    @property
    def modulated(self) -> bool:
        return True


class MGY(GY):
    """Modulated gyrator (e.g. a stepper's K_m sin(N_r (theta_cmd - theta)))."""

    kind = "MGY"

    @property
    def modulated(self) -> bool:
        return True


class Junction(Element):
    max_ports = None

    def __init__(self, name: str):
        super().__init__(name, None)

    def __repr__(self) -> str:
        return f"{self.kind}({self.name!r})"


class ZeroJunction(Junction):
    """0-junction: common effort, signed flows sum to zero."""

    kind = "0"


class OneJunction(Junction):
    """1-junction: common flow, signed efforts sum to zero."""

    kind = "1"


ONE_PORTS = (Se, Sf, I, C, R)
