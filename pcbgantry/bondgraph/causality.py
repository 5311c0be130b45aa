"""Causality assignment by SCAP, the sequential causality assignment procedure (Karnopp).

1. Each source gets its required causality (Se sets effort, Sf sets flow), extended through the
   junctions, TFs and GYs as far as the constraint laws force it. A contradiction here is a
   causal conflict: an error naming the elements (two effort sources on one 0-junction, ...).
2. Each storage element (I, C) still free gets its preferred integral causality (I receives
   effort, C sets effort), extended likewise. A storage whose bond was already forced the other
   way is in derivative causality: its energy variable is not a state (a rigid chain of
   inertias). If the integral choice would contradict the graph, derivative is taken instead.
3. Each resistor still free gets an arbitrary causality (resistance: R receives flow, sets
   effort), extended; each such choice marks an algebraic loop (a zero-order causal path).
4. Bonds still free (junction-to-junction loops) are chosen arbitrarily and marked likewise.

``assign_causality`` writes ``bond.effort_by`` on every bond and returns a ``CausalityReport``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .elements import Element, GY, I, OneJunction, Se, Storage, TF, ZeroJunction
from .graph import Bond, BondGraph


class CausalityConflict(ValueError):
    """No causality satisfies the graph; ``elements`` names the elements involved."""

    def __init__(self, message: str, elements: list[str]):
        super().__init__(message)
        self.elements = elements


class _Contradiction(Exception):
    def __init__(self, message: str, elements: list[str]):
        super().__init__(message)
        self.message = message
        self.elements = elements


@dataclass
class CausalityReport:
    """The outcome of SCAP.

    ``states``: storage elements in integral causality (their p or q is a state), in graph order.
    ``derivative``: storage elements forced into derivative causality (dependent energy variables).
    ``algebraic_loops``: per arbitrary choice in steps 3-4, the elements whose causality it fixed.
    """

    states: list[str] = field(default_factory=list)
    derivative: list[str] = field(default_factory=list)
    algebraic_loops: list[list[str]] = field(default_factory=list)
    order: list[str] = field(default_factory=list)  # the steps, for display

    @property
    def causal(self) -> bool:
        """True when every storage is in integral causality and there is no algebraic loop."""
        return not self.derivative and not self.algebraic_loops

    def __str__(self) -> str:
        lines = [f"integral causality (states): {', '.join(self.states) or 'none'}"]
        lines.append(f"derivative causality: {', '.join(self.derivative) or 'none'}")
        if self.algebraic_loops:
            for loop in self.algebraic_loops:
                lines.append(f"algebraic loop through: {', '.join(loop)}")
        else:
            lines.append("algebraic loops: none")
        return "\n".join(lines)


class _Assigner:
    def __init__(self, graph: BondGraph):
        self.g = graph
        self.touched: list[Bond] = []
        self.cause: dict[int, str] = {}  # bond -> the element whose assignment forced it
        self.why = ""

    def snapshot(self) -> dict[int, Element | None]:
        return {id(b): b.effort_by for b in self.g.bonds}

    def restore(self, snap: dict[int, Element | None]) -> None:
        for b in self.g.bonds:
            b.effort_by = snap[id(b)]
            if b.effort_by is None:
                self.cause.pop(id(b), None)

    def set(self, bond: Bond, by: Element, why: Element) -> None:
        """Fix ``bond``'s effort to be set by ``by`` and extend through the constraint elements."""
        self.why = why.name
        if bond.effort_by is not None:
            if bond.effort_by is not by:
                first = self.cause.get(id(bond), "?")
                raise _Contradiction(
                    f"bond {bond.name} ({bond.tail.name} -> {bond.head.name}) has its causality forced "
                    f"by '{first}' and, the other way, by '{why.name}'",
                    [bond.tail.name, bond.head.name, why.name, first])
            return
        bond.effort_by = by
        self.cause[id(bond)] = why.name
        self.touched.append(bond)
        stack = [bond.tail, bond.head]
        while stack:
            el = stack.pop()
            for b2, by2 in self._implied(el):
                if b2.effort_by is None:
                    b2.effort_by = by2
                    self.cause[id(b2)] = why.name
                    self.touched.append(b2)
                    stack.extend([b2.tail, b2.head])
                elif b2.effort_by is not by2:
                    first = self.cause.get(id(b2), "?")
                    raise _Contradiction(f"causal conflict at {el.kind} '{el.name}' (bond {b2.name}) "
                                         f"between '{first}' and '{why.name}'",
                                         [el.name, b2.other(el).name, first, why.name])

    def _implied(self, el: Element) -> list[tuple[Bond, Element]]:
        """Assignments forced by ``el``'s constraint law given its bonds so far (raises on conflict)."""
        bonds = el.bonds
        if isinstance(el, (ZeroJunction, OneJunction)):
            # 0: exactly one bond brings the effort in (effort_by = the other end).
            # 1: exactly one bond brings the flow in, i.e. the junction sets that bond's effort.
            if isinstance(el, ZeroJunction):
                strong = [b for b in bonds if b.effort_by is not None and b.effort_by is not el]
                strong_by = lambda b: b.other(el)  # noqa: E731
                weak_by = lambda b: el  # noqa: E731
                what = "effort"
            else:
                strong = [b for b in bonds if b.effort_by is el]
                strong_by = lambda b: el  # noqa: E731
                weak_by = lambda b: b.other(el)  # noqa: E731
                what = "flow"
            free = [b for b in bonds if b.effort_by is None]
            if len(strong) > 1:
                names = [b.other(el).name for b in strong]
                causes = sorted({self.cause.get(id(b), self.why) for b in strong} - {""})
                raise _Contradiction(
                    f"causal conflict at {el.kind}-junction '{el.name}': its {what} is imposed by "
                    f"{' and '.join(repr(n) for n in names)} (from {', '.join(causes)})", [el.name] + names + causes)
            if len(strong) == 1:
                return [(b, weak_by(b)) for b in free]
            if len(free) == 1:
                return [(free[0], strong_by(free[0]))]
            if not free:
                raise _Contradiction(
                    f"causal conflict at {el.kind}-junction '{el.name}': no bond sets its {what} "
                    f"(neighbours {', '.join(b.other(el).name for b in bonds)})",
                    [el.name] + [b.other(el).name for b in bonds])
            return []
        if isinstance(el, (TF, GY)):
            b1, b2 = bonds
            a1, a2 = b1.effort_by, b2.effort_by
            out: list[tuple[Bond, Element]] = []
            if isinstance(el, GY):  # both efforts set by the GY, or neither
                if a1 is not None and a2 is None:
                    out.append((b2, el if a1 is el else b2.other(el)))
                elif a2 is not None and a1 is None:
                    out.append((b1, el if a2 is el else b1.other(el)))
                elif a1 is not None and a2 is not None and ((a1 is el) != (a2 is el)):
                    raise _Contradiction(f"causal conflict at GY '{el.name}'",
                                         [el.name, b1.other(el).name, b2.other(el).name])
            else:  # TF: exactly one of the two efforts set by the TF
                if a1 is not None and a2 is None:
                    out.append((b2, b2.other(el) if a1 is el else el))
                elif a2 is not None and a1 is None:
                    out.append((b1, b1.other(el) if a2 is el else el))
                elif a1 is not None and a2 is not None and ((a1 is el) == (a2 is el)):
                    raise _Contradiction(f"causal conflict at TF '{el.name}'",
                                         [el.name, b1.other(el).name, b2.other(el).name])
            return out
        return []


