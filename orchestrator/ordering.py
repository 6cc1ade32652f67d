"""The Gauss-Seidel execution order: derived from the connections, or given and checked.

Under Gauss-Seidel (docs/timing.md) the components' inputs are set, and their
feedthrough outputs read again, in an *execution order*: a component gets the values
of ``t_k`` of the components before it, and from those after it the values they had
before their inputs of ``t_k`` were set. Only connections from an output that depends on
its component's inputs (direct feedthrough, as the model description's ``ModelStructure``
says) constrain the order: an output that depends on no input (a plant's state) has its
exact value of ``t_k`` before any input is set, so a cycle through it is no algebraic loop
and any order reads it right. A constraining connection whose reader comes no later than
its writer is called *backward*.

* A connection may be designated ``feedback=True``: the place where a cycle is broken.
* Without a given order, the order is the topological sort of the connection graph after
  removing the feedback connections (ties keep the order in which the components were
  added). A cycle left is refused with :class:`AlgebraicLoopError`, naming the cycle.
* A given order must name every component once. It is refused (:class:`OrderError`) when
  a backward connection is not forced by a cycle: a connection that is neither designated
  feedback nor on a cycle of the non-feedback connections (the message names the cycle
  through it that a feedback connection already breaks, or says none passes), or when a
  designated feedback connection is forward in the order. So in the closed loop
  estimator -> controller -> plant -> estimator, the order estimator, controller, plant
  is accepted as is.
"""

from __future__ import annotations

from collections import deque
from typing import Optional, Sequence

from .errors import AlgebraicLoopError, OrderError, suggest
from .system import System

__all__ = ["derive_order", "check_order"]


def orders(system: System, c) -> bool:
    """Whether a connection constrains the order: its output depends on an input of its component
    (direct feedthrough, by the model description). An output that depends on no input has its
    value of t_k before any input is set, so any reader sees it exactly, wherever it stands."""
    info = system.info(c.start_component)
    deps = info.inputs_of(c.start_variable)
    if deps is None:
        return any(v.causality == "input" for v in info.variables.values())
    return bool(deps)


def _edges(system: System, with_feedback: bool) -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {name: set() for name in system.components}
    for c in system.connections:
        if c.start_component != c.end_component and (with_feedback or not c.feedback) and orders(system, c):
            graph[c.start_component].add(c.end_component)
    return graph


def _path(graph: dict[str, set[str]], src: str, dst: str, names: Sequence[str]) -> Optional[list[str]]:
    """Shortest path src -> dst (breadth first, deterministic)."""
    rank = {n: i for i, n in enumerate(names)}
    prev: dict[str, Optional[str]] = {src: None}
    queue = deque([src])
    while queue:
        node = queue.popleft()
        if node == dst:
            out = [node]
            while prev[out[-1]] is not None:
                out.append(prev[out[-1]])
            return out[::-1]
        for nxt in sorted(graph[node], key=rank.__getitem__):
            if nxt not in prev:
                prev[nxt] = node
                queue.append(nxt)
    return None


def _refuse_self_loops(system: System) -> None:
    """A component's output connected to its own input through its direct feedthrough: a one-component
    algebraic loop (no order can resolve it), refused unless designated ``feedback``."""
    for c in system.connections:
        if c.start_component == c.end_component and not c.feedback and orders(system, c):
            raise AlgebraicLoopError(
                f"{c} connects component {c.start_component!r} to itself, and that output depends on that input "
                "at the same time (direct feedthrough): an algebraic loop; mark the connection with "
                "connect(..., feedback=True) to give the input the previous step's value, or remove it",
                component=c.start_component)


def derive_order(system: System) -> list[str]:
    """Topological order of the feedthrough connections (see :func:`orders`), without the feedback ones.

    Ties keep the order in which components were added.

    Raises
    ------
    AlgebraicLoopError
        If a cycle remains, naming it.
    """
    _refuse_self_loops(system)
    names = list(system.components)
    graph = _edges(system, with_feedback=False)
    indeg = {n: 0 for n in names}
    for src in names:
        for dst in graph[src]:
            indeg[dst] += 1
    order: list[str] = []
    ready = [n for n in names if indeg[n] == 0]
    rank = {n: i for i, n in enumerate(names)}
    while ready:
        ready.sort(key=rank.__getitem__)
        node = ready.pop(0)
        order.append(node)
        for dst in graph[node]:
            indeg[dst] -= 1
            if indeg[dst] == 0:
                ready.append(dst)
    if len(order) < len(names):
        left = [n for n in names if n not in order]
        cycle = None
        for a in left:
            for b in sorted(graph[a] & set(left), key=rank.__getitem__):
                cycle = _path(graph, b, a, names)
                if cycle:
                    cycle = [a] + cycle
                    break
            if cycle:
                break
        text = " -> ".join(cycle) if cycle else ", ".join(left)
        raise AlgebraicLoopError(
            f"the connections form a cycle with no feedback connection to break it: {text}; mark one of its "
            "connections with connect(..., feedback=True) or give an execution order",
            component=cycle[0] if cycle else None)
    return order


def check_order(system: System, order: Sequence[str]) -> list[str]:
    """Check a given Gauss-Seidel execution order against the rule of the module docstring.

    Returns
    -------
    list of str
        The order.

    Raises
    ------
    OrderError
        Naming the connection and the cycle that make the order impossible.
    """
    _refuse_self_loops(system)
    names = list(system.components)
    order = list(order)
    for name in order:
        if name not in system.components:
            raise OrderError(f"execution order names {name!r}, which is not a component"
                             + suggest(name, names), component=name)
    dup = [n for n in dict.fromkeys(order) if order.count(n) > 1]
    if dup:
        raise OrderError(f"execution order names {', '.join(dup)} more than once", component=dup[0])
    missing = [n for n in names if n not in order]
    if missing:
        raise OrderError(f"execution order {', '.join(order)} leaves out {', '.join(missing)}",
                         component=missing[0])
    pos = {n: i for i, n in enumerate(order)}
    full = _edges(system, with_feedback=True)
    cut = _edges(system, with_feedback=False)
    shown = ", ".join(order)
    for c in system.connections:
        w, r = c.start_component, c.end_component
        if w == r or not orders(system, c):
            continue  # an output that depends on no input is exact wherever its reader stands
        where = dict(component=r, variable=c.end_variable)
        if pos[r] > pos[w]:
            if c.feedback:
                raise OrderError(f"execution order {shown} steps {w} before {r}, so {c} would carry this step's "
                                 f"value, but the connection is marked feedback (one step delay); step {r} before "
                                 f"{w} or drop feedback=True", **where)
            continue
        if c.feedback:
            continue
        if _path(cut, r, w, names) is not None:
            continue  # on a cycle that must be broken somewhere: the order breaks it here
        cycle = _path(full, r, w, names)
        if cycle is not None:
            cyc = " -> ".join([w] + cycle)
            breaks = [str(f) for f in system.connections if f.feedback and f.start_component in cycle + [w]
                      and f.end_component in cycle + [w]]
            raise OrderError(
                f"execution order {shown} makes {r} read {c.start} of the previous step, but the cycle {cyc} is "
                f"already broken by the feedback connection {', '.join(breaks)}; step {w} before {r}", **where)
        raise OrderError(f"execution order {shown} makes {r} read {c.start} of the previous step, but no cycle "
                         f"passes through {c}, so nothing forces that delay; step {w} before {r}", **where)
    return order
