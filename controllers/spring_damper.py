"""The naive delayed virtual spring-damper (RC-10's counter-example; docs/theory.md §2).

    u_i = Σ_{j ∈ N_i} w_ji [ K (x_j(t − T_ji) − x_i) + B (v_j(t − T_ji) − v_i) ]

A physical spring-damper between the agents would be passive; fed with *delayed*
positions and velocities it is not: the delay makes the coupling generate energy, and at
T = 1 s with K = 1, B = 0.5 on unit masses the oscillation grows (RC-10). The passive
alternative is the same spring-damper behind a scattering channel (nonlinear_sync with
chi = "spring_damper" on a graph with scattering = { b = ... }).

Ports: ``y`` = [x_1..x_d, v_1..v_d] (output = ["q", "dq"] for point masses), ``nbr`` the
same from each neighbour; output ``u`` (d values).

Energy for the verdict (`energy`): Σ V_i + Σ_e ¼ K w_e (x_src − x_dst)², the physical
energy of the springs were they undelayed (each undirected edge appears in both
directions, hence ¼).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cosim.controller import Controller, Port
from cosim.evidence import Ledger

from ._common import nbr_sum, out, own_rows, vec


class SpringDamper(Controller):
    """u_i = Σ_j w_ji [K (x_j(t−T) − x_i) + B (v_j(t−T) − v_i)] — not passive under delay."""

    inputs = {"y": Port("own [x, v]", size=0),
              "nbr": Port("neighbours' [x, v], delayed", size=0, multi=True)}
    outputs = {"u": Port("force", size=0)}
    parameters = {"K": 1.0, "B": 0.5}
    batch = True

    @classmethod
    def check_parameters(cls, params):
        p = super().check_parameters(params)
        if not (float(p["K"]) >= 0 and float(p["B"]) >= 0):
            raise ValueError("K and B must be >= 0")
        return p

    @classmethod
    def theorems(cls, setting):
        return (), ["spring_damper is the naive delayed virtual spring-damper: no theorem covers it "
                    "(delayed position/velocity coupling is not passive); the passive version is "
                    "nonlinear_sync with chi = \"spring_damper\" behind scattering (Theorem 8)"]

    @classmethod
    def energy(cls, run):
        q = run.signal("q")
        S = run.storage()
        if S is None or q is None:
            return None
        K = float(run.param("K", 1.0))
        springs = sum(0.25 * K * e.weight * ((q[e.src - 1] - q[e.dst - 1]) ** 2).sum(axis=1)
                      for e in run.edges)
        return Ledger("Σ V_i + Σ_e ¼ K w (q_src − q_dst)² (undelayed spring energy)",
                      {"storage": S, "springs": springs}, run.zoh_allowance("u"))

    def setup(self, context):
        self.K, self.B = float(self.params["K"]), float(self.params["B"])

    def step_batch(self, t, inputs):
        y = own_rows(inputs["y"])
        d = _half(y.shape[1])
        nbr = inputs["nbr"]
        x, v = y[nbr.row, :d], y[nbr.row, d:]
        vals = nbr.values
        terms = nbr.weights[:, None] * (self.K * (vals[:, :d] - x) + self.B * (vals[:, d:] - v))
        return {"u": nbr.nbr_sum(terms)}

    def step(self, t: float, inputs: dict[str, Any]) -> dict[str, Any]:
        y = vec(inputs["y"])
        d = _half(y.size)
        x, v = y[:d], y[d:]
        u = np.zeros(d)
        nbr = inputs["nbr"]
        if nbr is not None and len(nbr):
            vals = np.asarray(nbr.values, dtype=float).reshape(len(nbr), -1)
            w = np.asarray(nbr.weights, dtype=float)[:, None]
            u = nbr_sum(w * (self.K * (vals[:, :d] - x) + self.B * (vals[:, d:] - v)))
        return {"u": out(u)}


def _half(size: int) -> int:
    if size % 2:
        raise ValueError(f"y has {size} values; spring_damper needs [x..., v...] "
                         '(output = ["q", "dq"])')
    return size // 2
