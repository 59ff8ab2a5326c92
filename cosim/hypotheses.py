"""Which of the graph hypotheses A1–A5 hold, and therefore which theorems apply.

Chopra & Spong, "Passivity-Based Control of Multi-Agent Systems", §2 (assumptions A1–A5):

  A1  weakly connected pointwise in time and balanced (hence strongly connected)
  A2  balanced pointwise in time, and jointly connected across an infinite sequence of
      bounded, non-overlapping intervals
  A3  A1 and a unique path between any two distinct nodes
  A4  weakly connected pointwise in time and undirected
  A5  A4 and a unique path between any two nodes

  Thm 2  linear coupling, fixed graph, no delays                    A1
  Thm 3  linear coupling, switching graph / time-varying K(t)       A1 at every instant
  Thm 4  linear coupling, switching graph / K(t)                    A2
  Thm 5  linear coupling with constant delays (also the r-form      A3
         tracking law of §4, (60)–(63))
  Thm 6  nonlinear passive (dynamic) coupling χ, no delays          A4 (stability)
  Thm 7  static nonlinear coupling φ, no delays                     A4 (synchronization)
  Thm 8  scattering channel, dynamic χ, any constant delays         A5 (stability)
  Thm 9  scattering channel, static φ, any constant delays          A5

`check_hypotheses(edges_or_schedule, n)` evaluates the graph (a list of directed
`cosim.graph.Edge`s, a `Schedule`, or a list of (edges, dwell) phases) and returns a
`HypothesisReport`; `.format()` is the text `cosim check` prints. Pass the coupling law
(`law=`: an entry-point name, "module:Class" or the class) to mark the theorems that
concern it — the law says which through its `theorems(setting)` class method (the
plug-in API, `cosim.controller`), so a user's law needs no change here;
`check_plan(plan)` does all of that for a resolved scenario.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Sequence

from . import graph as G
from .graph import Edge, Schedule

THEOREMS = {
    "2": "fixed balanced graph, linear coupling u_i = K Σ (y_j − y_i)",
    "3": "switching graph / time-varying K(t), balanced and connected at every instant",
    "4": "switching graph / K(t), jointly connected over intervals",
    "5": "constant delays, linear coupling u_i = K Σ (y_j(t − T_ji) − y_i)",
    "6": "nonlinear passive coupling χ (dynamic), undirected",
    "7": "static nonlinear coupling φ, undirected: output synchronization",
    "8": "scattering channel, dynamic χ: stable for any constant delays",
    "9": "scattering channel, static φ: stable, (y_js − y_i)ᵀφ → 0",
}



@dataclass(frozen=True)
class TheoremSetting:
    """What a law is told when `cosim check` asks which theorems speak about it."""

    scattering: bool                       # the edges carry scattering channels
    delays: bool                           # some edge is delayed (or not constant)
    switching: bool                        # the graph or the gain switches
    params: Mapping[str, Any]              # the law's parameters (of agent 1)
    plants: Sequence[Mapping[str, Any]] = ()   # per agent: plant parameters (FMU defaults filled)
    starts: Sequence[Mapping[str, Any]] = ()   # per agent: plant start values (FMU defaults filled)


@dataclass
class Check:
    holds: bool
    reason: str

    def as_dict(self) -> dict:
        return {"holds": self.holds, "reason": self.reason}


@dataclass
class TheoremCheck:
    theorem: str
    title: str
    applies: bool
    reasons: list[str] = field(default_factory=list)
    relevant: bool = False

    def as_dict(self) -> dict:
        return {"theorem": self.theorem, "title": self.title, "applies": self.applies,
                "reasons": list(self.reasons), "relevant": self.relevant}


@dataclass
class HypothesisReport:
    n: int
    switching: bool
    properties: dict[str, Check]
    assumptions: dict[str, Check]
    theorems: list[TheoremCheck]
    law: str | None = None
    notes: list[str] = field(default_factory=list)

    def holds(self, name: str) -> bool:
        return self.assumptions[name].holds

    def theorem(self, number: str) -> TheoremCheck:
        return next(t for t in self.theorems if t.theorem == str(number))

    def applicable(self) -> list[str]:
        return [t.theorem for t in self.theorems if t.applies]

    def as_dict(self) -> dict:
        return {"n": self.n, "switching": self.switching, "law": self.law,
                "properties": {k: v.as_dict() for k, v in self.properties.items()},
                "assumptions": {k: v.as_dict() for k, v in self.assumptions.items()},
                "theorems": [t.as_dict() for t in self.theorems], "notes": list(self.notes)}

    def format(self) -> str:
        yes = lambda b: "yes" if b else "no "
        lines = [f"graph hypotheses ({self.n} agents, "
                 f"{'switching' if self.switching else 'fixed'} graph):"]
        for k, c in self.properties.items():
            lines.append(f"  {k.replace('_', ' '):20s} {yes(c.holds)}  {c.reason}")
        lines.append("assumptions:")
        for k, c in self.assumptions.items():
            lines.append(f"  {k}  {yes(c.holds)}  {c.reason}")
        rel = [t for t in self.theorems if t.relevant]
        other = [t for t in self.theorems if not t.relevant]
        lines.append(f"theorems for the coupling law {self.law!r}:" if self.law else "theorems:")
        for t in (rel if self.law else self.theorems):
            lines.append(self._theorem_line(t))
        if self.law and not rel:
            lines.append("  (no theorem of Chopra & Spong covers this law)")
        if self.law and other:
            lines.append("other theorems on this graph (other coupling laws):")
            for t in other:
                lines.append(f"  Theorem {t.theorem}: "
                             + ("applies" if t.applies else f"no — {t.reasons[0]}"))
        for n in self.notes:
            lines.append(f"note: {n}")
        return "\n".join(lines)

    @staticmethod
    def _theorem_line(t: TheoremCheck) -> str:
        mark = "applies        " if t.applies else "does not apply "
        s = f"  Theorem {t.theorem}: {mark} — {t.title}"
        for r in t.reasons:
            s += f"\n      {'✓' if t.applies else '✗'} {r}"
        return s


# -- evaluation --------------------------------------------------------------------------

def _phases(edges_or_schedule) -> tuple[list[tuple[list[Edge], float]], bool, Schedule | None]:
    if isinstance(edges_or_schedule, Schedule):
        s = edges_or_schedule
        return [(list(p.edges), p.dwell) for p in s.phases], True, s
    items = list(edges_or_schedule)
    if items and isinstance(items[0], tuple) and len(items[0]) == 2 and isinstance(items[0][0], (list, tuple)):
        s = Schedule([(list(e), float(d)) for e, d in items], periodic=True)
        return [(list(e), float(d)) for e, d in items], True, s
    return [(list(items), math.inf)], False, None


def _edge(e) -> Edge:
    if isinstance(e, Edge):
        return e
    if isinstance(e, Mapping):
        return Edge(int(e["src"]), int(e["dst"]), e.get("delay"), float(e.get("weight", 1.0)))
    return Edge(int(e.src), int(e.dst), getattr(e, "delay", None), float(getattr(e, "weight", 1.0)))


def _delay_seconds(d, default) -> tuple[float | None, bool]:
    """(constant delay in s or None, is constant)."""
    d = default if d is None else d
    if d is None:
        return 0.0, True
    if isinstance(d, (int, float)):
        return float(d), True
    model = getattr(d, "model", None) if not isinstance(d, Mapping) else d.get("model")
    if model == "constant":
        return float(getattr(d, "delay", None) if not isinstance(d, Mapping) else d.get("delay", 0.0)), True
    return None, False


def _fmt_nodes(ns: Iterable[int]) -> str:
    return ", ".join(str(x) for x in ns)


def _props(edges: list[Edge], n: int) -> dict[str, Check]:
    unb = G.unbalanced_nodes(edges, n)
    asym = G.asymmetric_edges(edges)
    comps = G.components(edges, n)
    weak = len(comps) == 1
    strong = G.is_strongly_connected(edges, n)
    pair = G.non_unique_pair(edges, n) if weak else None
    inw, outw = G.weighted_degrees(edges, n)
    return {
        "balanced": Check(not unb, "weighted in-degree = out-degree at every node" if not unb else
                          f"in ≠ out weight at node(s) {_fmt_nodes(unb)} (e.g. node {unb[0]}: "
                          f"in {inw[unb[0]]:g}, out {outw[unb[0]]:g})"),
        "weakly_connected": Check(weak, "one component" if weak else
                                  f"{len(comps)} components: " + " | ".join("{" + _fmt_nodes(c) + "}" for c in comps)),
        "strongly_connected": Check(strong, "every node reaches every node along the edges"
                                    if strong else "some node cannot reach another along the edge directions"),
        "undirected": Check(not asym, "every edge has its reverse with the same weight" if not asym else
                            f"edge {asym[0][0]}->{asym[0][1]} has no reverse of equal weight"),
        "unique_paths": Check(weak and pair is None,
                              ("one simple path between any two nodes" if weak and pair is None else
                               "not connected" if not weak else
                               f"more than one path from {pair[0]} to {pair[1]}")),
    }


def _joint(phases: list[tuple[list[Edge], float]], n: int, periodic: bool) -> Check:
    union = [e for es, _ in phases for e in es]
    if G.is_weakly_connected(union, n):
        if periodic:
            return Check(True, "the union over each period (Σ dwell) is connected, and the period repeats")
        return Check(True, "the union over the schedule's horizon is connected (the schedule is not "
                           "periodic: A2 asks for infinitely many such intervals)")
    comps = G.components(union, n)
    return Check(False, "even the union of all phases has " + f"{len(comps)} components: "
                 + " | ".join("{" + _fmt_nodes(c) + "}" for c in comps))


def check_hypotheses(edges_or_schedule, n: int, *, law: Any = None,
                     scattering: bool = False, default_delay: Any = None,
                     gain: Any = None, chi: str | None = None,
                     lossy: bool = False, params: Mapping[str, Any] | None = None,
                     plants: Sequence[Mapping[str, Any]] = (),
                     starts: Sequence[Mapping[str, Any]] = ()) -> HypothesisReport:
    """Evaluate A1–A5 for a graph and say which of Theorems 2–9 apply, with reasons.

    edges_or_schedule  list of directed Edges (an undirected edge is both directions),
                       a `Schedule`, or [(edges, dwell), ...] phases (periodic)
    law                the coupling law (entry-point name, "module:Class" or class); its
                       `theorems(setting)` marks the relevant theorems and adds notes
    scattering         the edges carry scattering channels
    default_delay      the delay of edges whose delay is None (graph/network default)
    gain               K of the law (number or table) — Theorems 2 and 5 need it constant
    chi                χ of nonlinear_sync ("spring_damper" = dynamic: Theorem 6 / 8)
    lossy              the links drop messages (every theorem assumes they do not)
    params             the law's parameters (gain and chi are shorthands for K and chi)
    plants, starts     per agent: the plants' parameters and start values
    """
    phases, switching, sched = _phases(edges_or_schedule)
    phases = [([_edge(e) for e in es], d) for es, d in phases]
    per_phase = [_props(es, n) for es, _ in phases]
    union = [e for es, _ in phases for e in es]
    props = dict(per_phase[0]) if not switching else {}
    if switching:
        def all_of(key: str, label: str) -> Check:
            bad = [k for k, p in enumerate(per_phase) if not p[key].holds]
            return Check(not bad, f"{label} in every phase" if not bad else
                         f"not in phase {bad[0]}: {per_phase[bad[0]][key].reason}")
        props["balanced"] = all_of("balanced", "balanced")
        props["weakly_connected"] = all_of("weakly_connected", "weakly connected")
        props["strongly_connected"] = all_of("strongly_connected", "strongly connected")
        props["undirected"] = all_of("undirected", "undirected")
        props["unique_paths"] = all_of("unique_paths", "unique paths")
    props["jointly_connected"] = _joint(phases, n, sched.periodic if sched else True) if switching else \
        Check(per_phase[0]["weakly_connected"].holds,
              "fixed graph: jointly connected over any interval iff connected")

    bal, weak = props["balanced"], props["weakly_connected"]
    und, uniq = props["undirected"], props["unique_paths"]
    A: dict[str, Check] = {}
    A["A1"] = Check(bal.holds and weak.holds,
                    "balanced and weakly connected" + (" at every instant" if switching else "")
                    if bal.holds and weak.holds else
                    ("not balanced: " + bal.reason) if not bal.holds else ("not connected: " + weak.reason))
    A["A2"] = Check(bal.holds and props["jointly_connected"].holds,
                    "balanced pointwise and jointly connected over intervals"
                    if bal.holds and props["jointly_connected"].holds else
                    ("not balanced: " + bal.reason) if not bal.holds else
                    ("not jointly connected: " + props["jointly_connected"].reason))
    A["A3"] = Check(A["A1"].holds and uniq.holds,
                    "A1 and unique paths" if A["A1"].holds and uniq.holds else
                    ("A1 fails" if not A["A1"].holds else "paths not unique: " + uniq.reason))
    A["A4"] = Check(und.holds and weak.holds,
                    "undirected and weakly connected" if und.holds and weak.holds else
                    ("not undirected: " + und.reason) if not und.holds else ("not connected: " + weak.reason))
    A["A5"] = Check(A["A4"].holds and uniq.holds,
                    "A4 and unique paths (a tree)" if A["A4"].holds and uniq.holds else
                    ("A4 fails" if not A["A4"].holds else "not a tree: " + uniq.reason))

    # delays
    secs, constant = [], True
    for e in union:
        d, c = _delay_seconds(e.delay, default_delay)
        constant &= c
        secs.append(d)
    has_delay = (not constant) or any((d or 0) > 0 for d in secs)
    max_delay = max((d for d in secs if d is not None), default=0.0)
    gain_varies = isinstance(gain if gain is not None else (params or {}).get("K"), Mapping)

    th: list[TheoremCheck] = []

    def add(num: str, need: str, extra: list[tuple[bool, str]]):
        a = A[need]
        fails = [] if a.holds else [f"{need} fails: {a.reason}"]
        fails += [why for cond, why in extra if not cond]
        if lossy:
            fails.append("the links lose messages; every theorem assumes lossless links")
        reasons = fails if fails else [f"{need} holds: {a.reason}"]
        th.append(TheoremCheck(num, THEOREMS[num], not fails, reasons))

    no_delay = (not has_delay, f"the graph has delays (up to {max_delay:g} s) — Theorem 5 (linear, A3) "
                              "or 8/9 (scattering, A5) cover delays"
                if constant else "the graph has non-constant delays")
    fixed = (not switching, "the graph switches; this theorem is for a fixed graph")
    not_sc = (not scattering, "the edges are scattering channels (Theorems 8/9)")
    add("2", "A1", [fixed, no_delay, (not gain_varies, "K varies in time (Theorems 3/4)"), not_sc])
    add("3", "A1", [no_delay, not_sc])
    add("4", "A2", [no_delay, not_sc])
    add("5", "A3", [fixed, (constant, "the delays are not constant (Theorem 5 assumes constant delays)"),
                    (not gain_varies, "K varies in time"), not_sc])
    add("6", "A4", [fixed, no_delay, not_sc])
    add("7", "A4", [fixed, no_delay, not_sc])
    sc = (scattering, "the edges are not scattering channels (set graph.scattering = { b = … })")
    cd = (constant, "the delays are not constant; with jitter the wave buffers only approximate "
                    "a passive channel")
    add("8", "A5", [fixed, sc, cd])
    add("9", "A5", [fixed, sc, cd])

    relevant: tuple[str, ...] = ()
    notes: list[str] = []
    label = None
    if law is not None:
        cls = _law_class(law)
        label = law if isinstance(law, str) else f"{cls.__module__}:{cls.__qualname__}"
        p = dict(params or {})
        if gain is not None:
            p.setdefault("K", gain)
        if chi is not None:
            p.setdefault("chi", chi)
        relevant, law_notes = cls.theorems(TheoremSetting(scattering, has_delay, switching or gain_varies,
                                                          p, list(plants), list(starts)))
        notes += list(law_notes)
    for t in th:
        t.relevant = t.theorem in relevant
    return HypothesisReport(n, switching, props, A, th, label, notes)


def _law_class(law):
    if isinstance(law, str):
        from .controller import load_controller_class
        return load_controller_class(law)
    return law


def check_plan(plan) -> HypothesisReport:
    """The report for a resolved scenario with an [agents] section (`cosim check`)."""
    sc = plan.scenario
    a = sc.agents
    g = a.graph
    n = a.n
    sched = G.schedule_from_spec(g, n)
    fn = getattr(g, "schedule_function", None)       # a switching graph as a function of t
    if sched is None and fn:
        sched = G.schedule_from_function(G.load_function(fn, "agents.graph.schedule_function"), n,
                                         g.directed, plan.clock.time(plan.step),
                                         plan.clock.time(plan.stop))
    default = g.delay if g.delay is not None else sc.network.delay
    graph_arg = sched if sched is not None else G.graph_edges(g, n)
    lossy = (g.loss if g.loss is not None else sc.network.loss) is not None
    ctrl = {c.name: c for c in plan.controllers}
    first = ctrl.get(plan.agents["controllers"][0])
    plants, starts = _plant_values(plan)
    report = check_hypotheses(graph_arg, n, law=first.cls if first else a.controller.plugin,
                              scattering=g.scattering is not None, default_delay=default,
                              lossy=lossy, params=first.params if first else a.controller.parameters,
                              plants=plants, starts=starts)
    report.law = a.controller.plugin
    hist = sc.network.initial_history
    if any(t.relevant and t.theorem == "5" for t in report.theorems):
        report.notes.append(f"initial history '{hist}': it fixes the consensus value of the delayed "
                            "coupling (docs/theory.md §3)")
    return report


def _plant_values(plan) -> tuple[list[dict], list[dict]]:
    """Per agent: plant parameters and start values, the FMU's own defaults filled in."""
    plants, starts = [], []
    for p in plan.plants:
        if p.name not in plan.agents["plants"]:
            continue
        defaults = {v.name: v.start for v in p.md.modelVariables if v.start is not None}
        plants.append({**defaults, **p.parameters})
        starts.append({**defaults, **p.start})
    return plants, starts


def check_scenario(path, overrides: Sequence[str] = ()) -> HypothesisReport:
    """Load, resolve and check a scenario file."""
    from .resolve import resolve
    from .scenario import load_scenario
    scenario, raw = load_scenario(path, list(overrides))
    return check_plan(resolve(scenario, path, raw))
