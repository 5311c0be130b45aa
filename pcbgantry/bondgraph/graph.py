"""Bonds and the graph that holds elements and bonds."""

from __future__ import annotations

from typing import Iterable, Iterator

import sympy as sp

from .elements import C, Element, I, Junction, R, Se, Sf, Source, Storage, TwoPort


class BondGraphError(ValueError):
    """A malformed graph: unknown element, wrong number of ports, a two-port with both bonds in."""


class Bond:
    """A power bond from ``tail`` to ``head`` (the half arrow points at the head).

    ``effort_by`` is the causality: the end element that sets the bond's effort (the other end
    sets its flow). The causal stroke is drawn at the end away from ``effort_by``.
    """

    def __init__(self, index: int, tail: Element, head: Element, name: str | None = None):
        self.index = index
        self.tail = tail
        self.head = head
        self.name = name or str(index)
        self.effort_by: Element | None = None

    @property
    def effort(self) -> sp.Symbol:
        return sp.Symbol(f"e_{self.name}")

    @property
    def flow(self) -> sp.Symbol:
        return sp.Symbol(f"f_{self.name}")

    def other(self, el: Element) -> Element:
        if el is self.tail:
            return self.head
        if el is self.head:
            return self.tail
        raise BondGraphError(f"bond {self.name} does not touch element '{el.name}'")

    def sign_at(self, el: Element) -> int:
        """+1 when the bond's power points into ``el``, -1 when out of it."""
        return 1 if el is self.head else -1

    @property
    def causal_stroke_at(self) -> Element | None:
        """The end with the causal stroke: the element that receives the effort."""
        return None if self.effort_by is None else self.other(self.effort_by)

    def __repr__(self) -> str:
        c = "" if self.effort_by is None else f", effort by {self.effort_by.name}"
        return f"Bond({self.name}: {self.tail.name} -> {self.head.name}{c})"


class BondGraph:
    """Elements joined by bonds. ``add`` elements, ``connect(a, b)`` with power from a to b."""

    def __init__(self, name: str = "graph"):
        self.name = name
        self.elements: list[Element] = []
        self.bonds: list[Bond] = []
        self._by_name: dict[str, Element] = {}

    # -- building ---------------------------------------------------------------------------

    def add(self, *elements: Element) -> Element:
        for el in elements:
            if el.name in self._by_name:
                raise BondGraphError(f"two elements named '{el.name}'")
            self.elements.append(el)
            self._by_name[el.name] = el
        return elements[-1] if elements else None

    def connect(self, tail: Element | str, head: Element | str, name: str | None = None) -> Bond:
        """A bond with power from ``tail`` to ``head``; elements not yet in the graph are added."""
        t, h = self._resolve(tail), self._resolve(head)
        for el in (t, h):
            if el.max_ports is not None and len(el.bonds) >= el.max_ports:
                raise BondGraphError(f"element '{el.name}' ({el.kind}) takes {el.max_ports} bond(s)")
        b = Bond(len(self.bonds) + 1, t, h, name)
        if any(o.name == b.name for o in self.bonds):
            raise BondGraphError(f"two bonds named '{b.name}'")
        self.bonds.append(b)
        t.bonds.append(b)
        h.bonds.append(b)
        return b

    def chain(self, *elements: Element | str) -> list[Bond]:
        """Bonds a -> b -> c ... (power along the chain)."""
        return [self.connect(a, b) for a, b in zip(elements, elements[1:])]

    def _resolve(self, el: Element | str) -> Element:
        if isinstance(el, str):
            try:
                return self._by_name[el]
            except KeyError:
                raise BondGraphError(f"no element named '{el}'") from None
        if el.name not in self._by_name:
            self.add(el)
        elif self._by_name[el.name] is not el:
            raise BondGraphError(f"another element is already named '{el.name}'")
        return el

    # -- queries ----------------------------------------------------------------------------

    def __getitem__(self, name: str) -> Element:
        return self._by_name[name]

    def bond(self, name: str) -> Bond:
        for b in self.bonds:
            if b.name == name:
                return b
        raise KeyError(name)

    def of_kind(self, *classes: type) -> list[Element]:
        return [e for e in self.elements if isinstance(e, classes)]

    @property
    def sources(self) -> list[Source]:
        return self.of_kind(Se, Sf)  # type: ignore[return-value]

    @property
    def storages(self) -> list[Storage]:
        return self.of_kind(I, C)  # type: ignore[return-value]

    @property
    def resistors(self) -> list[R]:
        return self.of_kind(R)  # type: ignore[return-value]

    def __iter__(self) -> Iterator[Element]:
        return iter(self.elements)

    def check(self) -> None:
        """Structure: every one-port has one bond, two-ports one in and one out, junctions >= 2."""
        for el in self.elements:
            n = len(el.bonds)
            if isinstance(el, Junction):
                if n < 2:
                    raise BondGraphError(f"junction '{el.name}' has {n} bond(s); it needs at least 2")
            elif isinstance(el, TwoPort):
                ins = [b for b in el.bonds if b.head is el]
                outs = [b for b in el.bonds if b.tail is el]
                if len(ins) != 1 or len(outs) != 1:
                    raise BondGraphError(
                        f"{el.kind} '{el.name}' needs one bond in (port 1) and one bond out (port 2)")
            elif n != 1:
                raise BondGraphError(f"{el.kind} '{el.name}' has {n} bonds; a one-port takes exactly 1")

    def describe(self) -> str:
        lines = [f"bond graph '{self.name}': {len(self.elements)} elements, {len(self.bonds)} bonds"]
        for b in self.bonds:
            c = f"  (effort set by {b.effort_by.name})" if b.effort_by is not None else ""
            lines.append(f"  bond {b.name}: {b.tail!r} -> {b.head!r}{c}")
        return "\n".join(lines)


def ports(el: TwoPort) -> tuple[Bond, Bond]:
    """A two-port's (port 1, port 2): the bond into it and the bond out of it."""
    p1 = next(b for b in el.bonds if b.head is el)
    p2 = next(b for b in el.bonds if b.tail is el)
    return p1, p2


def elements_named(graph: BondGraph, names: Iterable[str]) -> list[Element]:
    return [graph[n] for n in names]
