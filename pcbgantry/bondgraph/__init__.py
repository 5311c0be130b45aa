"""A small bond-graph core: elements, bonds with a power direction, SCAP causality, and state
equations (numeric descriptor matrices E x' = A x + B u and symbolic sympy forms).

    g = BondGraph("rc")
    se, j, r, c = Se("u"), OneJunction("1"), R("R", 1e3), C("C", 1e-6)
    g.connect(se, j); g.connect(j, r); g.connect(j, c)
    rep = assign_causality(g)          # states, derivative causality, algebraic loops
    m = numeric_model(g)               # m.E, m.A, m.B
    s = symbolic_model(g)              # sympy matrices; s.equations()
"""

from .causality import CausalityConflict, CausalityReport, assign_causality
from .elements import (C, GY, I, MGY, MTF, R, TF, Element, Junction, OneJunction, Se, Sf, Source,
                       Storage, ZeroJunction)
from .equations import (JET_NAMES, EquationError, InverseModel, LinearModel, inverse_model,
                        numeric_model, symbolic_model)
from .graph import Bond, BondGraph, BondGraphError, ports

__all__ = [
    "Bond", "BondGraph", "BondGraphError", "C", "CausalityConflict", "CausalityReport", "Element",
    "EquationError", "GY", "I", "InverseModel", "JET_NAMES", "Junction", "LinearModel", "MGY", "MTF",
    "OneJunction", "R", "Se", "Sf", "Source", "Storage", "TF", "ZeroJunction", "assign_causality",
    "inverse_model", "numeric_model", "ports", "symbolic_model",
]
