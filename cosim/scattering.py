"""Scattering (wave-variable) channels: Chopra & Spong (30)–(35), Theorems 8 and 9.

Every undirected edge {i, j} with ``graph.scattering = { b = ... }`` gets a scattering
block at each end, run inside that agent's controller (a `ScatteringTransform` on its
`ControllerRuntime`); only wave variables cross the network.

Sign convention (docs/theory.md §4.1): the one for which both the channel identity (33) and
the relation y_is = y_js(t − T_ij) − (φ_isj + φ_jsi(t − T_ij))/b in Theorem 9's proof hold.
At agent i's end of the edge, with own output y_i, reconstructed neighbour output
ŷ = y_js and coupling χ = χ_jsi = χ(ŷ − y_i):

    outgoing   s⁺_ij = (b ŷ − χ)/√(2b)        incoming   s⁻_ij = (b ŷ + χ)/√(2b)

Agent j's end is the mirror image. The channel (32) is  s⁺_ji(t) = s⁺_ij(t − T_ij),
s⁻_ij(t) = s⁻_ji(t − T_ji). So each end does the same thing per step:

 1. read the incoming wave s (zero before the first arrival: zero initial wave history),
 2. solve  b ŷ + w χ(ŷ − y_own) = √(2b) s  for ŷ — the plug-in's `reconstruct`
    (closed form for linear χ and the spring-damper, bracketed Newton otherwise),
 3. hand ŷ to the plug-in as this neighbour's value on ``nbr``; the plug-in applies
    u_i = Σ w χ(ŷ − y_i) as for an undelayed neighbour,
 4. send  s_out = (b ŷ − χ)/√(2b) = √(2b) ŷ − s  (χ = √(2b) s − b ŷ by step 2).

Power into the channel through an end: ½(‖s_out‖² − ‖s_in‖²) = −ŷᵀχ (algebraically, for
any χ) — which is (33). Each end accumulates it per step of length h:

    Ech_j(k) = h Σ_{l<k} ½(‖s_out(l)‖² − ‖s_in(l)‖²)          (energy through this end)

and the two ends of a channel add up to the wave energy in flight at tick k,

    Ech_j at i + Ech_i at j = (h/2) Σ_{l=k−d_ij}^{k−1} ‖s⁺_ij(l)‖² + (h/2) Σ_{l=k−d_ji}^{k−1} ‖s⁻_ji(l)‖²  ≥ 0,

exactly, for constant delays of d ticks and zero initial wave history — the sampled
form of V_ch (33). With loss or jitter the receiver holds stale waves and the identity
becomes an inequality that can fail: the recorded Ech then shows the energy the network
created or destroyed.

Ports added to the controller (per scattering neighbour j, size m = output size):
    input   s_in        multi-port of incoming waves, one slot per neighbour
    output  s_out_<j>   the wave sent to j
            yhat_<j>    the reconstructed output of j (ŷ)
            Ech_<j>     energy that entered the channel {i, j} through this end

Only plug-ins with a ``reconstruct(t, s_in, y_own, b, weight, meta, source)`` method
admit scattering (output_sync with sigma = 1, nonlinear_sync, kuramoto).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from .controller import Controller, Neighbours, Port
from .errors import RunFailure
from .runtime import ControllerRuntime, Delivery, SlotTransform

WAVE_PORT = "s_in"


def out_port(j: int | str) -> str:
    return f"s_out_{j}"


def scattering_ports(neighbours: Sequence[int | str], size: int) -> tuple[dict[str, Port], dict[str, Port]]:
    """The ports a scattering block adds to a controller with these neighbours."""
    ins = {WAVE_PORT: Port("incoming wave variables s_in, one slot per neighbour", size, multi=True)}
    outs: dict[str, Port] = {}
    for j in neighbours:
        outs[out_port(j)] = Port(f"wave variable sent to agent {j}", size)
        outs[f"yhat_{j}"] = Port(f"reconstructed output of agent {j}", size)
        outs[f"Ech_{j}"] = Port(f"energy that entered channel {{i, {j}}} through this end", 1, unit="J")
    return ins, outs


def supports_scattering(cls: type[Controller]) -> bool:
    return callable(getattr(cls, "reconstruct", None))


def _neighbour(slot) -> Any:
    edge = slot.meta.get("edge") if slot.meta else None
    return int(edge[0]) if edge is not None else slot.source


class ScatteringTransform(SlotTransform):
    """The scattering blocks of one agent (one per incoming wave slot).

    ScatteringTransform(b): b > 0 is the wave impedance; a slot's meta may override it
    with "scattering_b". Slots on port ``s_in`` must carry meta {"edge": (j, i), ...}
    (j = the neighbour) unless their source names are unique.
    """

    kind = "scattering"

    def __init__(self, b: float, y_port: str = "y", nbr_port: str = "nbr"):
        if not (b > 0 and math.isfinite(b)):
            raise ValueError(f"scattering b = {b!r}: the wave impedance must be > 0")
        self.b = float(b)
        self.y_port, self.nbr_port = y_port, nbr_port
        self._slots: list[tuple[int, Any, float]] = []      # (slot index, neighbour, b)
        self._pending: dict[str, np.ndarray] = {}
        self._E: dict[Any, float] = {}
        self._flow: dict[Any, float] = {}

    # -- serialization (remote hosts) ------------------------------------------------------
    def spec(self) -> dict:
        return {"kind": self.kind, "b": self.b, "y_port": self.y_port, "nbr_port": self.nbr_port}

    @classmethod
    def from_spec(cls, spec: Mapping[str, Any]) -> "ScatteringTransform":
        return cls(float(spec["b"]), spec.get("y_port", "y"), spec.get("nbr_port", "nbr"))

    # -- SlotTransform ---------------------------------------------------------------------
    def declare_ports(self, runtime: ControllerRuntime):
        self._slots = []
        size = None
        for idx, s in enumerate(runtime.slots):
            if s.port != WAVE_PORT:
                continue
            if size is not None and s.size != size:
                raise ValueError(f"controller {runtime.name!r}: wave slots of different sizes")
            size = s.size
            b = float(s.meta.get("scattering_b", self.b)) if s.meta else self.b
            self._slots.append((idx, _neighbour(s), b))
        nbrs = [j for _, j, _ in self._slots]
        if len(set(nbrs)) != len(nbrs):
            raise ValueError(f"controller {runtime.name!r}: two wave slots from the same neighbour")
        self._E = {j: 0.0 for j in nbrs}
        return scattering_ports(nbrs, size or 1)

    def before_step(self, runtime: ControllerRuntime, t: float, delivery: Delivery,
                    inputs: dict[str, Any]) -> None:
        ctrl = runtime.controller
        if not supports_scattering(type(ctrl)):
            raise RunFailure(f"controller {runtime.name!r} ({runtime.cls.__name__}) has no "
                             "reconstruct method, so it cannot sit behind a scattering channel",
                             component=runtime.name, time=t)
        y = np.atleast_1d(np.asarray(inputs[self.y_port], dtype=float)).ravel()
        h = float(runtime.context.step)
        vals, weights, sources, metas = [], [], [], []
        pending: dict[str, np.ndarray] = {}
        for idx, j, b in self._slots:
            slot = runtime.slots[idx]
            s = delivery.values[idx]
            s = np.zeros(slot.size) if s is None else np.asarray(s, dtype=float).ravel()
            if not delivery.active[idx]:
                # edge switched off: no coupling, the wave is reflected (no power flows)
                yhat, s_out = y.copy(), s.copy()
            else:
                try:
                    yhat = np.asarray(ctrl.reconstruct(t, s, y, b, slot.weight, slot.meta,
                                                       slot.source), dtype=float).ravel()
                except ValueError as exc:
                    raise RunFailure(f"controller {runtime.name!r}: scattering solve for "
                                     f"neighbour {j} failed at t = {t:g} s: {exc}",
                                     component=runtime.name, time=t) from exc
                s_out = math.sqrt(2.0 * b) * yhat - s
                vals.append(yhat)
                weights.append(slot.weight)
                sources.append(slot.source)
                metas.append(slot.meta)
            pending[out_port(j)] = s_out
            pending[f"yhat_{j}"] = yhat
            pending[f"Ech_{j}"] = np.array([self._E[j]])
            self._flow[j] = 0.5 * h * (float(s_out @ s_out) - float(s @ s))
        m = y.size
        if m == 1:
            arr = np.array([v[0] for v in vals], dtype=float)
        else:
            arr = np.array(vals, dtype=float) if vals else np.zeros((0, m))
        inputs[self.nbr_port] = Neighbours(arr, np.array(weights, dtype=float), tuple(sources),
                                           tuple(metas))
        self._pending = pending

    def after_step(self, runtime: ControllerRuntime, t: float, inputs: dict[str, Any],
                   outputs: dict[str, np.ndarray]) -> None:
        outputs.update(self._pending)
        for j, flow in self._flow.items():
            self._E[j] += flow
        self._flow = {}


def make_transform(spec: Mapping[str, Any]) -> SlotTransform:
    """A slot transform from its spec dict (as `ScatteringTransform.spec()` writes it)."""
    kind = spec.get("kind")
    if kind == ScatteringTransform.kind:
        return ScatteringTransform.from_spec(spec)
    raise ValueError(f"unknown slot transform kind {kind!r}")


def channel_energy(E_ij: np.ndarray, E_ji: np.ndarray) -> np.ndarray:
    """V_ch of channel {i, j} from the two ends' Ech columns (sampled (33))."""
    return np.asarray(E_ij, dtype=float) + np.asarray(E_ji, dtype=float)


