"""Delay-robust position tracking: Chopra & Spong §4, (60)–(63); Example 3 (Fig. 6).

With r_i = q̇_i + λ q_i (60), the preliminary feedback

    τ_i = G_i(q_i) + D_i q̇_i − λ (M_i(q_i) q̇_i + C_i(q_i, q̇_i) q_i) + τ̄_i

turns the Lagrangian plant M q̈ + C q̇ + G + D q̇ = τ into M_i ṙ_i + C_i r_i = τ̄_i (61),
lossless from τ̄_i to r_i with storage V_i = ½ r_iᵀ M_i r_i (62). The agents are then
coupled by the delayed linear law (63)

    τ̄_i = K Σ_{j ∈ N_i} w_ji (r_j(t − T_ji) − r_i).

The neighbours send their plant outputs (q_j, q̇_j) — only plant outputs cross the
network — and the receiver forms r_j(t − T_ji) = q̇_j(t − T_ji) + λ q_j(t − T_ji).

Plant models (``model``):
    point_mass  m q̈ = τ (M = m, C = G = D = 0): τ = −λ m q̇ + τ̄, so q̇ = −λ q + r, m ṙ = τ̄
    arm2        the cosim arm2 plant (docs/models.md) with its inertia, Coriolis (the
                Christoffel C, Ṁ − 2C skew), gravity G = ∂P/∂q (gravity along −y) and
                viscous damping D = diag(d1, d2)
The plant's own parameters are controller parameters here (the controller is a separate
process and cannot read the FMU): the scenario repeats them. A mismatch leaves a residual
of the preliminary feedback that the theorem does not cover.

Ports: ``y`` = [q_1..q_d, q̇_1..q̇_d] (list the plant outputs in this order, e.g.
["q", "dq"] or ["q1", "q2", "dq1", "dq2"]), ``nbr`` the same from each neighbour;
outputs ``u`` (τ, d values), ``r`` (d), ``ubar`` (τ̄, d) and ``Vr`` = ½ rᵀ M r.

Sampling (point_mass only). The torque is held over each controller step h. With
``sampling = "exact"`` (default) the preliminary feedback is the zero-order-hold
equivalent

    τ = (τ̄ − λ m q̇) / (1 + λ h / 2),

for which r_{k+1} = r_k + (h/m) τ̄_k holds exactly in sampled time, so the conserved
quantity of the delayed coupling (docs/theory.md) holds to round-off and the consensus
value does not depend on h. ``sampling = "continuous"`` applies τ = −λ m q̇ + τ̄ as
written in continuous time, which leaves an O(h) drift of that quantity.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from cosim.controller import Controller, Port
from cosim.evidence import json_float

from ._common import nbr_sum, out, own_rows, self_dot, vec

ARM2_DEFAULTS = {"m1": 1.0, "m2": 1.0, "l1": 1.0, "l2": 1.0, "lc1": 0.5, "lc2": 0.5,
                 "I1": 1.0 / 12.0, "I2": 1.0 / 12.0, "g": 9.81, "d1": 0.0, "d2": 0.0}


def arm2_matrices(p: dict, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """M(q), C(q, q̇) (Christoffel form) and G(q) of the cosim arm2 plant."""
    m1, m2, l1, lc1, lc2, I1, I2, g = (p[k] for k in ("m1", "m2", "l1", "lc1", "lc2", "I1", "I2", "g"))
    c2, s2 = np.cos(q[1]), np.sin(q[1])
    a = m2 * l1 * lc2
    m22 = I2 + m2 * lc2 ** 2
    m12 = m22 + a * c2
    m11 = I1 + m1 * lc1 ** 2 + m2 * l1 ** 2 + m22 + 2.0 * a * c2
    M = np.array([[m11, m12], [m12, m22]])
    h = a * s2
    C = np.array([[-h * dq[1], -h * (dq[0] + dq[1])], [h * dq[0], 0.0]])
    c1, c12 = np.cos(q[0]), np.cos(q[0] + q[1])
    G = np.array([g * ((m1 * lc1 + m2 * l1) * c1 + m2 * lc2 * c12), g * m2 * lc2 * c12])
    return M, C, G


class DelayedTracking(Controller):
    """r-form tracking with delays: τ̄_i = K Σ_j w_ji (r_j(t − T_ji) − r_i), (63)."""

    inputs = {"y": Port("own [q, dq]", size=0),
              "nbr": Port("neighbours' [q, dq], delayed", size=0, multi=True)}
    outputs = {"u": Port("joint torques τ", size=0),
               "r": Port("r = dq + λ q", size=0),
               "ubar": Port("coupling torque τ̄", size=0),
               "Vr": Port("storage ½ rᵀ M r", size=1)}
    parameters = {"model": "point_mass", "lam": 1.0, "K": 1.0, "m": 1.0,
                  "sampling": "exact", "compensate_damping": True, **ARM2_DEFAULTS}
    coupled_output = "r"
    batch = True

    @classmethod
    def batch_for(cls, params):
        return params.get("model", "point_mass") == "point_mass"    # arm2: per agent (M, C, G)

    # -- evidence (cosim.evidence) ----------------------------------------------------------
    @classmethod
    def _exact_masses(cls, run):
        """m_i of m ṙ = τ̄, exact in sampled time only for point masses with the ZOH feedback."""
        if run.param("model", "point_mass") != "point_mass" or run.param("sampling", "exact") != "exact":
            return None
        return np.array([float(run.param("m", 1.0, i)) for i in range(run.n)])

    @classmethod
    def energy(cls, run):
        """2 Σ ½ rᵀMr + K Σ_e w_e ∫_{t−T_e}^{t} ‖r_src‖² (§4, (62)–(63))."""
        if run.scattering is not None:
            return run.scattering_ledger()
        K = run.param("K", 1.0)
        if isinstance(K, Mapping):
            return None
        Vr = run.signal("Vr")
        if Vr is None:
            return None
        ledger = run.delayed_coupling_ledger("2 Σ ½ rᵀMr + K Σ_e w ∫_{t−T}^{t} ‖r_j‖² (Chopra & Spong §4, (62)–(63))",
                                             2.0 * Vr[:, :, 0].sum(axis=0), float(K))
        m = cls._exact_masses(run)
        ledger.zoh = None if m is None else run.zoh_allowance("ubar", m, factor=2.0)
        if run.initial_history == "none":
            ledger.from_time = run.first_delivery_time()
        return ledger

    @classmethod
    def invariant(cls, run):
        """Σ m_i r_i plus the messages in flight; r* = λ q* fixes the common position."""
        K = run.param("K", 1.0)
        name, r = run.coupled()
        inv = run.consensus_invariant(name, r, cls._exact_masses(run),
                                      None if isinstance(K, Mapping) else float(K))
        if inv is None or run.scattering is not None:
            return inv
        q = run.signal("q")
        lam = float(run.param("lam", 1.0))
        per_agent = inv["_per_agent"]
        if q is not None and q.shape[2] == 1:
            if "predicted" in inv:
                inv["predicted_q"] = float(per_agent[0]) / lam
            inv["final_q"] = [float(v) for v in q[:, -1, 0]]
            inv["max_error_q"] = json_float(np.abs(q[:, -1, 0] - per_agent / lam).max())
        return inv

    @classmethod
    def theorems(cls, setting):
        return ("5",), ["delayed_tracking is Theorem 5's law on r = q̇ + λq (Chopra & Spong (60)–(63)): "
                        "A3 gives r_i(t − T_ij) − r_j → 0, hence q_i → q_j and q̇_i → 0"]

    @classmethod
    def metrics(cls, run):
        return {}       # the preliminary feedback does not conserve Σ p: no momentum claim

    @classmethod
    def declare_ports(cls, params):
        ins, outs = dict(cls.inputs), dict(cls.outputs)
        d = 2 if params.get("model") == "arm2" else 0
        if d:
            ins = {"y": Port("own [q1, q2, dq1, dq2]", size=4),
                   "nbr": Port("neighbours' [q1, q2, dq1, dq2], delayed", size=4, multi=True)}
            outs = {"u": Port("joint torques τ", size=2), "r": Port("r", size=2),
                    "ubar": Port("coupling torque τ̄", size=2), "Vr": Port("½ rᵀ M r", size=1)}
        return ins, outs

    @classmethod
    def check_parameters(cls, params):
        p = super().check_parameters(params)
        if p["model"] not in ("point_mass", "arm2"):
            raise ValueError(f"model = {p['model']!r}: use 'point_mass' or 'arm2'")
        if p["sampling"] not in ("exact", "continuous"):
            raise ValueError(f"sampling = {p['sampling']!r}: use 'exact' or 'continuous'")
        if not float(p["lam"]) > 0:
            raise ValueError(f"lam = {p['lam']!r}: λ must be > 0")
        if not float(p["K"]) > 0:
            raise ValueError(f"K = {p['K']!r}: the coupling gain must be > 0")
        if p["model"] == "point_mass" and not float(p["m"]) > 0:
            raise ValueError(f"m = {p['m']!r}: the mass must be > 0")
        return p

    def setup(self, context):
        p = self.params
        self.lam, self.K = float(p["lam"]), float(p["K"])
        self.arm = p["model"] == "arm2"
        self.h = float(context.step)
        self.exact = p["sampling"] == "exact" and not self.arm
        self.m = float(p["m"])
        self.arm_p = {k: float(p[k]) for k in ARM2_DEFAULTS}

    def _split(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if v.size % 2:
            raise ValueError(f"y has {v.size} values; delayed_tracking needs [q..., dq...] "
                             "(output = [\"q\", \"dq\"] or [\"q1\", \"q2\", \"dq1\", \"dq2\"])")
        d = v.size // 2
        return v[:d], v[d:]

    def step_batch(self, t, inputs):
        y = own_rows(inputs["y"])
        d = self._split(y[0])[0].size
        q, dq = y[:, :d], y[:, d:]
        lam, m = self.lam, self.m
        r = dq + lam * q
        nbr = inputs["nbr"]
        rj = nbr.values[:, d:] + lam * nbr.values[:, :d]
        tbar = self.K * nbr.nbr_sum(nbr.weights[:, None] * (rj - r[nbr.row]))
        tau = tbar - lam * m * dq
        if self.exact:
            tau = tau / (1.0 + 0.5 * lam * self.h)
        return {"u": tau, "r": r, "ubar": tbar, "Vr": 0.5 * m * self_dot(r)}

    def step(self, t: float, inputs: dict[str, Any]) -> dict[str, Any]:
        q, dq = self._split(vec(inputs["y"]))
        lam = self.lam
        r = dq + lam * q
        tbar = np.zeros_like(r)
        nbr = inputs["nbr"]
        if nbr is not None and len(nbr):
            vals = np.asarray(nbr.values, dtype=float).reshape(len(nbr), -1)
            d = r.size
            rj = vals[:, d:] + lam * vals[:, :d]
            w = np.asarray(nbr.weights, dtype=float)
            tbar = self.K * nbr_sum(w[:, None] * (rj - r[None, :]))
        if self.arm:
            p = self.arm_p
            M, C, G = arm2_matrices(p, q, dq)
            D = np.array([p["d1"], p["d2"]]) if self.params["compensate_damping"] else np.zeros(2)
            tau = G + D * dq - lam * (M @ dq + C @ q) + tbar
            vr = 0.5 * float(r @ M @ r)
        else:
            m = self.m
            if self.exact:
                tau = (tbar - lam * m * dq) / (1.0 + 0.5 * lam * self.h)
            else:
                tau = tbar - lam * m * dq
            vr = 0.5 * m * float(r @ r)
        return {"u": out(tau), "r": out(r), "ubar": out(tbar), "Vr": vr}
