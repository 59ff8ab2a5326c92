"""What a controller plug-in may say about a run it took part in — its energy ledger,
its conserved quantity, its verdict rule — and the recorded run it says it about.

After a run with `[agents]`, `cosim.metrics` hands the law's class an `AgentsRun`: the
recorded columns on the sampled grid t_k = k h, the agents, the graph's edges with their
delays and weights, the controller parameters and what the plant FMUs declare of
themselves. The class answers through the hooks of `cosim.controller.Controller`
(`energy`, `invariant`, `verdict_rule`, `metrics`), each with a generic default, so a
user's coupling law gets a ledger without a line of cosim changing:

    class Springs(Controller):
        ...
        @classmethod
        def energy(cls, run):
            q = run.signal("q")[:, :, 0]                      # (agents, rows)
            K = float(run.param("K"))
            springs = sum(0.25 * K * e.weight * (q[e.src - 1] - q[e.dst - 1]) ** 2
                          for e in run.edges)
            return Ledger("Σ V_i + Σ_e ¼ K w (q_i − q_j)²",
                          {"storage": run.storage(), "springs": springs})

A `Ledger` is the Lyapunov (energy) function as a sum of named terms, each a series over
the recorded rows (the sum is taken left to right, in the order given); `zoh` is the
energy the zero-order hold itself may add per step (so a sampled passive system is judged
against the sharp bound, not against zero); `from_time` is where the claim
"non-increasing" starts. The building blocks the shipped laws use are methods here:
`storage` (Σ V_i), `in_flight` (the energy of the messages on an edge, the ∫_{t−T}^{t}
term of Chopra & Spong's delayed Lyapunov functions), `channel_energies` (scattering),
`zoh_allowance`, and the conserved quantities of delayed linear coupling and of scattering
channels (`consensus_invariant`).

Plant facts come from the FMU: parameter defaults from its model description, and the
optional `Integrator` annotation (`[passivity]` of a built-in model) that says the agent
is the drift-free integrator m ẏ = u of one output, which fixes its storage ½ m y², its
momentum m y and the energy a held input adds in one step.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np


# -- what the metrics know about the agents ----------------------------------------------

@dataclass
class EdgeInfo:
    """A directed message edge src → dst (dst receives src's output)."""

    src: int
    dst: int
    delay: float | None = 0.0        # constant delay in s; None when not constant
    weight: float = 1.0
    active: list | None = None       # [[t_on, t_off], ...]; None = always
    period: float | None = None


@dataclass(frozen=True)
class Integrator:
    """The plant is m ẏ = u for y = `output`, u = `input` (while `requires` holds)."""

    output: str
    input: str
    inertia: str | float             # a parameter name or a number
    requires: Mapping[str, float] = field(default_factory=dict)

    @classmethod
    def from_attributes(cls, a: Mapping[str, str]) -> "Integrator":
        inertia: str | float = a["inertia"]
        try:
            inertia = float(inertia)
        except ValueError:
            pass
        req = dict(kv.split("=", 1) for kv in a.get("requires", "").split())
        return cls(a["output"], a["input"], inertia, {k: float(v) for k, v in req.items()})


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
    plant_model: str | None = None            # the agents' FMU (built-in name or path)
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
    plant_defaults: dict | None = None        # parameter name → start value, from the FMU
    integrator: Integrator | None = None      # the FMU's Integrator annotation
    law: type | None = None                   # the plug-in class (loaded from `plugin`)

    def __post_init__(self):
        self.plants = self.plants or [f"p{i}" for i in range(1, self.n + 1)]
        self.controllers = self.controllers or [f"c{i}" for i in range(1, self.n + 1)]
        self.output = [self.output] if isinstance(self.output, str) else list(self.output)
        self.input = [self.input] if isinstance(self.input, str) else list(self.input)
        self.edges = [e if isinstance(e, EdgeInfo) else EdgeInfo(**e) for e in self.edges]
        if self.plant_defaults is None and self.plant_model:
            self.plant_defaults, integ = builtin_plant_facts(self.plant_model)
            self.integrator = self.integrator or integ
        if self.law is None and self.plugin:
            from .controller import load_controller_class
            self.law = load_controller_class(self.plugin, "agents.controller.plugin")

    def cparam(self, name: str, default: Any = None, agent: int = 0) -> Any:
        if agent < len(self.controller_params):
            return self.controller_params[agent].get(name, default)
        return default

    def pparam(self, name: str, agent: int) -> Any:
        if agent < len(self.plant_params) and name in self.plant_params[agent]:
            return self.plant_params[agent][name]
        return (self.plant_defaults or {}).get(name)

    @property
    def schedule(self) -> bool:
        return any(e.active is not None for e in self.edges)


# -- plant facts from an FMU -------------------------------------------------------------

def fmu_plant_facts(fmu_path: str | Path, md) -> tuple[dict, Integrator | None]:
    """(parameter defaults, Integrator annotation or None) of an FMU."""
    defaults = {}
    for v in md.modelVariables:
        if v.causality == "parameter" and v.start is not None:
            try:
                defaults[v.name] = float(v.start)
            except (TypeError, ValueError):
                pass
    return defaults, _integrator_annotation(_model_description_xml(Path(fmu_path)))


def builtin_plant_facts(model: str) -> tuple[dict, Integrator | None]:
    """The same facts for a built-in model, from its model.toml (no FMU needed)."""
    from . import models_builtin as mb
    from .build import _model_folder
    from .errors import BadInput
    try:
        spec = mb.load_model(_model_folder(model))
    except BadInput:
        return {}, None
    defaults = {v.name: v.start for v in spec.variables if v.causality == "parameter"}
    return defaults, Integrator.from_attributes(spec.integrator) if spec.integrator else None


def _model_description_xml(path: Path) -> bytes | None:
    try:
        if path.is_dir():
            return (path / "modelDescription.xml").read_bytes()
        with zipfile.ZipFile(path) as z:
            return z.read("modelDescription.xml")
    except (OSError, KeyError, zipfile.BadZipFile):
        return None


def _integrator_annotation(xml: bytes | None) -> Integrator | None:
    if not xml:
        return None
    root = ET.fromstring(xml)
    for holder in [*root.findall("VendorAnnotations/Tool[@name='cosim']"),
                   *root.findall("Annotations/Annotation[@type='cosim']")]:
        el = holder.find("Integrator")
        if el is not None:
            return Integrator.from_attributes(el.attrib)
    return None


# -- the law's answers -------------------------------------------------------------------

@dataclass
class Ledger:
    """A Lyapunov (energy) function L = Σ terms over the recorded rows."""

    function: str                              # what L is, with its source
    terms: dict[str, np.ndarray]               # summed left to right, in this order
    zoh: np.ndarray | None = None              # allowed increase from row k to k+1 (entry k)
    from_time: float = 0.0                     # "non-increasing" is claimed from here on

    @property
    def total(self) -> np.ndarray:
        it = iter(self.terms.values())
        total = np.array(next(it), dtype=float)
        for term in it:
            total = total + term
        return total


@dataclass(frozen=True)
class VerdictRule:
    """How the verdict reads the law's signal."""

    anti: bool = False        # the law claims anti-synchronization (e.g. σ = −1)
    angles: bool = False      # the signal is a phase on a circle: growth is not divergence


# -- the recorded run --------------------------------------------------------------------

def as_columns(table) -> dict[str, np.ndarray]:
    """A pyarrow Table or a mapping of columns → dict of float numpy arrays."""
    if hasattr(table, "column_names"):
        return {n: np.asarray(table.column(n).to_numpy(), dtype=float) for n in table.column_names}
    return {n: np.asarray(v, dtype=float) for n, v in table.items()}


def find_column(cols: Mapping[str, np.ndarray], comp: str, var: str) -> np.ndarray | None:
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


def window_sums(a: np.ndarray, d: int, ext: float | np.ndarray | None) -> np.ndarray:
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


def rows_of(delay: float, dt: float) -> int | None:
    """A delay in rows of the record, or None when it is not a whole number of rows."""
    r = delay / dt
    n = round(r)
    return int(n) if abs(n - r) < 1e-6 else None


def json_float(x) -> float | None:
    """A JSON-safe float (None for NaN/Inf)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


class AgentsRun:
    """The recorded run of the agents, as a law's metric hooks see it."""

    def __init__(self, cols: Mapping[str, np.ndarray], info: AgentsInfo, notes: list[str] | None = None,
                 status: str = "complete"):
        self.cols = cols
        self.info = info
        self.notes: list[str] = [] if notes is None else notes    # said in run.json "notes"
        self.status = status        # complete | failed | interrupted: a verdict needs "complete"
        t = cols["time"]
        self.t = t
        self.dt = float(t[1] - t[0]) if t.size > 1 else info.step
        self.uniform = t.size > 1 and bool(np.allclose(np.diff(t), self.dt, rtol=1e-9, atol=1e-12))

    # -- the setting ---------------------------------------------------------------------
    @property
    def n(self) -> int:
        return self.info.n

    @property
    def edges(self) -> list[EdgeInfo]:
        return self.info.edges

    @property
    def scattering(self) -> float | None:
        """The wave impedance b of the graph's scattering channels, or None."""
        return self.info.scattering_b

    @property
    def initial_history(self) -> str:
        return self.info.initial_history

    @property
    def every_step(self) -> bool:
        """Every controller step is recorded (what sampled-time identities need)."""
        return self.uniform and abs(self.dt - self.info.step) <= 1e-9 * self.info.step

    def param(self, name: str, default: Any = None, agent: int = 0) -> Any:
        """A controller parameter of one agent (0-based)."""
        return self.info.cparam(name, default, agent)

    def plant_param(self, name: str, agent: int = 0) -> Any:
        """A plant parameter of one agent: the scenario's value, else the FMU's default."""
        return self.info.pparam(name, agent)

    def delays(self) -> list[float | None]:
        return [e.delay for e in self.info.edges]

    # -- signals -------------------------------------------------------------------------
    def column(self, component: str, var: str) -> np.ndarray | None:
        return find_column(self.cols, component, var)

    def signal(self, var: str | Sequence[str]) -> np.ndarray | None:
        """(n, T, d) array of a signal of every agent: plant outputs first, then controller
        outputs; a list of names is concatenated. None when an agent lacks it."""
        names = [var] if isinstance(var, str) else list(var)
        per_agent = []
        for i in range(self.info.n):
            parts = []
            for v in names:
                a = find_column(self.cols, self.info.plants[i], v)
                if a is None:
                    a = find_column(self.cols, self.info.controllers[i], v)
                if a is None:
                    return None
                parts.append(a)
            per_agent.append(np.concatenate(parts, axis=1))
        return np.stack(per_agent)

    def coupled(self) -> tuple[str, np.ndarray | None]:
        """(name, (n, T, d) values) of what the law synchronizes: its `coupled_output`
        (a controller output, e.g. r = q̇ + λq) or else the agents' plant outputs."""
        own = getattr(self.info.law, "coupled_output", None)
        if own:
            return own, self.signal(own)
        return "+".join(self.info.output), self.signal(self.info.output)

    # -- plants --------------------------------------------------------------------------
    def integrator_masses(self) -> np.ndarray | None:
        """m_i when every agent is the integrator m_i ẏ_i = u_i its FMU declares."""
        ig = self.info.integrator
        if ig is None:
            return None
        for k, v in ig.requires.items():
            if any(float(self.plant_param(k, i) or 0.0) != v for i in range(self.n)):
                return None
        if isinstance(ig.inertia, str):
            return np.array([float(self.plant_param(ig.inertia, i)) for i in range(self.n)])
        return np.full(self.n, float(ig.inertia))

    def storage(self) -> np.ndarray | None:
        """Σ V_i: the plants' V outputs, or ½ Σ m_i y_i² of integrator agents."""
        V = self.signal("V")
        if V is not None:
            return V[:, :, 0].sum(axis=0)
        m = self.integrator_masses()
        y = self.signal(self.info.integrator.output) if m is not None else None
        if y is None:
            return None
        return 0.5 * (m[:, None] * y[:, :, 0] ** 2).sum(axis=0)

    def coupled_masses(self) -> np.ndarray | None:
        """The integrator masses when the agents couple exactly the integrated output."""
        ig = self.info.integrator
        if ig is None or self.info.output != [ig.output]:
            return None
        return self.integrator_masses()

    # -- energy building blocks ----------------------------------------------------------
    def in_flight(self, a: np.ndarray, edge: EdgeInfo) -> np.ndarray | None:
        """h Σ_{l=k−d}^{k−1} a_src(l): the left Riemann sum of ∫_{t−T}^{t} a_src over the
        messages on `edge` (a: (n, T) per agent), with the history convention filling
        l < 0; None when the delay is not a whole number of recorded rows."""
        d = rows_of(edge.delay, self.dt)
        if d is None:
            return None
        src = a[edge.src - 1]
        ext = src[0] if self.info.initial_history == "hold_initial" else None
        return self.dt * window_sums(src, d, ext)

    def channel_energies(self) -> dict[str, np.ndarray]:
        """V_ch of each scattering channel {i, j} = Ech_j at i + Ech_i at j."""
        out = {}
        seen = set()
        for e in self.info.edges:
            i, j = e.src, e.dst
            key = (min(i, j), max(i, j))
            if key in seen:
                continue
            seen.add(key)
            a = find_column(self.cols, self.info.controllers[i - 1], f"Ech_{j}")
            b = find_column(self.cols, self.info.controllers[j - 1], f"Ech_{i}")
            if a is None or b is None:
                continue
            out[f"{key[0]}-{key[1]}"] = a[:, 0] + b[:, 0]
        return out

    def scattering_ledger(self) -> Ledger | None:
        """Σ V_i + Σ V_ch + Σ (the law's own storage output) — Chopra & Spong, Theorem 8."""
        S = self.storage()
        if S is None:
            return None
        terms = {"storage": S, **{f"channel {k}": v for k, v in self.channel_energies().items()}}
        own = getattr(self.info.law, "storage_output", None)
        Vc = self.signal(own) if own else None
        if Vc is not None:
            terms[own] = Vc[:, :, 0].sum(axis=0)
        return Ledger("Σ V_i + Σ V_ch + Σ Vc_i (Theorem 8, (35))", terms,
                      self.zoh_allowance("u", factor=1.0))

    def zoh_allowance(self, input: str = "u", masses: np.ndarray | None = None,
                      factor: float = 1.0) -> np.ndarray | None:
        """The energy the zero-order hold itself adds per step, for integrator agents.

        m ẏ = u with u held over a step h gains ΔV = h yᵀu + ½ h² ‖u‖²/m, not h yᵀu:
        sampling a passive plant is passive only up to ½ h² ‖u‖²/m per step, which is the
        sharp per-step tolerance of a sampled Lyapunov function (times `factor` where the
        function counts 2 Σ V_i). `input` names the held signal (the controller's actuation
        by default), `masses` default to the plants' integrator masses. Per row (the step
        from row k to k+1 in entry k); None when it does not apply."""
        if not self.every_step:
            return None
        if masses is None:
            masses = self.integrator_masses()
            if masses is None or self.storage() is None:
                return None
        w = self.signal(input)
        if w is None:
            return None
        dt = self.dt
        return factor * 0.5 * dt * dt * ((w ** 2).sum(axis=2) / masses[:, None]).sum(axis=0)

    def delayed_coupling_ledger(self, function: str, base: np.ndarray, gain: float,
                                undelayed: str | None = None) -> Ledger:
        """base + K Σ_e w_e ∫_{t−T_e}^{t} ‖y_src‖² — the Lyapunov function of delayed linear
        coupling (Chopra & Spong, Theorem 5, (20)), y the law's coupled signal. Without
        delays it is `base` alone (labelled `undelayed` if given)."""
        _, y = self.coupled()
        delays = self.delays()
        if all((d or 0) == 0 for d in delays if d is not None) and None not in delays:
            return Ledger(undelayed or function, {"storage": base})
        if y is None or not self.uniform or None in delays:
            self.notes.append("lyapunov: the in-flight terms need every step recorded, constant "
                              "delays and the coupled outputs; left out")
            return Ledger(function + " without in-flight terms", {"storage": base})
        terms = {"storage": base}
        power = (y ** 2).sum(axis=2)                     # ‖y_i‖² per agent and row
        for e in self.info.edges:
            flight = self.in_flight(power, e)
            if flight is None:
                self.notes.append(f"lyapunov: delay {e.delay} of edge {e.src}->{e.dst} is not a "
                                  "multiple of the recorded step; in-flight term left out")
                continue
            terms[f"in flight {e.src}->{e.dst}"] = gain * e.weight * flight
        return Ledger(function, terms)

    def first_delivery_time(self) -> float:
        """When every edge has delivered once (the longest delay)."""
        return max((e.delay or 0.0) for e in self.info.edges) if self.info.edges else 0.0

    # -- conserved quantities --------------------------------------------------------------
    def consensus_invariant(self, name: str, y: np.ndarray | None, m: np.ndarray | None,
                            gain: float | None = None) -> dict | None:
        """The conserved quantity of coupled drift-free agents m_i ẏ_i = u_i and the
        consensus value it predicts: through scattering channels (any χ), or — with
        `gain` K — of delayed linear coupling on a balanced graph (docs/theory.md §3)."""
        if m is None or y is None or y.shape[2] != 1:
            return None
        y = y[:, :, 0]
        if None in self.delays():
            self.notes.append("invariant: needs constant delays")
            return None
        if self.scattering is not None:
            return self._scattering_invariant(y, m)
        if gain is None:
            return None
        return self._linear_invariant(name, y, m, gain)

    def _scattering_invariant(self, y: np.ndarray, m: np.ndarray) -> dict:
        info, dt = self.info, self.dt
        M = float(m.sum())
        mom = (m[:, None] * y).sum(axis=0)
        b = float(info.scattering_b)
        total = mom.copy()
        flight = np.zeros_like(mom)
        # waves travel controller → controller: even an undelayed one arrives a step later
        delay = {id(e): max(float(e.delay), info.step) for e in info.edges}
        for e in info.edges:
            s = find_column(self.cols, info.controllers[e.src - 1], f"s_out_{e.dst}")
            d = rows_of(delay[id(e)], dt)
            if s is None or d is None or not self.uniform:
                self.notes.append("invariant: the in-flight waves need every step and s_out recorded")
                flight = None
                break
            flight = flight + dt * window_sums(s[:, 0], d, None)
        sum_T = sum(delay.values())
        predicted = float(mom[0]) / (M + 0.5 * b * sum_T)
        out = {"quantity": "Σ m_i y_i + √(b/2) Σ_dir ∫_{t−T}^{t} s dτ (waves in flight)",
               "history": "zero (waves)", "predicted": predicted}
        if flight is not None:
            total = mom + math.sqrt(0.5 * b) * flight
            out["I0"] = json_float(total[0])
            out["max_drift"] = json_float(np.abs(total - total[0]).max())
        out["final"] = [float(v) for v in y[:, -1]]
        out["max_error"] = json_float(np.abs(y[:, -1] - predicted).max())
        return out

    def balanced(self) -> bool:
        inw = np.zeros(self.n + 1)
        outw = np.zeros(self.n + 1)
        for e in self.info.edges:
            inw[e.dst] += e.weight
            outw[e.src] += e.weight
        return bool(np.allclose(inw, outw, rtol=1e-12, atol=1e-12))

    def _linear_invariant(self, name: str, y: np.ndarray, m: np.ndarray, K: float) -> dict | None:
        info, dt = self.info, self.dt
        delays = self.delays()
        if not self.balanced():
            self.notes.append("invariant: the graph is not balanced; Σ m y is not conserved")
            return None
        if info.schedule and any(d > 0 for d in delays):
            self.notes.append("invariant: switching with delays is not covered")
            return None
        mom = (m[:, None] * y).sum(axis=0)
        conv = info.initial_history
        total = mom.copy()
        exact = self.uniform
        extra0 = np.zeros(info.n)       # what the history adds at t = 0, by receiving agent
        for e in info.edges:
            d = rows_of(e.delay, dt)
            if d is None or not self.uniform:
                exact = False
                continue
            src, dst = y[e.src - 1], y[e.dst - 1]
            if conv == "hold_initial":
                W = window_sums(src, d, src[0])
                extra0[e.dst - 1] += K * e.weight * float(e.delay) * src[0]
            else:
                W = window_sums(src, d, None)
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
        out["max_error"] = json_float(np.abs(y[:, -1] - per_agent).max())
        if exact:
            out["I0"] = json_float(total[0])
            out["max_drift"] = json_float(np.abs(total - total[0]).max())
        out["_per_agent"] = per_agent          # for the law's own additions; not recorded
        return out

    # -- standard sections -----------------------------------------------------------------
    def momentum(self) -> dict | None:
        """Σ p_i when the plants output a momentum p."""
        P = self.signal("p")
        if P is None:
            return None
        mom = P[:, :, 0].sum(axis=0)
        return {"initial": json_float(mom[0]), "final": json_float(mom[-1]),
                "max_deviation": json_float(np.abs(mom - mom[0]).max())}
