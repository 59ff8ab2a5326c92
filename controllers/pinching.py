"""Stable pinching with object-orientation control by two muscle-driven fingers (Tahara & Luo,
chapter 10, §3: eqs. (60), (62), (63)), for the plant ``finger_pinch``.

Sensed (the chapter's observable variables): the joint angles ``q = [q11, q12, q21, q22]`` and
the object angle ``theta``. Driven: the six muscle inputs ``u = [ᾱ_11, ᾱ_12, ᾱ_13, ᾱ_21, ᾱ_22,
ᾱ_23]`` (``u[1..6]`` of the plant). The law needs no model of the dynamics, only the finger
kinematics, tip radii r_i, face distances d_i and moment arms W_i: these are this plug-in's own
parameters (defaults equal to the plant's), so it never reads the FMU and runs unchanged as a
process over Zenoh or CAN.

With the plant's geometry (finger 1 on the +n side of the object, n = (cos θ, sin θ),
t = (−sin θ, cos θ), tip centres O_i(q_i), Jacobians J_i = ∂O_i/∂q_i, e_i = (1, 1)ᵀ):

    ∂Q_i/∂q_i = ±nᵀJ_i  (+ for finger 1, − for finger 2)          normal constraint (46)
    ∂R_i/∂q_i = −tᵀJ_i + r_i e_iᵀ                                  rolling constraint (47)
    Y1 − Y2  = (O2 − O1)·t          from q_i and θ only             (61)
    Δθ = θ − θ_d

    τ_pi = −(∂Q_i/∂q_i)ᵀ f_d + s (−1)^i r_i f_d/(r1 + r2) (Y1 − Y2) e_i      (60)
    τ_θi = s (−1)^i k_θ (∂R_i/∂q_i)ᵀ Δθ                                      (62)
    ᾱ_i  = max(0, W_i⁺ (τ_pi + τ_θi) + (I3 − W_i⁺W_i) k_ei),  W_i⁺ = W_iᵀ(W_iW_iᵀ)⁻¹   (63)

s = −1 (``book_signs = true``: s = +1, the printed signs, for comparison). Sign note: the printed signs of (60) and (62) (s = +1) are not passive with the
rolling constraint (47) as printed and multipliers that push (f_i > 0, (54)): in the plant's
equations the squeeze couple on the object is −f_d (Y1 − Y2) and ∂R_i/∂θ = (−1)^(i−1) d_i,
so with s = +1 the closed-loop "energy" (67) grows along the motion. With s = −1 the joint
torques are the gradient of the two potential terms of (67), and

    E = K + f_d (Y1 − Y2)² / (2 (r1 + r2)) + (d1 + d2) k_θ Δθ² / 2                    (67)

is non-increasing while no muscle input saturates (66). The plug-in outputs the potential part
``V`` (add the plant's kinetic energy ``E`` for (67)) and ``Y12`` = Y1 − Y2.

Rank loss with k_e = 0 (the chapter's non-physiological posture, Fig. 22): a W_i whose null
space is spanned by a positive vector (every muscle pulls against the others, as with the
default moment arms) maps any nonzero torque to W_i⁺τ with a negative entry, which the
saturation ᾱ ≥ 0 removes; only the internal force (I3 − W_i⁺W_i) k_ei keeps every muscle
active. `check_parameters` evaluates (63) for the grasp torque τ_p (60) at the start posture (``q0``,
``theta0``) and raises ValueError when a muscle input is negative there (k_ei too small, e.g. 0), unless
``allow_saturation = true``; the outputs ``active1``, ``active2`` (muscles with ᾱ > 0),
``rank1``, ``rank2`` (rank of the moment arms of the active muscles of finger i) and
``torque_err`` (‖W ᾱ − τ‖ over both fingers, the commanded torque the muscles cannot
deliver) record the loss during a run.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cosim.controller import Controller, Port
from cosim.evidence import Ledger

# the plant's defaults (fmus/finger_pinch/model.toml)
_A1 = 1.722421791189686
_PLANT = {
    "L11": 0.045, "L12": 0.035, "L21": 0.045, "L22": 0.035,
    "bx1": 0.06, "by1": 0.0, "bx2": -0.06, "by2": 0.0,
    "r1": 0.01, "r2": 0.01, "d1": 0.015, "d2": 0.015,
    "W11": [0.005, 0.004, -0.006], "W12": [0.0, 0.004, -0.003],
    "W21": [0.005, 0.004, -0.006], "W22": [0.0, 0.004, -0.003],
}

def finger_tip(i: int, q: np.ndarray, p: dict) -> tuple[np.ndarray, np.ndarray]:
    """Tip centre O_i and Jacobian J_i = ∂O_i/∂q_i of finger i (1 or 2; 2 is mirrored)."""
    L1, L2 = float(p[f"L{i}1"]), float(p[f"L{i}2"])
    sg = 1.0 if i == 1 else -1.0
    b = np.array([float(p[f"bx{i}"]), float(p[f"by{i}"])])
    c1, s1 = np.cos(q[0]), np.sin(q[0])
    c12, s12 = np.cos(q[0] + q[1]), np.sin(q[0] + q[1])
    O = b + np.array([sg * (L1 * c1 + L2 * c12), L1 * s1 + L2 * s12])
    J = np.array([[sg * (-L1 * s1 - L2 * s12), sg * (-L2 * s12)],
                  [L1 * c1 + L2 * c12, L2 * c12]])
    return O, J


def moment_arms(i: int, p: dict) -> np.ndarray:
    return np.array([np.asarray(p[f"W{i}1"], float), np.asarray(p[f"W{i}2"], float)])


def pinch_torques(q: np.ndarray, theta: float, p: dict) -> tuple[list[np.ndarray], float, float]:
    """(τ_p1 + τ_θ1, τ_p2 + τ_θ2), Y1 − Y2 and the potential V of (67) at q = [q1, q2], θ."""
    fd, kth, thd = float(p["f_d"]), float(p["k_theta"]), float(p["theta_d"])
    r = (float(p["r1"]), float(p["r2"]))
    n = np.array([np.cos(theta), np.sin(theta)])
    t = np.array([-np.sin(theta), np.cos(theta)])
    tips = [finger_tip(i, q[2 * (i - 1):2 * i], p) for i in (1, 2)]
    y12 = float((tips[1][0] - tips[0][0]) @ t)                      # (61)
    dth = theta - thd
    taus = []
    for i in (1, 2):
        _, J = tips[i - 1]
        sg = 1.0 if i == 1 else -1.0
        dQ = sg * (n @ J)                                           # ∂Q_i/∂q_i
        dR = -(t @ J) + r[i - 1]                                    # ∂R_i/∂q_i
        sign = (1.0 if p.get("book_signs") else -1.0) * (-1.0) ** i   # s (-1)^i
        tau_p = -dQ * fd + sign * r[i - 1] * fd / (r[0] + r[1]) * y12 * np.ones(2)   # (60)
        tau_th = sign * kth * dR * dth                              # (62)
        taus.append(tau_p + tau_th)
    V = fd * y12 ** 2 / (2.0 * (r[0] + r[1])) + 0.5 * (float(p["d1"]) + float(p["d2"])) * kth * dth ** 2
    return taus, y12, V


def muscle_inputs(tau: np.ndarray, W: np.ndarray, ke: np.ndarray) -> np.ndarray:
    """(63) before the saturation: W⁺τ + (I3 − W⁺W) k_e."""
    Wp = W.T @ np.linalg.inv(W @ W.T)
    return Wp @ tau + (np.eye(3) - Wp @ W) @ ke


class Pinching(Controller):
    """Tahara & Luo (60), (62), (63): stable pinching and object-orientation regulation."""

    inputs = {"q": Port("joint angles [q11, q12, q21, q22]", size=4, unit="rad"),
              "theta": Port("object angle", unit="rad")}
    outputs = {"u": Port("muscle inputs ᾱ (u[1..6] of finger_pinch), saturated at 0", size=6, unit="N"),
               "V": Port("potential part of (67): f_d (Y1−Y2)²/(2(r1+r2)) + (d1+d2) k_θ Δθ²/2", unit="J"),
               "Y12": Port("Y1 − Y2 from q and θ (61)", unit="m"),
               "active1": Port("number of muscles of finger 1 with ᾱ > 0"),
               "active2": Port("number of muscles of finger 2 with ᾱ > 0"),
               "rank1": Port("rank of the moment arms of finger 1's active muscles (2 = full)"),
               "rank2": Port("rank of the moment arms of finger 2's active muscles (2 = full)"),
               "torque_err": Port("‖W ᾱ − (τ_p + τ_θ)‖ over both fingers: torque lost to saturation", unit="N.m")}
    parameters = {
        "f_d": 0.2, "theta_d": 0.0, "k_theta": 2.0,
        "k_e1": [1.0, 1.0, 1.0], "k_e2": [1.0, 1.0, 1.0],
        **_PLANT,
        "q0": [_A1, np.pi / 4, _A1, np.pi / 4], "theta0": 0.0,
        "allow_saturation": False,
        "book_signs": False,
        # RC-14's criteria over [criteria_after, stop_time]: the "pinch" section of run.json
        "criteria_after": 4.0, "tol_f": 5e-3, "tol_lambda": 1e-3, "tol_y12": 5e-5, "tol_theta": 1.745e-3,
    }
    plain_run_evidence = True       # a plain [[controller]] run reports "lyapunov" and "pinch"

    # -- what the run shows (plain-run evidence; `plant` = the finger_pinch plant) ---------
    @classmethod
    def energy(cls, run):
        """E of (67): the plant's kinetic energy E plus this law's potential V."""
        K, V = run.signal("E"), run.signal("V")
        if K is None or V is None:
            return None
        return Ledger("K + f_d (Y1 − Y2)²/(2(r1 + r2)) + (d1 + d2) k_θ Δθ²/2 (Tahara & Luo (67))",
                      {"kinetic": K[0, :, 0], "potential": V[0, :, 0]})

    @classmethod
    def metrics(cls, run):
        """Section "pinch": the largest |f_i − f_d|, |λ_i|, |Y1 − Y2| and |θ − θ_d| over
        [criteria_after, stop_time], each against its tolerance, and a verdict that needs the
        whole window ("pinched" | "not pinched" | "undetermined")."""
        t = run.t
        sig = {k: run.signal(k) for k in ("f1", "f2", "lam1", "lam2", "Y12", "theta")}
        if any(v is None for v in sig.values()):
            return {}
        g = {k: v[0, :, 0] for k, v in sig.items()}
        after = float(run.param("criteria_after", 4.0))
        stop = float(run.info.stop_time) if run.info.stop_time is not None else float(t[-1])
        win = t >= after - 1e-12
        sec: dict[str, Any] = {"window": [after, stop]}
        if run.status != "complete" or float(t[-1]) < stop - 0.5 * run.dt or not win.any():
            sec.update(verdict="undetermined", passed=False,
                       reason=f"the run {run.status}; record to t = {float(t[-1]):g} s, window [{after:g}, {stop:g}] s")
        else:
            fd, thd = float(run.param("f_d")), float(run.param("theta_d"))
            worst = {"f": float(np.abs(np.stack([g["f1"], g["f2"]])[:, win] - fd).max()),
                     "lambda": float(np.abs(np.stack([g["lam1"], g["lam2"]])[:, win]).max()),
                     "y12": float(np.abs(g["Y12"][win]).max()),
                     "theta": float(np.abs(g["theta"][win] - thd).max())}
            tol = {k: float(run.param(f"tol_{k}")) for k in worst}
            sec.update({f"max_{k}_error": v for k, v in worst.items()})
            sec["tolerances"] = tol
            sec["passed"] = bool(all(worst[k] <= tol[k] for k in worst))
            sec["verdict"] = "pinched" if sec["passed"] else "not pinched"
        return {"pinch": sec, "verdict": sec["verdict"], "verdict_pass": sec["passed"]}

    @classmethod
    def check_parameters(cls, params):
        p = super().check_parameters(params)
        for name in ("L11", "L12", "L21", "L22", "r1", "r2", "d1", "d2"):
            if not float(p[name]) > 0:
                raise ValueError(f"{name} = {p[name]} must be > 0")
        if not float(p["f_d"]) >= 0 or not float(p["k_theta"]) >= 0:
            raise ValueError(f"f_d = {p['f_d']} and k_theta = {p['k_theta']} must be >= 0")
        for name in ("W11", "W12", "W21", "W22", "k_e1", "k_e2"):
            if np.asarray(p[name], float).shape != (3,):
                raise ValueError(f"{name} = {p[name]} must be a list of 3 numbers (one per muscle)")
        if np.asarray(p["q0"], float).shape != (4,):
            raise ValueError(f"q0 = {p['q0']} must be [q11, q12, q21, q22]")
        for i in (1, 2):
            W = moment_arms(i, p)
            sv = np.linalg.svd(W, compute_uv=False)
            if not sv[-1] > 1e-9 * sv[0]:
                raise ValueError(f"W{i}1, W{i}2: the moment arms of finger {i} have rank < 2")
        if not p["allow_saturation"]:
            hold = {**p, "k_theta": 0.0}          # the grasp itself (60); the orientation step may saturate briefly
            taus, _, _ = pinch_torques(np.asarray(p["q0"], float), float(p["theta0"]), hold)
            for i in (1, 2):
                a = muscle_inputs(taus[i - 1], moment_arms(i, p), np.asarray(p[f"k_e{i}"], float))
                if a.min() < 0.0:
                    bad = [k + 1 for k in range(3) if a[k] < 0.0]
                    raise ValueError(
                        f"k_e{i} = {list(p[f'k_e{i}'])}: at the start posture (q0, theta0) the pinch torque (60) through (63) asks muscle(s) "
                        f"{bad} of finger {i} for a negative input (W⁺τ + (I3 − W⁺W)k_e = {np.round(a, 4).tolist()} N); "
                        "muscles only pull, so the saturation cuts it, the active muscles' moment arms lose "
                        "rank and the commanded torque is not delivered — Tahara & Luo's k_e = 0 case, where "
                        "W_i degenerates and the fingers reach a non-physiological posture. Raise the internal "
                        f"force k_e{i} (e.g. [1, 1, 1]), or set allow_saturation = true to run it anyway (the "
                        "outputs rank1, rank2, active1, active2 and torque_err then record the loss)")
        return p

    def setup(self, context):
        p = self.params
        self.W = [moment_arms(i, p) for i in (1, 2)]
        self.ke = [np.asarray(p[f"k_e{i}"], float) for i in (1, 2)]

    def step(self, t: float, inputs: dict[str, Any]) -> dict[str, Any]:
        q = np.asarray(inputs["q"], float).ravel()
        theta = float(inputs["theta"])
        taus, y12, V = pinch_torques(q, theta, self.params)
        u, ranks, active, err = [], [], [], 0.0
        for i in range(2):
            a = np.maximum(muscle_inputs(taus[i], self.W[i], self.ke[i]), 0.0)
            on = a > 0.0
            active.append(float(on.sum()))
            ranks.append(float(np.linalg.matrix_rank(self.W[i][:, on], tol=1e-9)) if on.any() else 0.0)
            err += float(np.sum((self.W[i] @ a - taus[i]) ** 2))
            u.append(a)
        return {"u": np.concatenate(u), "V": V, "Y12": y12, "active1": active[0], "active2": active[1],
                "rank1": ranks[0], "rank2": ranks[1], "torque_err": float(np.sqrt(err))}
