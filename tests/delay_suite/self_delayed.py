"""A linear delayed law of our own for the delay-sweep suite (written from the user guide's
plug-in API): two integrators ẋ_i = u_i that see *their own* state with the same delay T
as their neighbour's,

    u_i = K (x_j(t − T) − x_i(t − T)).

The disagreement z = x_1 − x_2 obeys ż = −2K z(t − T), whose characteristic equation
s + 2K e^{−sT} = 0 has roots on the imaginary axis at s = ±i 2K when 2K T = π/2: the
critical delay is T* = π / (4K) (the classic result for delayed self-feedback). Unlike
Chopra & Spong's coupling (undelayed own output, Theorem 5) this law is not delay-robust.
"""

from __future__ import annotations

import numpy as np

from cosim.controller import Controller, Port


class SelfDelayedConsensus(Controller):
    inputs = {"own": Port("own state, delayed"), "other": Port("neighbour's state, delayed")}
    outputs = {"u": Port("input of the integrator")}
    parameters = {"K": 1.0, "peer": "p2", "plant_name": "p1"}
    plain_run_evidence = True

    def step(self, t, inputs):
        own, other = inputs["own"], inputs["other"]
        return {"u": float(self.params["K"]) * (float(other) - float(own))}

    @classmethod
    def metrics(cls, run):
        """verdict over [¾ stop, stop]: diverged when |z| exceeds 10 |z(0)|, converged below
        1e-3 |z(0)|, else bounded; undetermined for a run that did not complete."""
        z = run.column(run.param("plant_name"), "theta")[:, 0] - run.column(run.param("peer"), "theta")[:, 0]
        stop = float(run.info.stop_time)
        late = np.abs(z[run.t >= 0.75 * stop - 1e-12])
        if run.status != "complete" or late.size == 0:
            verdict = "undetermined"
        elif not np.all(np.isfinite(late)) or late.max() > 10 * abs(z[0]):
            verdict = "diverged"
        elif late.max() < 1e-3 * abs(z[0]):
            verdict = "converged"
        else:
            verdict = "bounded"
        return {"disagreement": {"initial": float(z[0]), "late_max": float(np.nanmax(late))},
                "verdict": verdict}
