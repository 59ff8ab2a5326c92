"""Linear diffusive coupling: Chopra & Spong (6), (12), (19); Theorems 2–5.

    u_i(t) = K(t) Σ_{j ∈ N_i(t)} w_ji (σ y_j(t − T_ji) − y_i(t))

The delays T_ji, the weights w_ji and the switching of N_i(t) belong to the network and
the graph: the law only sees what has been delivered on its ``nbr`` multi-port (a
`Neighbours` of the currently active edges, each with its weight). σ = −1 couples to the
negated neighbour outputs, the anti-synchronization law of Example 2 (Fig. 5):
with two agents u_1 = u_2 = −K(y_1 + y_2).

Parameters
    K      gain: a number or a table {t = [...], value = [...], interp = "previous"|"linear"}
    sigma  +1 (synchronize) or −1 (anti-synchronize)

Scattering: with σ = +1 the law is χ(z) = K(t) w z, whose local solve has the closed
form ŷ = (√(2b) s + K w y)/(b + K w) (docs/theory.md §4.1).
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from cosim.controller import Controller, Port
from cosim.evidence import Ledger, VerdictRule

from ._common import GainSchedule, nbr_sum, out, own_rows, vec


class OutputSync(Controller):
    """u_i = K(t) Σ_j w_ji (σ y_j(t − T_ji) − y_i)."""

    inputs = {"y": Port("own passive output y_i", size=0),
              "nbr": Port("neighbours' outputs y_j(t − T_ji)", size=0, multi=True)}
    outputs = {"u": Port("coupling input u_i", size=0)}
    parameters = {"K": 1.0, "sigma": 1}
    batch = True

    @classmethod
    def check_parameters(cls, params):
        p = super().check_parameters(params)
        g = GainSchedule(p["K"])
        if g.lower <= 0:
            raise ValueError(f"K must be > 0 at all times (Theorems 2–5 need 0 < K_l ≤ K(t)); "
                             f"got a minimum of {g.lower:g}")
        if p["sigma"] not in (1, -1, 1.0, -1.0):
            raise ValueError(f"sigma = {p['sigma']!r}: use 1 (synchronize) or -1 (anti-synchronize)")
        return p

    def setup(self, context):
        self.K = GainSchedule(self.params["K"])
        self.sigma = float(self.params["sigma"])

    def step(self, t: float, inputs: dict[str, Any]) -> dict[str, Any]:
        y = inputs["y"]
        nbr = inputs["nbr"]
        if isinstance(y, float):                  # scalar outputs: the common, fast case
            if nbr is None or not len(nbr):
                return {"u": 0.0}
            return {"u": self.K(t) * nbr_sum(nbr.weights * (self.sigma * nbr.values - y))}
        y = vec(y)
        u = np.zeros_like(y)
        if nbr is not None and len(nbr):
            vals = np.asarray(nbr.values, dtype=float).reshape(len(nbr), -1)
            w = np.asarray(nbr.weights, dtype=float)
            u = self.K(t) * nbr_sum(w[:, None] * (self.sigma * vals - y[None, :]))
        return {"u": out(u)}

    def step_batch(self, t, inputs):
        y = own_rows(inputs["y"])
        nbr = inputs["nbr"]
        terms = nbr.weights[:, None] * (self.sigma * nbr.values - y[nbr.row])
        return {"u": self.K(t) * nbr.nbr_sum(terms)}

    # -- evidence (cosim.evidence) ----------------------------------------------------------
    @classmethod
    def energy(cls, run):
        """2 Σ V_i plus K Σ_e w_e ∫_{t−T_e}^{t} ‖y_src‖² with delays (Theorems 2–5)."""
        if run.scattering is not None:
            return run.scattering_ledger()
        S = run.storage()
        K = run.param("K", 1.0)
        if isinstance(K, Mapping):          # a time-varying gain: Theorems 3/4, no delays
            if any((d or 0) > 0 for d in run.delays()):
                run.notes.append("lyapunov: a time-varying K with delays is not covered by Theorems 3–5")
                return None
            if S is None:
                return None
            return Ledger("2 Σ V_i (Theorems 3/4, (15))", {"storage": 2.0 * S}, run.zoh_allowance("u", factor=2.0))
        if S is None:
            return None
        ledger = run.delayed_coupling_ledger("2 Σ V_i + K Σ_e w ∫_{t−T}^{t} ‖y_j‖² (Theorem 5, (20))",
                                             2.0 * S, float(K), undelayed="2 Σ V_i (Theorem 2, (7))")
        ledger.zoh = run.zoh_allowance("u", factor=2.0)
        if run.initial_history == "none":   # the graph is balanced once every edge delivered
            ledger.from_time = run.first_delivery_time()
        return ledger

    @classmethod
    def invariant(cls, run):
        """Σ m_i y_i plus the messages in flight (balanced graph, σ = 1, constant K)."""
        K = run.param("K", 1.0)
        gain = None if isinstance(K, Mapping) or float(run.param("sigma", 1)) != 1.0 else float(K)
        name, y = run.coupled()
        return run.consensus_invariant(name, y, run.coupled_masses(), gain)

    @classmethod
    def theorems(cls, setting):
        if setting.scattering:
            return ("9", "8"), []
        if setting.delays:
            return ("5",), []
        return (("3", "4") if setting.switching else ("2",)), []

    @classmethod
    def verdict_rule(cls, run):
        return VerdictRule(anti=float(run.param("sigma", 1) or 1) == -1.0)

    # -- scattering (cosim.scattering) -----------------------------------------------------
    def reconstruct(self, t, s_in, y_own, b, weight=1.0, meta=None, source=None):
        """ŷ with b ŷ + K w (ŷ − y) = √(2b) s (closed form)."""
        if self.sigma != 1.0:
            raise ValueError("sigma = -1 has no scattering form: χ(z) must increase in the "
                             "reconstructed output; use sigma = 1 on scattering edges")
        kw = self.K(t) * weight
        return (math.sqrt(2.0 * b) * vec(s_in) + kw * vec(y_own)) / (b + kw)
