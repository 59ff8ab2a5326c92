"""Information graphs as data: topologies → directed message edges.

An `Edge(src, dst, ...)` means agent `dst` receives agent `src`'s output, i.e. src ∈ N_dst
(1-based agent numbers). An undirected edge {i, j} is the two directed edges i→j, j→i.
Edge-list entries: `[i, j]`, `[i, j, delay]`, `[i, j, delay_ij, delay_ji]` (undirected
with different delays each way, as T_ij ≠ T_ji in the book) or `[i, j, {delay=…, weight=…}]`.

Switching graphs are a `Schedule` of phases (edge set + dwell time), repeated with the
period Σ dwell — `[agents.graph] schedule = [{ edges = [...], dwell = 1.0 }, ...]` — or a
function of t sampled on the step grid (`schedule_from_function`). The properties the
hypotheses A1–A5 are made of (balanced, weakly/strongly connected, undirected, unique
paths) are plain functions of an edge list at the end of this module; cosim.hypotheses
combines them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import networkx as nx

from . import limits as L
from .errors import BadInput
from .scenario import delay_value


@dataclass(frozen=True)
class Edge:
    src: int
    dst: int
    delay: Any = None          # DelaySpec or None (then the graph/network default)
    weight: float = 1.0
    undirected: bool = False   # part of an undirected pair (scattering needs the pair)


def topology_pairs(topology: str, n: int, directed: bool, p: float | None, seed: int | None,
                   where: str) -> list[tuple[int, int]]:
    """Node pairs (1-based) of a named topology; for undirected graphs one pair per edge."""
    if topology == "ring":
        if n < 2:
            raise BadInput(f"{where}: a ring needs n >= 2 agents")
        pairs = [(i, i % n + 1) for i in range(1, n + 1)]
        if n == 2 and not directed:
            pairs = [(1, 2)]
        # book convention for the directed ring (RC-1): agent i receives from i+1
        return [(j, i) for i, j in pairs] if directed else pairs
    if topology in ("line", "path"):
        return [(i, i + 1) for i in range(1, n)]
    if topology == "star":
        return [(1, i) for i in range(2, n + 1)]
    if topology == "complete":
        if directed:
            return [(i, j) for i in range(1, n + 1) for j in range(1, n + 1) if i != j]
        return [(i, j) for i in range(1, n + 1) for j in range(i + 1, n + 1)]
    if topology == "random":
        if p is None:
            raise BadInput(f"{where}: topology 'random' needs p (edge probability)")
        g = nx.gnp_random_graph(n, p, seed=seed if seed is not None else 0, directed=directed)
        return sorted((a + 1, b + 1) for a, b in g.edges())
    raise BadInput(f"{where}: unknown topology {topology!r}")


def parse_edge_list(entries: list[list[Any]], n: int, directed: bool, where: str) -> list[Edge]:
    edges: list[Edge] = []
    seen: set[tuple[int, int]] = set()
    for k, entry in enumerate(entries):
        here = f"{where}[{k}]"
        if not isinstance(entry, list) or len(entry) < 2:
            raise BadInput(f"{here} = {entry!r}: an edge is [i, j], [i, j, delay] or "
                           "[i, j, delay_ij, delay_ji]")
        i, j = entry[0], entry[1]
        for node in (i, j):
            if not isinstance(node, int) or not 1 <= node <= n:
                raise BadInput(f"{here} = {entry!r}: agent {node!r} is not in 1..{n}")
        if i == j:
            raise BadInput(f"{here} = {entry!r}: a self-loop is not an edge")
        rest = entry[2:]
        weight = 1.0
        d_ij = d_ji = None
        if rest and isinstance(rest[0], dict):
            opts = dict(rest[0])
            weight = opts.pop("weight", 1.0)
            if isinstance(weight, bool) or not isinstance(weight, (int, float)) \
                    or not math.isfinite(weight):
                raise BadInput(f"{here}.weight = {weight!r}: expected a finite number")
            weight = float(weight)
            d_ij = opts.pop("delay", None)
            d_ji = opts.pop("delay_back", d_ij)
            if opts:
                raise BadInput(f"{here}: unknown edge option {sorted(opts)[0]!r} "
                               "(known: delay, delay_back, weight)")
        elif rest:
            d_ij = rest[0]
            d_ji = rest[1] if len(rest) > 1 else d_ij
            if len(rest) > 2:
                raise BadInput(f"{here} = {entry!r}: too many entries")
        # a delay here is checked like any `delay = …` key (a number or a model table)
        d_ij = None if d_ij is None else delay_value(d_ij, f"{here}.delay")
        d_ji = None if d_ji is None else delay_value(d_ji, f"{here}.delay")
        pair = (i, j) if directed else (min(i, j), max(i, j))
        if pair in seen:
            raise BadInput(f"{here} = {entry!r}: edge {i}-{j} is listed twice")
        seen.add(pair)
        if directed:
            if len(rest) > 1 and not isinstance(rest[0], dict):
                raise BadInput(f"{here} = {entry!r}: a directed edge takes one delay")
            edges.append(Edge(i, j, d_ij, weight))
        else:
            edges.append(Edge(i, j, d_ij, weight, True))
            edges.append(Edge(j, i, d_ji, weight, True))
    return edges


def graph_edges(spec, n: int, where: str = "agents.graph", entries=None) -> list[Edge]:
    """Directed message edges of one graph (a `GraphSpec`, or `entries` of a schedule phase)."""
    if entries is not None:
        return parse_edge_list(entries, n, spec.directed, where)
    if spec.topology == "edges":
        if spec.edges is None:
            raise BadInput(f"{where}: give edges = [[i, j], ...] or a topology "
                           "(ring, line, star, complete, random)")
        return parse_edge_list(spec.edges, n, spec.directed, f"{where}.edges")
    pairs = topology_pairs(spec.topology, n, spec.directed, spec.p, spec.seed, where)
    links = len(pairs) * (1 if spec.directed else 2)
    if links > L.MAX_EDGES:
        raise BadInput(f"{where}.topology = {spec.topology!r}: {links} directed edges for n = {n} "
                       f"agents is more than the limit of {L.MAX_EDGES} (one link each); use fewer "
                       "agents or a sparser topology")
    return parse_edge_list([[i, j] for i, j in pairs], n, spec.directed, where)


def to_networkx(edges: list[Edge], n: int) -> nx.DiGraph:
    g = nx.DiGraph()
    g.add_nodes_from(range(1, n + 1))
    for e in edges:
        g.add_edge(e.src, e.dst, weight=e.weight)
    return g


# -- switching schedules -----------------------------------------------------------------

@dataclass(frozen=True)
class Phase:
    """One phase of a switching schedule: these edges are active for `dwell` seconds."""

    edges: tuple[Edge, ...]
    dwell: float


class Schedule:
    """A switching graph: phases with dwell times, repeated (periodic) or held at the end.

    `periodic=True` (what `[agents.graph] schedule = [...]` means) repeats the phases with
    period Σ dwell; `periodic=False` keeps the last phase for ever (a function of t sampled
    over a horizon, see `schedule_from_function`).
    """

    def __init__(self, phases: list[Phase] | list[tuple[list[Edge], float]], periodic: bool = True):
        self.phases = [p if isinstance(p, Phase) else Phase(tuple(p[0]), float(p[1])) for p in phases]
        if not self.phases:
            raise BadInput("a switching schedule needs at least one phase")
        for k, p in enumerate(self.phases):
            if not (p.dwell > 0 and math.isfinite(p.dwell) or (not periodic and k == len(self.phases) - 1)):
                raise BadInput(f"schedule phase {k}: dwell = {p.dwell!r} must be a positive number of s")
        self.periodic = periodic
        self.period = sum(p.dwell for p in self.phases) if periodic else None

    def starts(self) -> list[float]:
        out, t = [], 0.0
        for p in self.phases:
            out.append(t)
            t += p.dwell
        return out

    def phase_at(self, t: float) -> int:
        """Index of the phase active at time t."""
        if self.periodic:
            t = t % self.period
        for k, (t0, p) in enumerate(zip(self.starts(), self.phases)):
            if t < t0 + p.dwell:
                return k
        return len(self.phases) - 1

    def edges_at(self, t: float) -> tuple[Edge, ...]:
        return self.phases[self.phase_at(t)].edges

    def union(self) -> list[Edge]:
        """Every distinct directed edge of the schedule (first occurrence kept)."""
        seen: dict[tuple[int, int], Edge] = {}
        for p in self.phases:
            for e in p.edges:
                seen.setdefault((e.src, e.dst), e)
        return list(seen.values())

    def link_windows(self) -> dict[tuple[int, int], tuple[list[list[float]], float | None]]:
        """Per directed edge: its active windows [[t_on, t_off], ...] and the repeat period
        (None: not repeated) — the `active`/`period` of the link that carries the edge."""
        out: dict[tuple[int, int], list[list[float]]] = {}
        for t0, p in zip(self.starts(), self.phases):
            for e in p.edges:
                ws = out.setdefault((e.src, e.dst), [])
                t1 = t0 + p.dwell
                if ws and abs(ws[-1][1] - t0) < 1e-12:
                    ws[-1][1] = t1          # merge adjacent windows
                else:
                    ws.append([t0, t1])
        return {k: (v, self.period) for k, v in out.items()}


def schedule_from_spec(spec, n: int, where: str = "agents.graph") -> Schedule | None:
    """The periodic Schedule of a GraphSpec with `schedule = [{edges, dwell}, ...]`, or None."""
    if not getattr(spec, "schedule", None):
        return None
    return Schedule([Phase(tuple(graph_edges(spec, n, f"{where}.schedule[{k}].edges", ph.edges)),
                           float(ph.dwell)) for k, ph in enumerate(spec.schedule)], periodic=True)


def schedule_from_function(fn: Callable[[float], list], n: int, directed: bool, step: float,
                           horizon: float, where: str = "schedule function") -> Schedule:
    """Sample a switching graph given as a function of t on the step grid over [0, horizon).

    `fn(t)` returns the edge list active at t (entries as in an edge list: [i, j], …).
    Consecutive samples with the same edges are merged into one phase; the last phase is
    held after the horizon (periodic=False).
    """
    if not (step > 0 and horizon > 0):
        raise BadInput(f"{where}: step and horizon must be > 0")
    k_end = int(math.ceil(horizon / step - 1e-9))
    if k_end > L.MAX_SCHEDULE_SAMPLES:
        raise BadInput(f"{where}: sampled on every step, {k_end} steps is more than the limit of "
                       f"{L.MAX_SCHEDULE_SAMPLES:.0e}; use a longer step or a schedule of phases")
    phases: list[Phase] = []
    last_key = None
    for k in range(k_end):
        t = k * step
        entries = fn(t)
        edges = tuple(parse_edge_list([list(e) for e in entries], n, directed, f"{where}(t={t:g})"))
        key = tuple(sorted((e.src, e.dst, repr(e.delay), e.weight) for e in edges))
        if key == last_key:
            p = phases[-1]
            phases[-1] = Phase(p.edges, p.dwell + step)
        else:
            phases.append(Phase(edges, step))
            last_key = key
    return Schedule(phases, periodic=False)


def load_function(path: str, where: str = "schedule") -> Callable:
    """Import a 'module:function' path (a switching schedule as a function of t)."""
    import importlib
    mod, _, attr = path.partition(":")
    if not mod or not attr:
        raise BadInput(f"{where} = {path!r}: write 'module:function'")
    try:
        fn = getattr(importlib.import_module(mod), attr)
    except (ImportError, AttributeError) as exc:
        raise BadInput(f"{where} = {path!r}: cannot import it: {exc}") from None
    if not callable(fn):
        raise BadInput(f"{where} = {path!r} is not callable")
    return fn


# -- graph properties (the hypotheses A1–A5 are built from these; cosim.hypotheses) ------

def weighted_degrees(edges: list[Edge], n: int) -> tuple[list[float], list[float]]:
    """(in-weight, out-weight) of nodes 1..n (index 0 unused)."""
    inw = [0.0] * (n + 1)
    outw = [0.0] * (n + 1)
    for e in edges:
        inw[e.dst] += e.weight
        outw[e.src] += e.weight
    return inw, outw


def unbalanced_nodes(edges: list[Edge], n: int, tol: float = 1e-12) -> list[int]:
    """Nodes whose weighted in-degree differs from their weighted out-degree."""
    inw, outw = weighted_degrees(edges, n)
    return [i for i in range(1, n + 1) if abs(inw[i] - outw[i]) > tol * max(1.0, inw[i], outw[i])]


def is_balanced(edges: list[Edge], n: int) -> bool:
    return not unbalanced_nodes(edges, n)


def asymmetric_edges(edges: list[Edge]) -> list[tuple[int, int]]:
    """Directed edges without a reverse edge of the same weight (empty: undirected)."""
    w = {(e.src, e.dst): e.weight for e in edges}
    return [(a, b) for (a, b), x in w.items() if (b, a) not in w or abs(w[(b, a)] - x) > 1e-12 * max(1, abs(x))]


def is_undirected(edges: list[Edge]) -> bool:
    return not asymmetric_edges(edges)


def is_weakly_connected(edges: list[Edge], n: int) -> bool:
    return n == 1 or nx.is_weakly_connected(to_networkx(edges, n))


def is_strongly_connected(edges: list[Edge], n: int) -> bool:
    return n == 1 or nx.is_strongly_connected(to_networkx(edges, n))


def components(edges: list[Edge], n: int) -> list[list[int]]:
    """Weakly connected components (sorted)."""
    return sorted(sorted(c) for c in nx.weakly_connected_components(to_networkx(edges, n)))


def non_unique_pair(edges: list[Edge], n: int) -> tuple[int, int] | None:
    """A pair (i, j) of distinct nodes joined by more than one directed simple path, or None.

    For an undirected graph (every edge both ways) this is "not a tree"; a directed ring
    has exactly one path between any ordered pair. Pairs without any path are not counted
    here (that is connectivity).
    """
    g = to_networkx(edges, n)
    if is_undirected(edges):
        und = nx.Graph(g)
        if nx.is_connected(und) if n > 1 else True:
            if und.number_of_edges() == n - 1:
                return None
            cyc = nx.cycle_basis(und)
            if cyc:
                c = cyc[0]
                return (c[0], c[1])
    from itertools import islice
    for i in range(1, n + 1):
        for j in range(1, n + 1):
            if i != j and len(list(islice(nx.all_simple_paths(g, i, j), 2))) > 1:
                return (i, j)
    return None


def has_unique_paths(edges: list[Edge], n: int) -> bool:
    return non_unique_pair(edges, n) is None
