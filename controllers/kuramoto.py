"""Kuramoto phase coupling: Chopra & Spong (39), §4 "Synchronization of Kuramoto Oscillators".

    u_i = (K/N) Σ_{j ∈ N_i} w_ji sin(θ_j − θ_i),     θ̇_i = ω_i + u_i  (plant phase_oscillator)

On the complete graph this is the Kuramoto model. N defaults to the number of agents
(``n_agents`` of the context), as in (39); set ``N`` to override it. With identical ω
the law is the static coupling φ = (K/N) sin of Theorem 7 in the rotating frame (41);
with distinct ω, (43)–(45) and docs/theory.md §6: frequency synchronization for K above K_inv.

Because sin is odd and every undirected edge appears in both directions with the same
weight, Σ_i u_i = 0 at every step, so Σ θ̇_i = Σ ω_i exactly (also in sampled time).

Scattering: χ(z) = (K/N) w sin z; the local solve is unique when b > K w / N.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from cosim.controller import Controller, Port
from cosim.evidence import VerdictRule

from ._common import StaticChi, nbr_sum, out, own_rows, solve_scattering, vec


class Kuramoto(Controller):
    """u_i = (K/N) Σ_j w_ji sin(θ_j − θ_i)."""

    inputs = {"y": Port("own phase θ_i", size=0),
              "nbr": Port("neighbours' phases θ_j", size=0, multi=True)}
    outputs = {"u": Port("phase input u_i", size=0)}
    parameters = {"K": 1.0, "N": 0}
    batch = True

    @classmethod
    def theorems(cls, setting):
        notes = ["Kuramoto (Chopra & Spong §4, (39)–(45)): identical ω with all |θ_i(0)| ≤ π/4 → "
                 "Theorem 7 in the rotating frame (phase sync); distinct ω → frequency sync for K > K_inv"]
        return (("9", "8") if setting.scattering else ("7",)), notes + _bounds(setting)

    @classmethod
    def verdict_rule(cls, run):
        return VerdictRule(angles=True)     # phases live on a circle: growing θ is no divergence

    @classmethod
    def check_parameters(cls, params):
        p = super().check_parameters(params)
        if not float(p["K"]) >= 0:
            raise ValueError(f"K = {p['K']!r}: the coupling gain must be >= 0")
        if int(p["N"]) < 0:
            raise ValueError(f"N = {p['N']!r}: must be >= 1 (0: the number of agents)")
        return p

    def setup(self, context):
        n = int(self.params["N"]) or (context.n_agents or 0)
        self.N = n if n > 0 else None
        self.K = float(self.params["K"])

    def _gain(self, n_nbr: int) -> float:
        return self.K / (self.N if self.N is not None else n_nbr + 1)

    def step(self, t: float, inputs: dict[str, Any]) -> dict[str, Any]:
        th = inputs["y"]
        nbr = inputs["nbr"]
        if isinstance(th, float):
            if nbr is None or not len(nbr):
                return {"u": 0.0}
            return {"u": self._gain(len(nbr)) * nbr_sum(nbr.weights * np.sin(nbr.values - th))}
        th = vec(th)
        u = np.zeros_like(th)
        if nbr is not None and len(nbr):
            vals = np.asarray(nbr.values, dtype=float).reshape(len(nbr), -1)
            w = np.asarray(nbr.weights, dtype=float)
            u = self._gain(len(nbr)) * nbr_sum(w[:, None] * np.sin(vals - th[None, :]))
        return {"u": out(u)}

    def step_batch(self, t, inputs):
        th = own_rows(inputs["y"])
        nbr = inputs["nbr"]
        gain = self.K / (self.N if self.N is not None else nbr.counts + 1.0)
        terms = nbr.weights[:, None] * np.sin(nbr.values - th[nbr.row])
        return {"u": np.reshape(gain, (-1, 1)) * nbr.nbr_sum(terms)}

    def reconstruct(self, t, s_in, y_own, b, weight=1.0, meta=None, source=None):
        """ŷ with b ŷ + (K/N) w sin(ŷ − θ) = √(2b) s."""
        g = self._gain(1) * float(weight)
        if g == 0:
            return math.sqrt(2.0 * b) * vec(s_in) / b
        if b <= g:
            raise ValueError(f"scattering with Kuramoto coupling needs b > K w / N = {g:g} for a "
                             "unique reconstruction; increase b")
        chi = StaticChi("sin", g, 1.0)
        return solve_scattering(math.sqrt(2.0 * b) * vec(s_in), vec(y_own), b, chi, chi.deriv, bound=g)


def _bounds(setting) -> list[str]:
    """K_inv and the necessary bound of docs/theory.md §6 from the plants' ω and initial phases."""
    notes: list[str] = []
    try:
        omega = [float(p["omega"]) for p in setting.plants]
        th0 = [float(s["theta"]) for s in setting.starts]
        K = float(setting.params.get("K", 1.0))
    except (KeyError, ValueError, TypeError):
        return notes
    if not omega or len(omega) != len(th0):
        return notes
    N = len(omega)
    dw = max(omega) - min(omega)
    arc = max(th0) - min(th0)
    if dw == 0:
        ok = all(abs(t) <= math.pi / 4 + 1e-12 for t in th0)
        notes.append(f"identical ω = {omega[0]:g}: " + ("all |θ_i(0)| ≤ π/4, Theorem 7 gives phase "
                     "synchronization for K > 0" if ok else "some |θ_i(0)| > π/4: the Theorem 7 "
                     "argument (Chopra & Spong, case |θ_i| ≤ π/4, (41)) does not cover these initial phases"))
    else:
        need = N * dw / (2 * (N - 1)) if N > 1 else 0.0
        line = f"distinct ω (spread {dw:g}), initial arc γ0 = {arc:.4g} rad; necessary K ≥ {need:.4g}"
        if 0 < arc < math.pi / 2:
            kinv = dw / math.sin(arc)
            line += f"; sufficient K > K_inv = Δω/sin γ0 = {kinv:.4g}"
            line += f" — K = {K:g}: " + ("frequency sync expected" if K > kinv else
                                         "below the necessary bound: no phase locking" if K < need else
                                         "between the bounds: not decided by these bounds")
        else:
            line += "; γ0 ≥ π/2: the invariance argument (docs/theory.md §6) does not apply"
        notes.append(line)
    return notes