# -- what the [agents] expansion builds for a scattering graph ---------------------------

@dataclass
class WaveLink:
    """One direction of a scattering channel: c<src>.s_out_<dst> → c<dst>.s_in."""

    src: str                 # "c1.s_out_2"
    dst: str                 # "c2.s_in"
    edge: tuple[int, int]    # (src agent, dst agent)
    delay: Any               # the edge's delay spec (the graph/network default when None)
    weight: float
    meta: dict               # Slot.meta of the receiving slot
    initial_history: str = "zero"


def wave_links(edges: Sequence, controllers: Sequence[str], b: float, default_delay: Any = None,
               weight_scale: float = 1.0, where: str = "agents.graph"
               ) -> tuple[list[WaveLink], dict[int, list[int]]]:
    """The controller-to-controller wave links of a scattering graph, and each agent's
    scattering neighbours (agent → [j, ...], the order of its s_in slots).

    `edges` are the graph's directed message edges (cosim.graph.Edge); every edge must
    have its reverse (scattering channels are undirected). Delays are those of the message
    edges: the wave sent from i to j travels with T_ij.
    """
    from .errors import BadInput
    pairs = {(int(e.src), int(e.dst)) for e in edges}
    for e in edges:
        if (int(e.dst), int(e.src)) not in pairs:
            raise BadInput(f"{where}.scattering: edge {e.src}->{e.dst} has no reverse; a scattering "
                           "channel needs an undirected edge (set directed = false)")
    links: list[WaveLink] = []
    nbrs: dict[int, list[int]] = {i: [] for i in range(1, len(controllers) + 1)}
    for e in edges:
        i, j = int(e.src), int(e.dst)
        delay = e.delay if e.delay is not None else default_delay
        const = delay if isinstance(delay, (int, float)) else (
            getattr(delay, "delay", None) if getattr(delay, "model", None) == "constant" else None)
        meta = {"edge": (i, j), "delay": None if const is None else float(const),
                "undirected": True, "scattering_b": float(b), "wave": True}
        links.append(WaveLink(f"{controllers[i - 1]}.{out_port(j)}", f"{controllers[j - 1]}.{WAVE_PORT}",
                              (i, j), delay, float(e.weight) * weight_scale, meta))
        nbrs[j].append(i)
    return links, nbrs
