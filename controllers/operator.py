"""A scripted human operator on the master arm of a bilateral teleoperator (docs/teleoperation.md).

The operator acts on the end point of an arm2 plant with a task-space force F, mapped to
joint torques by the transposed Jacobian of the end point x = l1 cos q1 + l2 cos(q1 + q2),
y = l1 sin q1 + l2 sin(q1 + q2):

    τ = J(q)ᵀ F  (+ G(q) when ``gravity = true``: the operator also holds the arm's weight)

``mode = "force"``: F(t) = F0 · bump(t), a smooth (sin²) pulse from ``t0`` lasting
``duration`` s; ``hold = true`` keeps F0 after the rise (a sin² ramp, then constant).

``mode = "spring"``: the hand is a spring-damper to a moving hand position,
F = k_h (x_h(t) − x) − b_h ẋ with ẋ = J q̇. The hand path x_h(t) is ``path`` — a table
[[t, x, y], ...] interpolated linearly (end values held) — or, without a table, the
function x_h(t) = x0 + A · ramp(t) with x0 = ``hand0`` (default: the end point at the first
step), A = ``amplitude`` and ramp a sin² rise over [t0, t0 + duration].

The arm's kinematics and gravity use this plug-in's own parameters (the arm2 plant's
defaults), so it never reads the FMU and runs unchanged as a process.

Outputs: ``tau`` (joint torques), ``F`` (task-space force on the end point), ``xh`` (hand
position; the end point in "force" mode), ``x`` (the end point).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cosim.controller import Controller, Port

from .delayed_tracking import ARM2_DEFAULTS, arm2_matrices


def arm2_tip(p: dict, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """End point (x, y) and its Jacobian ∂(x, y)/∂q of the arm2 plant."""
    l1, l2 = float(p["l1"]), float(p["l2"])
    c1, s1 = np.cos(q[0]), np.sin(q[0])
    c12, s12 = np.cos(q[0] + q[1]), np.sin(q[0] + q[1])
    x = np.array([l1 * c1 + l2 * c12, l1 * s1 + l2 * s12])
    J = np.array([[-l1 * s1 - l2 * s12, -l2 * s12], [l1 * c1 + l2 * c12, l2 * c12]])
    return x, J


def _sin2(t: float, t0: float, dur: float) -> float:
    """0 before t0, sin² rise to 1 over [t0, t0 + dur], 1 after."""
    if t <= t0:
        return 0.0
    if dur <= 0.0 or t >= t0 + dur:
        return 1.0
    return float(np.sin(0.5 * np.pi * (t - t0) / dur) ** 2)


class Operator(Controller):
    """Scripted human: τ = Jᵀ F (+ G), F a smooth force or a spring to a moving hand."""

    inputs = {"q": Port("master joint angles", size=2, unit="rad"),
              "dq": Port("master joint velocities", size=2, unit="rad/s")}
    outputs = {"tau": Port("operator joint torques Jᵀ F (+ G)", size=2, unit="N.m"),
               "F": Port("task-space force on the end point", size=2, unit="N"),
               "xh": Port("hand position (spring mode)", size=2, unit="m"),
               "x": Port("end point of the master arm", size=2, unit="m")}
    parameters = {"mode": "force", "F0": [1.0, 0.0], "t0": 0.5, "duration": 1.0, "hold": False,
                  "k_h": 200.0, "b_h": 20.0, "path": None, "hand0": None, "amplitude": [0.1, 0.0],
                  "gravity": False, **ARM2_DEFAULTS}

    @classmethod
    def check_parameters(cls, params):
        p = super().check_parameters(params)
        if p["mode"] not in ("force", "spring"):
            raise ValueError(f"mode = {p['mode']!r}: use \"force\" or \"spring\"")
        from .teleop import check_arm, num, vec2
        vec2(p, "F0"), vec2(p, "amplitude")
        for k in ("k_h", "b_h", "duration"):
            num(p, k, 0.0)
        num(p, "t0")
        for k in ("hold", "gravity"):
            if not isinstance(p[k], bool):
                raise ValueError(f"{k} = {p[k]!r} must be true or false")
        if p["hand0"] is not None:
            vec2(p, "hand0")
        if p["path"] is not None:
            try:
                a = np.asarray(p["path"], dtype=float)
            except (TypeError, ValueError):
                a = np.zeros((0, 0))
            if (a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < 1 or not np.isfinite(a).all()
                    or np.any(np.diff(a[:, 0]) <= 0)):
                raise ValueError("path must be [[t, x, y], ...] with finite numbers and increasing t")
        check_arm(p)
        return p

    def setup(self, context):
        p = self.params
        self.path = None if p["path"] is None else np.asarray(p["path"], float)
        self.x0 = None if p["hand0"] is None else np.asarray(p["hand0"], float)

    def hand(self, t: float, x_now: np.ndarray) -> np.ndarray:
        p = self.params
        if self.path is not None:
            a = self.path
            return np.array([np.interp(t, a[:, 0], a[:, 1]), np.interp(t, a[:, 0], a[:, 2])])
        if self.x0 is None:
            self.x0 = x_now.copy()
        return self.x0 + np.asarray(p["amplitude"], float) * _sin2(t, float(p["t0"]), float(p["duration"]))

    def step(self, t: float, inputs: dict[str, Any]) -> dict[str, Any]:
        p = self.params
        q = np.asarray(inputs["q"], float).ravel()
        dq = np.asarray(inputs["dq"], float).ravel()
        x, J = arm2_tip(p, q)
        if p["mode"] == "force":
            t0, dur = float(p["t0"]), float(p["duration"])
            if p["hold"]:
                s = _sin2(t, t0, dur)
            else:
                s = float(np.sin(np.pi * (t - t0) / dur) ** 2) if t0 < t < t0 + dur else 0.0
            F = np.asarray(p["F0"], float) * s
            xh = x
        else:
            xh = self.hand(t, x)
            F = float(p["k_h"]) * (xh - x) - float(p["b_h"]) * (J @ dq)
        tau = J.T @ F
        if p["gravity"]:
            tau = tau + arm2_matrices(p, q, dq)[2]
        return {"tau": tau, "F": F, "xh": xh, "x": x}
