"""Nonlinear passive coupling: Chopra & Spong (24), (29); Theorems 6 and 7.

    u_i = Σ_{j ∈ N_i} w_ji χ_ji,     χ_ji = χ(y_j − y_i)     (static, Theorem 7)

or a dynamic passive χ with an internal state per edge (Theorem 6). The shipped dynamic
χ is the virtual spring-damper

    ż_ji = e_ji := y_j − y_i,        χ_ji = K z_ji + B e_ji,        V_ji = ½ K ‖z_ji‖²,

which satisfies (25): V̇_ji + S_ji = e_jiᵀ χ_ji with S_ji = B ‖e_ji‖² ≥ 0. On point masses
with y = velocity, z_ji is the spring's stretch x_j − x_i, so its initial value is the
initial position difference: give it with ``x0`` (agent → initial position) or ``z0``.

Sampled form. The controller runs every h seconds and its output is held over the step.
The spring state is integrated as z_{k+1} = z_k + h e_k and the spring force is taken at
the midpoint, χ_k = K (z_k + h e_k / 2) + B e_k. Then, exactly,

    V_ji(k+1) − V_ji(k) = h e_kᵀ χ_k − h B ‖e_k‖²,

the discrete version of (25): the sampled coupling is passive for every h (with a forward
Euler force instead, ½ K h² ‖e‖² of energy would be created each step).

Parameters
    chi    linear | tanh | sin | saturation | cubic (static), or spring_damper (dynamic)
    K      gain (static: χ = K f(z); spring_damper: stiffness)
    a      slope of tanh / sin (χ = K tanh(a z), K sin(a z))
    limit  saturation limit (χ = K clip(z, −limit, limit))
    B      damping of spring_damper
    z0     initial spring state: a number (every edge) or a table {"j->i" = value}
    x0     initial positions {"1" = x_1(0), ...}: the spring of edge j→i starts at
           x0[j] − x0[i] (takes precedence over z0); behind a scattering channel at half
           of it, (x0[j] − x0[i])/2, because the springs at the two ends of a channel act
           in series (docs/theory.md §4.3)

Outputs: ``u`` and ``Vc`` = Σ_j w_ji V_ji(t_k), the storage of this agent's dynamic χ's at
the step's start (0 for a static χ), recorded so the Lyapunov function (26)/(35) can be summed.

Scattering: ``reconstruct`` solves b ŷ + w χ(ŷ − y) = √(2b) s: closed form for linear χ
and for the spring-damper (ŷ = (√(2b)s − wK z + wB' y)/(b + wB'), B' = B + K h/2),
bracketed Newton otherwise (unique root for non-decreasing χ; for sin it needs b > K a).
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from cosim.controller import Controller, Port
from cosim.evidence import Ledger

from cosim.batch import csr_sum

from ._common import CHI_NAMES, StaticChi, edge_key, out, own_rows, self_dot, solve_scattering, vec


class NonlinearSync(Controller):
    """u_i = Σ_j w_ji χ(y_j − y_i), χ static (library) or a dynamic spring-damper."""

    inputs = {"y": Port("own passive output y_i", size=0),
              "nbr": Port("neighbours' outputs y_j", size=0, multi=True)}
    outputs = {"u": Port("coupling input u_i", size=0),
               "Vc": Port("storage Σ_j w_ji V_ji of the dynamic couplings", size=1)}
    parameters = {"chi": "tanh", "K": 1.0, "a": 1.0, "limit": 1.0, "B": 0.0,
                  "z0": 0.0, "x0": None}
    storage_output = "Vc"
    batch = True

    @classmethod
    def theorems(cls, setting):
        dynamic = setting.params.get("chi", "tanh") == "spring_damper"
        if setting.scattering:
            return (("8",) if dynamic else ("9", "8")), []
        return (("6",) if dynamic else ("7", "6")), []

    @classmethod
    def energy(cls, run):
        """Σ V_i + Σ_{(i,j)∈E} V_ji (Theorem 6, (26)); behind scattering channels (35)."""
        if run.scattering is not None:
            return run.scattering_ledger()
        S = run.storage()
        if S is None:
            return None
        terms = {"storage": S}
        Vc = run.signal("Vc")
        if Vc is not None:
            # (26) counts each undirected edge once; both ends hold a mirror copy of its
            # state (z_ij = −z_ji), so the recorded Vc of the two ends add up to twice V_ji
            terms["couplings"] = 0.5 * Vc[:, :, 0].sum(axis=0)
        return Ledger("Σ V_i + Σ_{(i,j)∈E} V_ji (Theorem 6, (26))", terms, run.zoh_allowance("u"))

    @classmethod
    def check_parameters(cls, params):
        p = super().check_parameters(params)
        if p["chi"] == "spring_damper":
            if not (float(p["K"]) >= 0 and float(p["B"]) >= 0 and float(p["K"]) + float(p["B"]) > 0):
                raise ValueError("spring_damper needs K >= 0, B >= 0, not both 0")
        elif p["chi"] in CHI_NAMES:
            StaticChi(p["chi"], float(p["K"]), float(p["a"]), float(p["limit"]))
        else:
            raise ValueError(f"chi = {p['chi']!r}: unknown coupling function (known: "
                             f"{', '.join(CHI_NAMES)}, spring_damper)")
        if p["x0"] is not None and not isinstance(p["x0"], Mapping):
            raise ValueError('x0 must be a table of initial positions by agent, e.g. '
                             'x0 = { "1" = 1.0, "2" = -1.0 }')
        z0 = p["z0"]
        if not isinstance(z0, (int, float, Mapping, list)):
            raise ValueError("z0 must be a number, a list (vector outputs) or a table "
                             '{"j->i" = value}')
        return p

    def setup(self, context):
        p = self.params
        self.h = float(context.step)
        self.dynamic = p["chi"] == "spring_damper"
        if self.dynamic:
            self.Ks, self.Bs = float(p["K"]), float(p["B"])
            self.Beff = self.Bs + 0.5 * self.Ks * self.h      # midpoint spring force
        else:
            self.chi = StaticChi(p["chi"], float(p["K"]), float(p["a"]), float(p["limit"]))
        self.z: dict[Any, np.ndarray] = {}
        self.w_seen: dict[Any, float] = {}

    # -- the spring state of one edge ------------------------------------------------------
    def _z(self, key: Any, size: int, scattered: bool = False) -> np.ndarray:
        z = self.z.get(key)
        if z is None:
            z = np.broadcast_to(vec(self._z0(key, scattered)), (size,)).astype(float).copy()
            self.z[key] = z
        return z

    def _z0(self, key: Any, scattered: bool):
        p = self.params
        if isinstance(key, tuple) and p["x0"] is not None:
            x0 = {str(k): v for k, v in p["x0"].items()}
            src, dst = str(key[0]), str(key[1])
            if src not in x0 or dst not in x0:
                raise ValueError(f"x0 has no initial position for agent {src if src not in x0 else dst}")
            # behind a scattering channel the two ends' springs act in series, so each
            # holds half of the stretch (docs/theory.md §4.3)
            return (vec(x0[src]) - vec(x0[dst])) * (0.5 if scattered else 1.0)
        z0 = p["z0"]
        if isinstance(z0, Mapping):
            name = f"{key[0]}->{key[1]}" if isinstance(key, tuple) else str(key)
            return z0.get(name, 0.0)
        return z0

    # -- stepping --------------------------------------------------------------------------
    def step(self, t: float, inputs: dict[str, Any]) -> dict[str, Any]:
        y = vec(inputs["y"])
        nbr = inputs["nbr"]
        u = np.zeros_like(y)
        updates = []
        if nbr is not None and len(nbr):
            vals = np.asarray(nbr.values, dtype=float).reshape(len(nbr), -1)
            metas = nbr.meta if len(nbr.meta) == len(nbr) else ({},) * len(nbr)
            for yj, w, src, meta in zip(vals, nbr.weights, nbr.sources, metas):
                e = yj - y
                if self.dynamic:
                    key = edge_key(src, meta)
                    z = self._z(key, y.size, bool(meta and "scattering_b" in meta))
                    u += w * (self.Ks * z + self.Beff * e)
                    updates.append((z, e))
                    self.w_seen[key] = float(w)
                else:
                    u += w * self.chi(e)
        vc = 0.0
        if self.dynamic:
            # storage at t_k (before the update), of every edge seen so far — also one that
            # is inactive at this tick under a switching schedule
            vc = sum(self.w_seen.get(k, 1.0) * 0.5 * self.Ks * float(z @ z)
                     for k, z in self.z.items())
            for z, e in updates:
                z += self.h * e
        return {"u": out(u), "Vc": vc}

    def step_batch(self, t, inputs):
        y = own_rows(inputs["y"])
        nbr = inputs["nbr"]
        e = nbr.values - y[nbr.row]
        w = nbr.weights[:, None]
        if not self.dynamic:
            return {"u": nbr.nbr_sum(w * self.chi(e)), "Vc": np.zeros(len(y))}
        if not hasattr(self, "_Z"):
            self._edge_state(nbr, y.shape[1])
        z = self._Z[nbr.edge]
        u = nbr.nbr_sum(w * (self.Ks * z + self.Beff * e))
        new = nbr.edge[self._first[nbr.edge] < 0]
        if new.size:            # edges delivering for the first time join the storage sum
            self._first[new] = self._ticks
            self._order = np.lexsort((np.arange(len(self._first)), self._first, self._conn_row))
            self._order = self._order[self._first[self._order] >= 0]
            counts = np.bincount(self._conn_row[self._order], minlength=len(y))
            self._ptr = np.concatenate([[0], np.cumsum(counts)])
        self._ticks += 1
        seen = self._order
        # as `step`: Σ over the agent's edges in the order they first delivered, at t_k
        vc = csr_sum(self._w[seen] * 0.5 * self.Ks * self_dot(self._Z[seen]), self._ptr)
        self._Z[nbr.edge] = z + self.h * e
        return {"u": u, "Vc": vc}

    def _edge_state(self, nbr, size: int) -> None:
        """Spring states of every connection of the block, as `step` would create them."""
        self._Z = np.array([np.broadcast_to(vec(self._z0(edge_key(None, m), False)), (size,))
                            for m in nbr.meta], dtype=float).reshape(len(nbr.meta), size)
        self._conn_row, self._w = nbr.edge_row, nbr.edge_weights
        self._first = np.full(len(nbr.meta), -1, dtype=np.int64)
        self._order = np.zeros(0, dtype=np.int64)
        self._ptr = np.zeros(len(nbr.ptr), dtype=np.int64)
        self._ticks = 0

    # -- scattering (cosim.scattering) -----------------------------------------------------
    def reconstruct(self, t, s_in, y_own, b, weight=1.0, meta=None, source=None):
        """ŷ with b ŷ + w χ(ŷ − y) = √(2b) s (docs/theory.md §4.1)."""
        c = math.sqrt(2.0 * b) * vec(s_in)
        y = vec(y_own)
        w = float(weight)
        if self.dynamic:
            z = self._z(edge_key(source, meta), y.size, scattered=True)
            return (c - w * self.Ks * z + w * self.Beff * y) / (b + w * self.Beff)
        chi = self.chi
        if chi.name == "linear":
            return (c + w * chi.K * y) / (b + w * chi.K)
        if not chi.monotone and b <= w * chi.max_negative_slope():
            raise ValueError(f"chi = sin with K·a·w = {w * chi.max_negative_slope():g} >= b = {b:g}: "
                             "the scattering solve is not unique; choose b > K a")
        return solve_scattering(c, y, b, lambda z: w * chi(z), lambda z: w * chi.deriv(z),
                                bound=None if chi.monotone else w * chi.K)