def _preferred(el: Element) -> Element:
    """Who sets the effort on a storage element's bond in integral causality."""
    b = el.bonds[0]
    return b.other(el) if isinstance(el, I) else el


def _is_integral(el: Storage) -> bool:
    return el.bonds[0].effort_by is _preferred(el)


def assign_causality(graph: BondGraph, storage_order: list[str] | None = None) -> CausalityReport:
    """Run SCAP on ``graph`` (writes ``effort_by`` on every bond); return the report.

    ``storage_order`` lists storage names to try first for integral causality (e.g. the rotor
    inertia before the carriage, so the carriage is the one folded in).
    """
    graph.check()
    for b in graph.bonds:
        b.effort_by = None
    rep = CausalityReport()
    a = _Assigner(graph)

    # 1. sources: required causality
    for src in graph.sources:
        b = src.bonds[0]
        by = src if isinstance(src, Se) else b.other(src)
        try:
            a.set(b, by, src)
        except _Contradiction as c:
            raise CausalityConflict(f"source '{src.name}': {c.message}", sorted(set([src.name] + c.elements))) from None
        rep.order.append(f"source {src.name}")

    # 2. storage: preferred integral causality
    storages = list(graph.storages)
    if storage_order:
        first = [graph[n] for n in storage_order]
        storages = first + [s for s in storages if s not in first]
    for st in storages:
        b = st.bonds[0]
        if b.effort_by is not None:
            continue  # decided by propagation; classified below
        snap = a.snapshot()
        try:
            a.set(b, _preferred(st), st)
            rep.order.append(f"integral {st.name}")
        except _Contradiction:
            a.restore(snap)
            other = b.other(st) if b.other(st) is not _preferred(st) else st
            try:
                a.set(b, other, st)
            except _Contradiction as c2:
                raise CausalityConflict(f"storage '{st.name}': {c2.message}", sorted(set([st.name] + c2.elements))) from None
            rep.order.append(f"derivative {st.name} (integral would conflict)")

    # 3. resistors, 4. free bonds: arbitrary choices mark algebraic loops
    for r in graph.resistors:
        b = r.bonds[0]
        if b.effort_by is not None:
            continue
        a.touched = []
        try:
            a.set(b, r, r)  # resistance causality: R receives the flow and sets the effort
        except _Contradiction:
            a.touched = []
            a.set(b, b.other(r), r)
        rep.algebraic_loops.append(sorted({r.name} | {e.name for t in a.touched for e in (t.tail, t.head)}))
    for b in graph.bonds:
        if b.effort_by is None:
            a.touched = []
            a.set(b, b.tail, b.tail)
            rep.algebraic_loops.append(sorted({e.name for t in a.touched for e in (t.tail, t.head)}))

    # final check of every constraint law
    for el in graph.elements:
        try:
            left = [x for x in a._implied(el) if x[0].effort_by is None]
        except _Contradiction as c:
            raise CausalityConflict(c.message, c.elements) from None
        assert not left, f"unassigned bonds at {el.name}"

    for st in graph.storages:
        (rep.states if _is_integral(st) else rep.derivative).append(st.name)
    return rep
