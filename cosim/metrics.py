"""Metrics and the verdict of a multi-agent run: pure functions over the results table.

`compute_metrics(table, info)` takes the results (a pyarrow Table or a dict of numpy
columns: "time", "<component>.<variable>", vector ports as "<component>.<port>[k]") and
an `AgentsInfo` (agents, plant and controller names, output variables, edges with their
delays and weights, the step) and returns a JSON-ready dict — what run.json "metrics"
holds. Every quantity is defined on the sampled grid t_k = k h exactly as the theory
layer's derivations use it (docs/theory.md §5):

storage         S(t) = Σ V_i (plants output their storage V)
lyapunov        the Lyapunov function of the law in use, with the delay and channel terms:
                  output_sync       2 Σ V_i + K Σ_e w_e W_e,  W_e(t_k) = h Σ_{l=k−d_e}^{k−1} ‖y_src(t_l)‖²
                  delayed_tracking  2 Σ ½ r_iᵀM_i r_i + K Σ_e w_e h Σ_{window} ‖r_src‖²
                  nonlinear_sync    Σ V_i + ½ Σ Vc_i            (Theorem 6, (26): each undirected
                                    edge once; its two ends hold mirror copies of the state)
                  scattering        Σ V_i + Σ V_ch + Σ Vc_i     (Theorem 8, (35))
                  spring_damper     Σ V_i + Σ_e ¼ K w_e (q_src − q_dst)²  (the physical energy)
                W_e is the in-flight term ∫_{t−T}^{t} y_jᵀy_j of (20) as a left Riemann sum over
                the messages on the link (the history convention fills l < 0).
sync_error      max_{i,j} ‖y_i − y_j‖_∞ (Def. 3)
delayed_sync    max_{i,j} ‖y_i(t − T_ij) − y_j(t)‖_∞ with T_ij the (shortest) path delay (Def. 4)
antisync_error  max over edges ‖y_i + y_j‖_∞
frequency       phase arc max θ − min θ, spread of θ̇, mean-frequency and mean-phase drift
momentum        Σ p_i (point masses)
invariant       the conserved quantity of the delayed linear coupling or of the scattering
                channel (drift-free agents), its drift and the consensus value it predicts
channels        V_ch per scattering channel (= Ech at both ends), its minimum
verdict         synchronized | anti-synchronized | converged to rest | bounded | diverged

The verdict section of a scenario (`[verdict]`) sets: signal (plant output or controller
output name, or a list), after (s), tol, expect, and optionally diverge_factor (default
10), energy_tol (per-step relative increase allowed, default 1e-6) and delayed (use the
Def. 4 error for "synchronized").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

VERDICTS = ("synchronized", "anti-synchronized", "converged to rest", "bounded", "diverged",
            "undetermined")

PLANT_DEFAULTS = {"point_mass": {"m": 1.0}, "phase_oscillator": {"omega": 1.0},
                  "pendulum": {"L": 1.0, "g": 9.81, "d": 0.0}, "arm2": {}}


@dataclass
class EdgeInfo:
    """A directed message edge src → dst (dst receives src's output)."""

    src: int
    dst: int
    delay: float | None = 0.0        # constant delay in s; None when not constant
    weight: float = 1.0
    active: list | None = None       # [[t_on, t_off], ...]; None = always
    period: float | None = None


@dataclass
class AgentsInfo:
    """What the metrics need to know about the agents of a run."""

    n: int
    edges: list[EdgeInfo]
    step: float
    output: list[str]
    input: list[str] = field(default_factory=list)
    plants: list[str] | None = None
    controllers: list[str] | None = None
    plant_model: str | None = None            # built-in FMU name, e.g. "point_mass"
    plugin: str | None = None                 # controller plug-in (entry point or module:Class)
    plant_params: list[dict] = field(default_factory=list)
    plant_start: list[dict] = field(default_factory=list)
    controller_params: list[dict] = field(default_factory=list)
    initial_history: str = "hold_initial"
    scattering_b: float | None = None
    directed: bool = False
    schedule_period: float | None = None
    verdict: dict | None = None
    options: dict = field(default_factory=dict)
    stop_time: float | None = None

    def __post_init__(self):
        self.plants = self.plants or [f"p{i}" for i in range(1, self.n + 1)]
        self.controllers = self.controllers or [f"c{i}" for i in range(1, self.n + 1)]
        self.output = [self.output] if isinstance(self.output, str) else list(self.output)
        self.input = [self.input] if isinstance(self.input, str) else list(self.input)
        self.edges = [e if isinstance(e, EdgeInfo) else EdgeInfo(**e) for e in self.edges]

    @property
    def law(self) -> str | None:
        """The shipped law in use (output_sync, …), or None for a user's plug-in."""
        p = self.plugin or ""
        names = {"output_sync": "OutputSync", "nonlinear_sync": "NonlinearSync",
                 "kuramoto": "Kuramoto", "delayed_tracking": "DelayedTracking",
                 "spring_damper": "SpringDamper"}
        for name, cls in names.items():
            if p == name or p.endswith(f":{cls}"):
                return name
        return None

    def cparam(self, name: str, default: Any = None, agent: int = 0) -> Any:
        if agent < len(self.controller_params):
            return self.controller_params[agent].get(name, default)
        return default

    def pparam(self, name: str, agent: int) -> Any:
        if agent < len(self.plant_params) and name in self.plant_params[agent]:
            return self.plant_params[agent][name]
        return PLANT_DEFAULTS.get(self.plant_model or "", {}).get(name)

    @property
    def schedule(self) -> bool:
        return any(e.active is not None for e in self.edges)


def info_from_plan(plan) -> AgentsInfo | None:
    """The AgentsInfo of a resolved `cosim.resolve.Plan` (None when it has no [agents])."""
    a = plan.agents
    if a is None:
        return None
    sc = plan.scenario
    pl = {p.name: p for p in plan.plants}
    cl = {c.name: c for c in plan.controllers}
    # the graph's links, in the order of plan.agents["edges"]: their delay specs tell a
    # zero delay (None) from a non-constant one (a model other than "constant")
    graph_links = [l for l in plan.links if l.meta and "edge" in l.meta]
    specs = [l.delay for l in graph_links] if len(graph_links) == len(a["edges"]) else \
        [e.get("delay") for e in a["edges"]]
    edges = [EdgeInfo(e["src"], e["dst"], delay_seconds(d), e.get("weight", 1.0), e.get("active"),
                      a.get("schedule_period")) for e, d in zip(a["edges"], specs)]
    verdict = sc.verdict.model_dump() if getattr(sc, "verdict", None) is not None else None
    return AgentsInfo(
        n=a["n"], edges=edges, step=plan.clock.time(plan.step), output=list(a["output"]),
        input=list(a["input"]), plants=list(a["plants"]), controllers=list(a["controllers"]),
        plant_model=sc.agents.plant.fmu, plugin=sc.agents.controller.plugin,
        plant_params=[dict(pl[n].parameters) for n in a["plants"] if n in pl],
        plant_start=[dict(pl[n].start) for n in a["plants"] if n in pl],
        controller_params=[dict(cl[n].params) for n in a["controllers"] if n in cl],
        initial_history=sc.network.initial_history, scattering_b=a.get("scattering"),
        directed=a.get("directed", False), schedule_period=a.get("schedule_period"),
        verdict=verdict, options=dict(getattr(sc, "metrics", {}) or {}),
        stop_time=plan.clock.time(plan.stop))


def delay_seconds(spec) -> float | None:
    """A link's delay spec as constant seconds: None (no delay) → 0; a non-constant model → None."""
    if spec is None:
        return 0.0
    if isinstance(spec, (int, float)):
        return float(spec)
    model = spec.get("model") if isinstance(spec, Mapping) else getattr(spec, "model", None)
    if model == "constant":
        return float(spec.get("delay", 0.0) if isinstance(spec, Mapping) else spec.delay)
    return None


# -- table access ------------------------------------------------------------------------

def as_columns(table) -> dict[str, np.ndarray]:
    """A pyarrow Table or a mapping of columns → dict of float numpy arrays."""
    if hasattr(table, "column_names"):
        return {n: np.asarray(table.column(n).to_numpy(), dtype=float) for n in table.column_names}
    return {n: np.asarray(v, dtype=float) for n, v in table.items()}


def _find(cols: Mapping[str, np.ndarray], comp: str, var: str) -> np.ndarray | None:
    """(T, d) array of comp.var (a scalar column or vector columns comp.var[k])."""
    name = f"{comp}.{var}"
    if name in cols:
        return cols[name][:, None]
    parts = []
    k = 0
    while f"{name}[{k}]" in cols:
        parts.append(cols[f"{name}[{k}]"])
        k += 1
    return np.stack(parts, axis=1) if parts else None


def agent_signal(cols: Mapping[str, np.ndarray], info: AgentsInfo, var: str | Sequence[str]
                 ) -> np.ndarray | None:
    """(n, T, d) array of a signal of every agent: plant outputs first, then controller
    outputs; a list of names is concatenated."""
    names = [var] if isinstance(var, str) else list(var)
    per_agent = []
    for i in range(info.n):
        parts = []
        for v in names:
            a = _find(cols, info.plants[i], v)
            if a is None:
                a = _find(cols, info.controllers[i], v)
            if a is None:
                return None
            parts.append(a)
        per_agent.append(np.concatenate(parts, axis=1))
    return np.stack(per_agent)


def _window_sums(a: np.ndarray, d: int, ext: float | np.ndarray | None) -> np.ndarray:
    """S_k = Σ_{l=k−d}^{k−1} a_l (rows of a), with a_l = ext for l < 0 (None: zero)."""
    T = a.shape[0]
    c = np.concatenate([np.zeros((1,) + a.shape[1:]), np.cumsum(a, axis=0)])   # c_k = Σ_{l<k}
    k = np.arange(T)
    lo = np.maximum(k - d, 0)
    s = c[k] - c[lo]
    if ext is not None and d > 0:
        missing = np.clip(d - k, 0, d).astype(float)
        s = s + missing.reshape((-1,) + (1,) * (a.ndim - 1)) * ext
    return s


def _grid(cols, info) -> tuple[np.ndarray, float, bool]:
    t = cols["time"]
    dt = float(t[1] - t[0]) if t.size > 1 else info.step
    uniform = t.size > 1 and bool(np.allclose(np.diff(t), dt, rtol=1e-9, atol=1e-12))
    return t, dt, uniform


def _rows(delay: float, dt: float) -> int | None:
    r = delay / dt
    n = round(r)
    return int(n) if abs(n - r) < 1e-6 else None


def _f(x) -> float | None:
    """A JSON-safe float (None for NaN/Inf)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _scale(s: np.ndarray) -> float:
    """The magnitude a series is measured against: max |s| (0 for an all-zero series)."""
    return float(np.abs(s).max()) if s.size else 0.0


def _ratio(s: np.ndarray) -> float | None:
    """final / initial; None when the series starts at 0 (no growth ratio exists)."""
    if s.size == 0 or s[0] == 0:
        return None
    return _f(s[-1] / s[0])


def _summary(series: np.ndarray) -> dict:
    """A storage function over the run: its values, not a claim about it (Σ V_i need not
    decrease — e.g. under delayed tracking only the law's Lyapunov function does)."""
    return {"initial": _f(series[0]), "final": _f(series[-1]), "max": _f(series.max()),
            "ratio": _ratio(series)}


def _monotone(series: np.ndarray, tol_rel: float, start_row: int = 0) -> dict:
    """Is a Lyapunov function non-increasing from row `start_row` on?

    A step's increase counts against the function's scale over that window, max |L|
    (against L(0) a function that starts at ~0 would turn round-off into a huge relative
    increase): monotone ⇔ max_k (L_{k+1} − L_k) ≤ tol_rel · max |L|."""
    s = series[start_row:]
    inc = np.diff(s)
    ref = _scale(s)
    max_inc = float(inc.max()) if inc.size else 0.0
    return {"initial": _f(series[0]), "final": _f(series[-1]), "ratio": _ratio(series),
            "max_step_increase": _f(max_inc),
            "max_rel_step_increase": _f(max_inc / ref) if ref > 0 else 0.0,
            "monotone": bool(max_inc <= tol_rel * ref), "tol_rel": tol_rel,
            "from_time": None}


# -- the pieces --------------------------------------------------------------------------

def storage(cols, info) -> np.ndarray | None:
    """Σ V_i: the plants' V outputs; for integrator agents (phase_oscillator with omega = 0,
    y = θ) the storage ½ θ² of ẋ = u, y = x."""
    V = agent_signal(cols, info, "V")
    if V is None:
        if info.plant_model == "phase_oscillator" and info.output == ["theta"] and \
                all(float(info.pparam("omega", i) or 0.0) == 0.0 for i in range(info.n)):
            th = agent_signal(cols, info, "theta")
            return None if th is None else 0.5 * (th[:, :, 0] ** 2).sum(axis=0)
        return None
    return V[:, :, 0].sum(axis=0)


def _law_signal(cols, info) -> tuple[str, np.ndarray | None]:
    if info.law == "delayed_tracking":
        return "r", agent_signal(cols, info, "r")
    return "+".join(info.output), agent_signal(cols, info, info.output)


def _history_ext(y0: np.ndarray, convention: str):
    if convention == "hold_initial":
        return y0
    return None     # zero, and none (the edge term is absent until the first arrival)


def lyapunov(cols, info, notes: list[str]) -> tuple[str, np.ndarray] | None:
    """The law's Lyapunov function on the recorded grid, or None."""
    law = info.law
    S = storage(cols, info)
    t, dt, uniform = _grid(cols, info)
    scattering = info.scattering_b is not None
    Vc = agent_signal(cols, info, "Vc")
    if scattering:
        if S is None:
            return None
        total = S.copy()
        ch = channel_energies(cols, info)
        for v in ch.values():
            total = total + v
        if Vc is not None:
            total = total + Vc[:, :, 0].sum(axis=0)
        return "Σ V_i + Σ V_ch + Σ Vc_i (Theorem 8, (35))", total
    if law == "nonlinear_sync":
        if S is None:
            return None
        # (26) counts each undirected edge once; both ends hold a mirror copy of its state
        # (z_ij = −z_ji), so the recorded Vc of the two ends add up to twice V_ji
        total = S + (0.5 * Vc[:, :, 0].sum(axis=0) if Vc is not None else 0.0)
        return "Σ V_i + Σ_{(i,j)∈E} V_ji (Theorem 6, (26))", total
    if law == "spring_damper":
        q = agent_signal(cols, info, "q")
        if S is None or q is None:
            return None
        K = float(info.cparam("K", 1.0))
        pot = sum(0.25 * K * e.weight * ((q[e.src - 1] - q[e.dst - 1]) ** 2).sum(axis=1)
                  for e in info.edges)
        return "Σ V_i + Σ_e ¼ K w (q_src − q_dst)² (undelayed spring energy)", S + pot
    if law in ("output_sync", "delayed_tracking"):
        K = info.cparam("K", 1.0)
        if isinstance(K, Mapping):
            if any((e.delay or 0) > 0 for e in info.edges):
                notes.append("lyapunov: a time-varying K with delays is not covered by Theorems 3–5")
                return None
            if S is None:
                return None
            return "2 Σ V_i (Theorems 3/4, (15))", 2.0 * S
        K = float(K)
        if law == "delayed_tracking":
            Vr = agent_signal(cols, info, "Vr")
            if Vr is None:
                return None
            base = 2.0 * Vr[:, :, 0].sum(axis=0)
            label = "2 Σ ½ rᵀMr + K Σ_e w ∫_{t−T}^{t} ‖r_j‖² (§3.3)"
        else:
            if S is None:
                return None
            base = 2.0 * S
            label = "2 Σ V_i + K Σ_e w ∫_{t−T}^{t} ‖y_j‖² (Theorem 5, (20))"
        _, y = _law_signal(cols, info)
        delays = [e.delay for e in info.edges]
        if all((d or 0) == 0 for d in delays if d is not None) and None not in delays:
            if law == "output_sync":
                label = "2 Σ V_i (Theorem 2, (7))"
            return label, base
        if y is None or not uniform or None in delays:
            notes.append("lyapunov: the in-flight terms need every step recorded, constant "
                         "delays and the coupled outputs; left out")
            return label + " without in-flight terms", base
        ext_conv = info.initial_history
        total = base.copy()
        for e in info.edges:
            d = _rows(e.delay, dt)
            if d is None:
                notes.append(f"lyapunov: delay {e.delay} of edge {e.src}->{e.dst} is not a "
                             "multiple of the recorded step; in-flight term left out")
                continue
            a = (y[e.src - 1] ** 2).sum(axis=1)
            total = total + K * e.weight * dt * _window_sums(a, d, _history_ext(a[0], ext_conv))
        return label, total
    if S is not None:
        return "Σ V_i", S
    return None


def zoh_allowance(cols, info) -> np.ndarray | None:
    """The energy the zero-order hold itself adds per step, for drift-free agents.

    A point mass (or an integrator) driven by an input u held over a step h gains
    ΔV = h yᵀu + ½ h² ‖u‖²/m, not h yᵀu: sampling a passive plant is passive only up to
    ½ h² ‖u‖²/m per step. For these agents the sampled Lyapunov function obeys
    L(k+1) − L(k) ≤ c Σ_i ½ h² ‖u_i(k)‖²/m_i exactly (c = 2 where L counts 2 Σ V_i), which
    is the sharp per-step tolerance. Returns that allowance per row (the step from row k
    to k+1 in entry k), or None when it does not apply.
    """
    t, dt, uniform = _grid(cols, info)
    if not uniform or abs(dt - info.step) > 1e-9 * info.step:
        return None
    law = info.law
    if law == "delayed_tracking":
        if info.cparam("model", "point_mass") != "point_mass" or info.cparam("sampling", "exact") != "exact":
            return None
        w = agent_signal(cols, info, "ubar")
        m = np.array([float(info.cparam("m", 1.0, i)) for i in range(info.n)])
    elif info.plant_model == "point_mass":
        w = agent_signal(cols, info, "u")
        m = np.array([float(info.pparam("m", i)) for i in range(info.n)])
    elif info.plant_model == "phase_oscillator" and storage(cols, info) is not None and \
            agent_signal(cols, info, "V") is None:
        w = agent_signal(cols, info, "u")
        m = np.ones(info.n)
    else:
        return None
    if w is None:
        return None
    c = 2.0 if law in ("output_sync", "delayed_tracking") and info.scattering_b is None else 1.0
    return c * 0.5 * dt * dt * ((w ** 2).sum(axis=2) / m[:, None]).sum(axis=0)


def channel_energies(cols, info) -> dict[str, np.ndarray]:
    """V_ch of each scattering channel {i, j} = Ech_j at i + Ech_i at j."""
    out = {}
    seen = set()
    for e in info.edges:
        i, j = e.src, e.dst
        key = (min(i, j), max(i, j))
        if key in seen:
            continue
        seen.add(key)
        a = _find(cols, info.controllers[i - 1], f"Ech_{j}")
        b = _find(cols, info.controllers[j - 1], f"Ech_{i}")
        if a is None or b is None:
            continue
        out[f"{key[0]}-{key[1]}"] = a[:, 0] + b[:, 0]
    return out


def sync_error(y: np.ndarray) -> np.ndarray:
    """max_{i,j} ‖y_i − y_j‖_∞ per row of an (n, T, d) signal."""
    return (y.max(axis=0) - y.min(axis=0)).max(axis=1)


def antisync_error(y: np.ndarray, info: AgentsInfo) -> np.ndarray:
    pairs = {(min(e.src, e.dst), max(e.src, e.dst)) for e in info.edges} or {(1, 2)}
    return np.max([np.abs(y[i - 1] + y[j - 1]).max(axis=1) for i, j in pairs], axis=0)


def path_delays(info: AgentsInfo) -> dict[tuple[int, int], float]:
    """T_ij: the delay along the (shortest-delay) path i → j, for every reachable pair."""
    import networkx as nx
    g = nx.DiGraph()
    g.add_nodes_from(range(1, info.n + 1))
    for e in info.edges:
        if e.delay is None:
            return {}
        g.add_edge(e.src, e.dst, delay=float(e.delay))
    lengths = dict(nx.all_pairs_dijkstra_path_length(g, weight="delay"))
    return {(i, j): d for i, row in lengths.items() for j, d in row.items() if i != j}


def delayed_sync_error(y: np.ndarray, info: AgentsInfo, dt: float) -> np.ndarray | None:
    """Def. 4: max_{i,j} ‖y_i(t − T_ij) − y_j(t)‖_∞ per row (rows before T_ij excluded)."""
    T = y.shape[1]
    err = np.zeros(T)
    pd = path_delays(info)
    if not pd:
        return None
    for (i, j), Tij in pd.items():
        d = _rows(Tij, dt)
        if d is None:
            return None
        if d >= T:
            continue
        e = np.abs(y[i - 1, : T - d] - y[j - 1, d:]).max(axis=1)
        err[d:] = np.maximum(err[d:], e)
    return err


def _masses(info: AgentsInfo, signal: str) -> np.ndarray | None:
    """m_i of drift-free agents m_i ẏ_i = u_i for the coupled signal, or None."""
    model = info.plant_model
    if info.law == "delayed_tracking":
        if info.cparam("model", "point_mass") != "point_mass" or \
                info.cparam("sampling", "exact") != "exact":
            return None
        return np.array([float(info.cparam("m", 1.0, i)) for i in range(info.n)])
    if model == "point_mass" and info.output == ["dq"]:
        return np.array([float(info.pparam("m", i)) for i in range(info.n)])
    if model == "phase_oscillator" and info.output == ["theta"]:
        if all(float(info.pparam("omega", i)) == 0.0 for i in range(info.n)):
            return np.ones(info.n)
    return None


def _balanced(info: AgentsInfo) -> bool:
    inw = np.zeros(info.n + 1)
    outw = np.zeros(info.n + 1)
    for e in info.edges:
        inw[e.dst] += e.weight
        outw[e.src] += e.weight
    return bool(np.allclose(inw, outw, rtol=1e-12, atol=1e-12))


def invariant(cols, info, notes: list[str]) -> dict | None:
    """The conserved quantity of the coupling (drift-free agents) and its consensus value."""
    t, dt, uniform = _grid(cols, info)
    law = info.law
    name, y = _law_signal(cols, info)
    m = _masses(info, name)
    if m is None or y is None:
        return None
    if y.shape[2] != 1:
        return None
    y = y[:, :, 0]
    delays = [e.delay for e in info.edges]
    if None in delays:
        notes.append("invariant: needs constant delays")
        return None
    M = float(m.sum())
    mom = (m[:, None] * y).sum(axis=0)
    if info.scattering_b is not None:
        b = float(info.scattering_b)
        total = mom.copy()
        flight = np.zeros_like(mom)
        for e in info.edges:
            s = _find(cols, info.controllers[e.src - 1], f"s_out_{e.dst}")
            d = _rows(e.delay, dt)
            if s is None or d is None or not uniform:
                notes.append("invariant: the in-flight waves need every step and s_out recorded")
                flight = None
                break
            flight = flight + dt * _window_sums(s[:, 0], d, None)
        sum_T = sum(float(e.delay) for e in info.edges)
        predicted = float(mom[0]) / (M + 0.5 * b * sum_T)
        out = {"quantity": "Σ m_i y_i + √(b/2) Σ_dir ∫_{t−T}^{t} s dτ (waves in flight)",
               "history": "zero (waves)", "predicted": predicted}
        if flight is not None:
            total = mom + math.sqrt(0.5 * b) * flight
            out["I0"] = _f(total[0])
            out["max_drift"] = _f(np.abs(total - total[0]).max())
        out["final"] = [float(v) for v in y[:, -1]]
        out["max_error"] = _f(np.abs(y[:, -1] - predicted).max())
        return out
    if law not in ("output_sync", "delayed_tracking"):
        return None
    K = info.cparam("K", 1.0)
    if isinstance(K, Mapping) or float(info.cparam("sigma", 1)) != 1.0:
        return None
    K = float(K)
    if not _balanced(info):
        notes.append("invariant: the graph is not balanced; Σ m y is not conserved")
        return None
    if info.schedule and any(d > 0 for d in delays):
        notes.append("invariant: switching with delays is not covered")
        return None
    conv = info.initial_history
    total = mom.copy()
    exact = uniform
    extra0 = np.zeros(info.n)       # what the history adds at t = 0, by receiving agent
    for e in info.edges:
        d = _rows(e.delay, dt)
        if d is None or not uniform:
            exact = False
            continue
        src, dst = y[e.src - 1], y[e.dst - 1]
        if conv == "hold_initial":
            W = _window_sums(src, d, src[0])
            extra0[e.dst - 1] += K * e.weight * float(e.delay) * src[0]
        else:
            W = _window_sums(src, d, None)
        total = total + K * e.weight * dt * W
        if conv == "none" and d > 0:
            # the receiver's own samples before the first arrival (the edge term is absent)
            own = np.concatenate([[0.0], np.cumsum(dst)])
            k = np.minimum(np.arange(y.shape[1]), d)
            total = total - K * e.weight * dt * own[k]
            extra0[e.dst - 1] += K * e.weight * dt * own[min(d, y.shape[1])]
    # one consensus value per weakly connected component of the graph
    import networkx as nx
    g = nx.Graph()
    g.add_nodes_from(range(1, info.n + 1))
    g.add_edges_from((e.src, e.dst) for e in info.edges)
    per_agent = np.zeros(info.n)
    groups = {}
    for comp in sorted(sorted(c) for c in nx.connected_components(g)):
        idx = [i - 1 for i in comp]
        wT = sum(e.weight * float(e.delay) for e in info.edges if e.dst in comp)
        v = (float((m[idx] * y[idx, 0]).sum()) + float(extra0[idx].sum())) / (float(m[idx].sum()) + K * wT)
        per_agent[idx] = v
        groups[",".join(str(i) for i in comp)] = v
    out = {"quantity": "Σ m_i y_i + K Σ_e w_e ∫_{t−T_e}^{t} y_src dτ (messages in flight)"
                       + (" − K Σ_e w_e ∫_0^{T_e} y_dst dτ (none)" if conv == "none" else ""),
           "signal": name, "history": conv}
    if len(groups) == 1:
        out["predicted"] = float(per_agent[0])
    else:
        out["predicted_groups"] = groups
        out["predicted_gap"] = float(per_agent.max() - per_agent.min())
    out["final"] = [float(v) for v in y[:, -1]]
    out["max_error"] = _f(np.abs(y[:, -1] - per_agent).max())
    if exact:
        out["I0"] = _f(total[0])
        out["max_drift"] = _f(np.abs(total - total[0]).max())
    if law == "delayed_tracking":
        q = agent_signal(cols, info, "q")
        lam = float(info.cparam("lam", 1.0))
        if q is not None and q.shape[2] == 1:
            if len(groups) == 1:
                out["predicted_q"] = float(per_agent[0]) / lam
            out["final_q"] = [float(v) for v in q[:, -1, 0]]
            out["max_error_q"] = _f(np.abs(q[:, -1, 0] - per_agent / lam).max())
    return out


def frequency(cols, info) -> dict | None:
    th = agent_signal(cols, info, "theta")
    w = agent_signal(cols, info, "dtheta")
    if th is None:
        return None
    t, dt, _ = _grid(cols, info)
    th = th[:, :, 0]
    arc = th.max(axis=0) - th.min(axis=0)
    out = {"arc_initial": _f(arc[0]), "arc_final": _f(arc[-1]), "arc_max": _f(arc.max())}
    omega = np.array([float(info.pparam("omega", i) or 0.0) for i in range(info.n)])
    mean_w = float(omega.mean())
    phase_drift = th.mean(axis=0) - (th[:, 0].mean() + mean_w * t)
    out["mean_phase_error_max"] = _f(np.abs(phase_drift).max())
    out["mean_omega"] = mean_w
    if w is not None:
        w = w[:, :, 0]
        spread = w.max(axis=0) - w.min(axis=0)
        out["freq_spread_initial"] = _f(spread[0])
        out["freq_spread_final"] = _f(spread[-1])
        out["mean_freq_error_max"] = _f(np.abs(w.mean(axis=0) - mean_w).max())
        out["_spread"] = spread
    out["_arc"] = arc
    return out


# -- verdict -----------------------------------------------------------------------------

def _vget(spec, name, default=None):
    if spec is None:
        return default
    if isinstance(spec, Mapping):
        v = spec.get(name, default)
    else:
        v = getattr(spec, name, default)
    return default if v is None else v


def _undetermined(detail: dict, reason: str) -> dict:
    detail.update(verdict="undetermined", holds=[], reason=reason)
    if detail.get("expect") is not None:
        detail["pass"] = False
    return detail


def verdict(cols, info, lyap: np.ndarray | None, spec=None, status: str = "complete",
            reached: float | None = None) -> dict:
    """Classify the run over its window [after, stop_time]; `spec` is the [verdict]
    section (dict or model) or None.

    The window belongs to the planned run: `after` defaults to ¾ of stop_time (not of the
    last sample). A run that did not complete (`status` failed, interrupted, killed), or
    whose records do not reach into the window, has not shown what a verdict claims: its
    verdict is "undetermined" with the reason, never a pass."""
    spec = spec if spec is not None else info.verdict
    t, dt, _ = _grid(cols, info)
    stop = float(info.stop_time) if info.stop_time is not None else float(t[-1])
    reached = float(t[-1]) if reached is None else float(reached)
    signal = _vget(spec, "signal", info.output)
    tol = float(_vget(spec, "tol", 1e-3))
    after = _vget(spec, "after", None)
    if after is None:
        after = 0.75 * stop
    after = float(after)
    factor = float(_vget(spec, "diverge_factor", 10.0))
    use_delayed = bool(_vget(spec, "delayed", False))
    expect = _vget(spec, "expect", None)
    y = agent_signal(cols, info, signal)
    detail: dict[str, Any] = {"signal": signal, "after": after, "tol": tol, "expect": expect}
    if y is None:
        detail["verdict"] = None
        detail["reason"] = f"signal {signal!r} is not recorded for every agent"
        return detail
    window = f"the verdict window [{after:g}, {stop:g}] s"
    if status != "complete":
        where = "before " + window + " begins" if reached < after else "inside " + window
        return _undetermined(detail, f"the run {status} at t = {reached:g} s, {where}; "
                                     "a verdict needs the whole window")
    if after > stop:
        return _undetermined(detail, f"verdict.after = {after:g} s lies beyond stop_time = {stop:g} s")
    W = t >= after - 1e-12
    if not W.any():
        return _undetermined(detail, f"no recorded sample in {window} (last at t = {float(t[-1]):g} s)")
    holds = []
    finite = bool(np.all(np.isfinite(y)))
    diverged = not finite
    reasons = []
    ratio = _ratio(lyap) if lyap is not None and finite and lyap[0] > 0 else None
    if ratio is not None:
        detail["energy_ratio"] = ratio
        if ratio > factor:
            diverged = True
            reasons.append(f"energy grew by {ratio:.3g} > {factor:g}")
    elif finite and info.plant_model != "phase_oscillator":
        # (phases live on a circle: a growing θ is not a divergence)
        early = np.abs(y[:, ~W]).max() if (~W).any() else np.abs(y[:, :1]).max()
        late = np.abs(y[:, W]).max()
        detail["amplitude_ratio"] = _f(late / max(early, tol))
        if late > factor * max(early, tol):
            diverged = True
            reasons.append(f"amplitude grew by {late / max(early, tol):.3g} > {factor:g}")
    # anti-synchronization is a claim only where it is asked for (σ = −1 or expected):
    # otherwise two agents decaying to rest with opposite signs would be labelled so
    anti = expect == "anti-synchronized" or float(info.cparam("sigma", 1) or 1) == -1.0
    if finite:
        rest = float(np.abs(y[:, W]).max())
        se = sync_error(y)
        dse = delayed_sync_error(y, info, dt) if use_delayed else None
        ae = antisync_error(y, info)
        detail["max_abs_after"] = _f(rest)
        detail["sync_error_after"] = _f(se[W].max())
        if dse is not None:
            detail["delayed_sync_error_after"] = _f(dse[W].max())
        detail["antisync_error_after"] = _f(ae[W].max())
        sync_val = dse[W].max() if dse is not None else se[W].max()
        if not diverged:
            if rest < tol:
                holds.append("converged to rest")
            if sync_val < tol:
                holds.append("synchronized")
            if anti and ae[W].max() < tol:
                holds.append("anti-synchronized")
            holds.append("bounded")
    if diverged:
        holds = ["diverged"]
    # the expected label when it holds, else the most specific one that does
    if expect in holds and expect != "bounded":
        label = expect
    else:
        label = next(v for v in ("diverged", "converged to rest", "synchronized", "anti-synchronized",
                                 "bounded") if v in holds) if holds else "diverged"
    detail["verdict"] = label
    detail["holds"] = holds
    if reasons:
        detail["reason"] = "; ".join(reasons)
    if expect is not None:
        detail["pass"] = bool(label == expect or
                              (expect in ("synchronized", "anti-synchronized") and expect in holds))
    return detail


# -- the entry point ---------------------------------------------------------------------

def compute_metrics(table, info: AgentsInfo | None, status: str = "complete",
                    reached: float | None = None) -> dict:
    """All metrics of a run as a JSON-ready dict (see the module docstring). `status` and
    `reached` (the simulated time the run got to) tell the verdict what the run showed."""
    if info is None:
        return {}
    cols = as_columns(table)
    if "time" not in cols or cols["time"].size == 0:
        return {"error": "no rows recorded"}
    t, dt, uniform = _grid(cols, info)
    notes: list[str] = []
    out: dict[str, Any] = {}
    energy_tol = float(_vget(info.verdict, "energy_tol", info.options.get("energy_tol", 1e-6)))

    S = storage(cols, info)
    if S is not None:
        out["storage"] = _summary(S)
    ly = lyapunov(cols, info, notes)
    lyap_series = None
    if ly is not None:
        label, series = ly
        start = 0
        if info.initial_history == "none" and info.law in ("output_sync", "delayed_tracking"):
            # before every edge has delivered, the graph is not balanced (docs/theory.md §5)
            Tmax = max((e.delay or 0.0) for e in info.edges) if info.edges else 0.0
            start = int(np.searchsorted(t, Tmax - 1e-12))
        rec = _monotone(series, energy_tol, start)
        rec["from_time"] = _f(t[start])
        rec["function"] = label
        allow = zoh_allowance(cols, info)
        if allow is not None and series.size > 1:
            excess = np.diff(series)[start:] - allow[:-1][start:]
            ref = _scale(series[start:])
            rec["max_excess_over_zoh"] = _f(excess.max() if excess.size else 0.0)
            rec["monotone_zoh"] = bool((excess.max() if excess.size else 0.0) <= 1e-12 * ref)
        out["lyapunov"] = rec
        lyap_series = series
    ch = channel_energies(cols, info)
    if ch:
        out["channels"] = {k: {"min": _f(v.min()), "final": _f(v[-1])} for k, v in ch.items()}
        out["channels_min"] = _f(min(v.min() for v in ch.values()))
    name, y = _law_signal(cols, info)
    yo = agent_signal(cols, info, info.output)
    if yo is not None and np.all(np.isfinite(yo)):
        se = sync_error(yo)
        out["sync_error"] = {"signal": "+".join(info.output), "initial": _f(se[0]),
                             "final": _f(se[-1]), "max": _f(se.max())}
        if any((e.delay or 0) > 0 for e in info.edges):
            sig = y if y is not None and np.all(np.isfinite(y)) else yo
            dse = delayed_sync_error(sig, info, dt)
            if dse is not None:
                out["delayed_sync_error"] = {"signal": name if sig is y else "+".join(info.output),
                                             "final": _f(dse[-1])}
        if float(info.cparam("sigma", 1) or 1) == -1.0:
            ae = antisync_error(yo, info)
            out["antisync_error"] = {"initial": _f(ae[0]), "final": _f(ae[-1])}
    fr = frequency(cols, info)
    if fr is not None:
        fr.pop("_spread", None)
        fr.pop("_arc", None)
        out["frequency"] = fr
    P = agent_signal(cols, info, "p")
    if P is not None and info.plant_model == "point_mass" and info.law != "delayed_tracking":
        mom = P[:, :, 0].sum(axis=0)
        out["momentum"] = {"initial": _f(mom[0]), "final": _f(mom[-1]),
                           "max_deviation": _f(np.abs(mom - mom[0]).max())}
    inv = invariant(cols, info, notes)
    if inv is not None:
        out["invariant"] = inv
    v = verdict(cols, info, lyap_series, status=status, reached=reached)
    out["verdict"] = v.get("verdict")
    out["verdict_detail"] = v
    if v.get("expect") is not None:
        out["verdict_pass"] = v.get("pass")
    if notes:
        out["notes"] = notes
    return out
