"""Muscle-driven reaching: Tahara & Luo, chapter 10 of the book, §2, eqs. (9), (16)–(17), (19)–(22).

The plant is the two-link arm with six muscles (`muscle_arm`): joint angles θ, end point
x = (L1 c1 + L2 c12, L1 s1 + L2 s12) (5), ẋ = J(θ)θ̇ (6)–(7), muscle tensions
F = ᾱ − (AB + B0) l̇ (8)/(10) with l̇ = Wᵀθ̇ and τ = W F (2)–(3). The law is a task-space
position feedback at the level of the muscle inputs ᾱ ∈ R⁶:

    ᾱ = −W⁺ Jᵀ K_p Δx + (I₆ − W⁺W) k_e,                            (9)
    W⁺ = Wᵀ(WWᵀ)⁻¹,   Δx = x − x_d,

and, under gravity (G(θ) = Z(θ)Θ, Θ = (M1, M2) unknown, (19)–(20)), its on-line gravity
compensation

    ᾱ = −W⁺ {Jᵀ K_p Δx − Z(θ) Θ̂} + (I₆ − W⁺W) k_e,                  (21)
    Θ̂(t) = Θ̂(0) − ∫₀ᵗ Γ⁻¹ Zᵀ(θ) (θ̇ + β Jᵀ Δx) dτ,                   (22)
    Z(θ) = [[g Lg1 c1, g (L1 c1 + Lg2 c12)], [0, g Lg2 c12]].

Velocity and damping. (9) and (21) contain no velocity feedback: the damping of the closed
loop is the muscles' own, W(AB + B0)Wᵀθ̇ in (12), and the law acts on it through A = diag(ᾱ):
the internal force (I₆ − W⁺W)k_e (co-contraction; it produces no joint torque since
W(I₆ − W⁺W) = 0) raises every ᾱ_i and so the joint damping. The only velocity the
controller uses is θ̇ in the update (22). With (9) unsaturated, E of (16),

    E = ½ θ̇ᵀ H θ̇ + ½ Δxᵀ K_p Δx,   Ė = −θ̇ᵀ W (AB + B0) Wᵀ θ̇ ≤ 0     (16), (17)

so x → x_d by LaSalle. Muscles only pull: the inputs are saturated to [0, abar_max] here
(Fig. 2 of the chapter), as the plant does too. A saturated input breaks (17).

Sampling: the controller samples θ, θ̇ at t_k and holds ᾱ over [t_k, t_k+1) (zero-order
hold). (22) is integrated by the explicit Euler rule Θ̂_{k+1} = Θ̂_k − h Γ⁻¹ Zᵀ (θ̇_k + β Jᵀ Δx_k),
h the controller period; the output `theta_hat` is the Θ̂_k the law used at t_k.

Ports
    y          [θ1, θ2, θ̇1, θ̇2] of the plant (connect ["arm.q1", "arm.q2", "arm.dq1", "arm.dq2"])
    u          the six muscle inputs ᾱ (saturated), to ["arm.u[1]", ..., "arm.u[6]"]
    abar_cmd   ᾱ of (9)/(21) before saturation (the clipping metrics read it)
    theta_hat  Θ̂ = (M̂1, M̂2) of (22) (zeros, constant, without gravity compensation)

Parameters (defaults: the plant's defaults and the [A] placeholder set of docs/human_motion.md)
    x_d        target end point [x, y] (m)
    Kp         task-space stiffness K_p: a number or [kx, ky] (N/m, > 0)
    k_e        internal-force vector k_e: a number (every muscle) or six values (N, ≥ 0)
    L1, L2     link lengths (m); W the constant 2×6 moment-arm matrix (m)
    abar_max   upper saturation of each input (N): a number or six values
    gravity    false: law (9); true: law (21) with the update (22)
    g, Lg1, Lg2   gravity and centres of mass, known to the law (19)–(20)
    Gamma_inv  Γ⁻¹ = diag(...) of (22): two values;  beta  β of (22);  theta_hat0  Θ̂(0)
    reach_tol, reach_tol_m, reach_by   the reach verdict (below)

The plant's parameters are the controller's own (it may run as a process and never reads
the FMU); change them in both places together.

Evidence after the run (`cosim.evidence`; `plain_run_evidence`: also for a plain
[[controller]] run). `energy` is the Ledger of E (16): the plant's kinetic energy K
plus ½ ΔxᵀK_pΔx from the recorded end point. `metrics` adds

    reach      ‖x − x_d‖ over the window [reach_by, stop_time]: pass when it stays within
               tol = reach_tol_m (m) if > 0, else reach_tol · ‖x(0) − x_d‖; also the
               settling time (last entry into the 2 % band of the initial distance)
    path       path length / straight-line distance ‖x(0) − x_d‖
    speed      end-point speed ‖ẋ‖: number of local maxima above 10 % of its maximum
    energy     E of (16) and whether it is non-increasing on the steps where no input is
               saturated (the hypothesis of (17))
    saturation fraction of the recorded steps each commanded ᾱ_i lies outside [0, abar_max]
    theta_hat  Θ̂ initial, final, min, max (gravity compensation only)

and `verdict` = "reached" | "not reached" with `verdict_pass`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from cosim.controller import Controller, Port
from cosim.evidence import Ledger, json_float

W_DEFAULT = [[0.03, -0.03, 0.0, 0.0, 0.03, -0.03],
             [0.0, 0.0, 0.03, -0.03, 0.03, -0.03]]

# the smallest |sin θ2| of the target posture: below it J(θ_d) is (nearly) singular
MIN_SIN_Q2 = 1e-2


def _floats(value: Any, n: int, name: str) -> np.ndarray:
    """A number (repeated n times) or a list of n numbers as a float vector."""
    try:
        a = np.atleast_1d(np.asarray(value, dtype=float)).ravel()
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r}: give a number or a list of {n} numbers") from None
    if a.size == 1:
        a = np.full(n, float(a[0]))
    if a.size != n:
        raise ValueError(f"{name} = {value!r}: give a number or a list of {n} numbers, not {a.size}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} = {value!r}: every value must be finite")
    return a


def kinematics(L1: float, L2: float, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """End point x (5) and Jacobian J (7) at θ = q."""
    c1, s1 = math.cos(q[0]), math.sin(q[0])
    c12, s12 = math.cos(q[0] + q[1]), math.sin(q[0] + q[1])
    x = np.array([L1 * c1 + L2 * c12, L1 * s1 + L2 * s12])
    J = np.array([[-L1 * s1 - L2 * s12, -L2 * s12], [L1 * c1 + L2 * c12, L2 * c12]])
    return x, J


def gravity_regressor(g: float, L1: float, Lg1: float, Lg2: float, q: np.ndarray) -> np.ndarray:
    """Z(θ) of (19)–(20): G(θ) = Z(θ) (M1, M2)ᵀ."""
    c1, c12 = math.cos(q[0]), math.cos(q[0] + q[1])
    return np.array([[g * Lg1 * c1, g * (L1 * c1 + Lg2 * c12)], [0.0, g * Lg2 * c12]])


def target_posture(L1: float, L2: float, xd: np.ndarray) -> tuple[float, float]:
    """cos θ2 and |sin θ2| of the posture(s) that put the end point at x_d."""
    c2 = (float(xd @ xd) - L1 * L1 - L2 * L2) / (2.0 * L1 * L2)
    return c2, math.sqrt(max(0.0, 1.0 - c2 * c2))


class MuscleReaching(Controller):
    """ᾱ = −W⁺{JᵀK_pΔx − ZΘ̂} + (I₆ − W⁺W)k_e, saturated to [0, abar_max] (Tahara & Luo (9), (21)–(22))."""

    inputs = {"y": Port("[θ1, θ2, θ̇1, θ̇2] of the arm", size=4)}
    outputs = {"u": Port("muscle inputs ᾱ, saturated to [0, abar_max]", size=6, unit="N"),
               "abar_cmd": Port("ᾱ of (9)/(21) before saturation", size=6, unit="N"),
               "theta_hat": Port("Θ̂ = (M̂1, M̂2) of (22)", size=2, unit="kg")}
    parameters = {"x_d": [-0.40, 0.20], "Kp": 10.0, "k_e": 20.0,
                  "L1": 0.30, "L2": 0.33, "W": W_DEFAULT, "abar_max": 1000.0,
                  "gravity": False, "g": 9.81, "Lg1": 0.15, "Lg2": 0.165,
                  "Gamma_inv": [20.0, 13.0], "beta": 10.0, "theta_hat0": [0.0, 0.0],
                  "reach_tol": 0.02, "reach_tol_m": 0.0, "reach_by": None}
    plain_run_evidence = True

    # -- parameters -------------------------------------------------------------------------
    @classmethod
    def check_parameters(cls, params):
        p = super().check_parameters(params)
        xd = _floats(p["x_d"], 2, "x_d")
        L1, L2 = float(p["L1"]), float(p["L2"])
        if not (L1 > 0 and L2 > 0):
            raise ValueError(f"L1 = {p['L1']!r}, L2 = {p['L2']!r}: link lengths must be > 0")
        r = float(np.hypot(*xd))
        if r > 2.0 * (L1 + L2):       # far outside: no posture to compute (and no overflow)
            c2, s2 = math.inf, 0.0
        else:
            c2, s2 = target_posture(L1, L2, xd)
        if abs(c2) > 1.0 + 1e-9:      # (round-off on the boundary itself: singular, below)
            raise ValueError(
                f"x_d = [{xd[0]:g}, {xd[1]:g}] is out of the arm's reach: its distance from the shoulder "
                f"is {r:.4g} m, the arm reaches {abs(L1 - L2):.4g} m to {L1 + L2:.4g} m (|L1 − L2| to L1 + L2); "
                "pick a target inside that ring")
        if s2 < MIN_SIN_Q2:
            raise ValueError(
                f"x_d = [{xd[0]:g}, {xd[1]:g}] needs a singular posture (elbow angle θ2 = "
                f"{math.degrees(math.acos(max(-1.0, min(1.0, c2)))):.3g}°, |sin θ2| = {s2:.2g} < {MIN_SIN_Q2:g}): "
                f"the arm is (almost) straight or folded there, J is singular and JᵀK_pΔx = 0 does not "
                f"imply Δx = 0; pick a target at a distance strictly between {abs(L1 - L2):.4g} m and "
                f"{L1 + L2:.4g} m from the shoulder")
        Kp = _floats(p["Kp"], 2, "Kp")
        if not np.all(Kp > 0):
            raise ValueError(f"Kp = {p['Kp']!r}: the stiffness K_p must be > 0")
        ke = _floats(p["k_e"], 6, "k_e")
        if not np.all(ke >= 0):
            raise ValueError(f"k_e = {p['k_e']!r}: the internal-force vector must be ≥ 0 (muscles only pull)")
        try:
            W = np.asarray(p["W"], dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"W = {p['W']!r}: give the 2×6 moment-arm matrix as two lists of six numbers") from None
        if W.shape != (2, 6) or not np.all(np.isfinite(W)):
            raise ValueError(f"W = {p['W']!r}: give the 2×6 moment-arm matrix as two lists of six numbers")
        sv = np.linalg.svd(W, compute_uv=False)
        if not sv[0] > 0 or sv[1] <= 1e-6 * sv[0]:
            raise ValueError(f"W is rank-deficient (singular values {sv[0]:.3g}, {sv[1]:.3g} m): W⁺ = Wᵀ(WWᵀ)⁻¹ "
                             "does not exist and the muscles cannot produce every joint torque")
        amax = _floats(p["abar_max"], 6, "abar_max")
        if not np.all(amax > 0):
            raise ValueError(f"abar_max = {p['abar_max']!r}: the input limit must be > 0")
        if not isinstance(p["gravity"], bool):
            raise ValueError(f"gravity = {p['gravity']!r}: use true (law (21)–(22)) or false (law (9))")
        gi = _floats(p["Gamma_inv"], 2, "Gamma_inv")
        if not np.all(gi > 0):
            raise ValueError(f"Gamma_inv = {p['Gamma_inv']!r}: Γ⁻¹ must be positive definite (> 0)")
        if not float(p["beta"]) >= 0:
            raise ValueError(f"beta = {p['beta']!r}: β must be ≥ 0")
        _floats(p["theta_hat0"], 2, "theta_hat0")
        if not float(p["g"]) >= 0:
            raise ValueError(f"g = {p['g']!r}: must be ≥ 0")
        if not (float(p["reach_tol"]) > 0 and float(p["reach_tol_m"]) >= 0):
            raise ValueError(f"reach_tol = {p['reach_tol']!r} must be > 0 and reach_tol_m = "
                             f"{p['reach_tol_m']!r} ≥ 0")
        if p["reach_by"] is not None and not float(p["reach_by"]) >= 0:
            raise ValueError(f"reach_by = {p['reach_by']!r}: a time in s ≥ 0")
        return p

    # -- life cycle -------------------------------------------------------------------------
    def setup(self, context):
        p = self.params
        self.h = float(context.step)
        self.xd = _floats(p["x_d"], 2, "x_d")
        self.Kp = np.diag(_floats(p["Kp"], 2, "Kp"))
        self.L1, self.L2 = float(p["L1"]), float(p["L2"])
        W = np.asarray(p["W"], dtype=float)
        self.W = W
        self.Wp = W.T @ np.linalg.inv(W @ W.T)                      # W⁺ = Wᵀ(WWᵀ)⁻¹
        self.internal = (np.eye(6) - self.Wp @ W) @ _floats(p["k_e"], 6, "k_e")   # (I₆ − W⁺W)k_e
        self.amax = _floats(p["abar_max"], 6, "abar_max")
        self.gravity = bool(p["gravity"])
        self.g, self.Lg1, self.Lg2 = float(p["g"]), float(p["Lg1"]), float(p["Lg2"])
        self.Gi = np.diag(_floats(p["Gamma_inv"], 2, "Gamma_inv"))
        self.beta = float(p["beta"])
        self.theta_hat = _floats(p["theta_hat0"], 2, "theta_hat0").copy()

    def step(self, t: float, inputs: dict[str, Any]) -> dict[str, Any]:
        y = np.asarray(inputs["y"], dtype=float).ravel()
        q, dq = y[:2], y[2:4]
        x, J = kinematics(self.L1, self.L2, q)
        dx = x - self.xd
        torque = J.T @ (self.Kp @ dx)                               # JᵀK_pΔx
        theta_hat = self.theta_hat.copy()
        if self.gravity:
            Z = gravity_regressor(self.g, self.L1, self.Lg1, self.Lg2, q)
            torque = torque - Z @ theta_hat                          # JᵀK_pΔx − ZΘ̂  (21)
            # (22), explicit Euler over the controller period
            self.theta_hat = theta_hat - self.h * (self.Gi @ (Z.T @ (dq + self.beta * (J.T @ dx))))
        cmd = -self.Wp @ torque + self.internal                      # (9) / (21)
        return {"u": np.clip(cmd, 0.0, self.amax), "abar_cmd": cmd, "theta_hat": theta_hat}

    # -- evidence (cosim.evidence) ----------------------------------------------------------
    @staticmethod
    def _arm(run) -> tuple[np.ndarray, np.ndarray] | None:
        """(end point (T, 2), end-point velocity (T, 2)) of the arm the law drives."""
        cols, plant = run.cols, run.info.plants[0]
        names = [f"{plant}.{v}" for v in ("x", "y", "dx", "dy")]
        if not all(n in cols for n in names):
            return None
        x = np.stack([cols[names[0]], cols[names[1]]], axis=1)
        v = np.stack([cols[names[2]], cols[names[3]]], axis=1)
        return x, v

    @classmethod
    def energy(cls, run):
        """E = ½ θ̇ᵀHθ̇ + ½ ΔxᵀK_pΔx (16): the plant's kinetic energy K plus the law's spring."""
        arm = cls._arm(run)
        K = run.column(run.info.plants[0], "K")
        if arm is None or K is None:
            run.notes.append("energy: needs the arm's outputs x, y and K recorded")
            return None
        x, _ = arm
        d = x - _floats(run.param("x_d"), 2, "x_d")[None, :]
        kp = _floats(run.param("Kp"), 2, "Kp")
        spring = 0.5 * (kp[None, :] * d * d).sum(axis=1)
        return Ledger("E = ½ θ̇ᵀHθ̇ + ½ ΔxᵀK_pΔx (Tahara & Luo (16))",
                      {"kinetic": K[:, 0], "spring": spring})

    @classmethod
    def invariant(cls, run):
        return None

    @classmethod
    def metrics(cls, run):
        arm = cls._arm(run)
        if arm is None:
            run.notes.append("reach: needs the arm's outputs x, y, dx, dy recorded")
            return {}
        x, v = arm
        t = run.t
        xd = _floats(run.param("x_d"), 2, "x_d")
        err = np.linalg.norm(x - xd[None, :], axis=1)
        d0 = float(err[0])
        stop = float(run.info.stop_time) if run.info.stop_time is not None else float(t[-1])
        out: dict[str, Any] = {}

        # reach: the verdict window [reach_by, stop]
        tol_m = float(run.param("reach_tol_m", 0.0) or 0.0)
        tol = tol_m if tol_m > 0 else float(run.param("reach_tol", 0.02)) * d0
        by = run.param("reach_by")
        by = 0.75 * stop if by is None else float(by)
        band = 0.02 * d0
        outside = np.nonzero(err > band)[0]
        if outside.size == 0:
            settle = float(t[0])
        elif outside[-1] + 1 < t.size:
            settle = float(t[outside[-1] + 1])
        else:
            settle = None                      # still outside the band at the last sample
        win = t >= by - 1e-12
        reach = {"x_d": [float(v) for v in xd], "x0": [float(v) for v in x[0]],
                 "initial_distance": d0, "final_distance": float(err[-1]),
                 "tol": tol, "tol_rule": (f"reach_tol_m = {tol_m:g} m" if tol_m > 0 else
                                          f"reach_tol = {float(run.param('reach_tol', 0.02)):g} × initial distance"),
                 "window": [by, stop], "settling_time": settle,
                 "settling_band": band}
        complete = float(t[-1]) >= stop - 0.5 * run.dt
        if run.status != "complete" or not complete:
            reach.update(verdict="undetermined", reason=f"the run {run.status}; the record ends at "
                         f"t = {float(t[-1]):g} s of stop_time = {stop:g} s")
            reach["pass"] = False
        elif not win.any() or by > stop:
            reach.update(verdict="undetermined", reason=f"reach_by = {by:g} s leaves no sample in the run")
            reach["pass"] = False
        else:
            worst = float(err[win].max())
            reach["max_distance_in_window"] = worst
            reach["pass"] = bool(np.all(np.isfinite(err)) and worst <= tol)
            reach["verdict"] = "reached" if reach["pass"] else "not reached"
        out["reach"] = reach

        # path: length of the end-point path / straight-line distance
        seg = np.linalg.norm(np.diff(x, axis=0), axis=1)
        length = float(seg.sum())
        out["path"] = {"length": length, "straight": d0, "ratio": json_float(length / d0) if d0 > 0 else None}

        # speed: local maxima of ‖ẋ‖ above 10 % of its maximum
        speed = np.linalg.norm(v, axis=1)
        out["speed"] = {"max": float(speed.max()), "t_max": float(t[int(speed.argmax())]),
                        "peaks_above_10pct": int(speed_peaks(speed, 0.1))}

        # energy (16) and (17): non-increasing while no input saturates
        cmd = run.column(run.info.controllers[0], "abar_cmd")
        amax = _floats(run.param("abar_max", 1000.0), 6, "abar_max")
        ledger = cls.energy(run)
        if cmd is not None:
            clipped = (cmd < 0.0) | (cmd > amax[None, :])
            out["saturation"] = {"fraction_clipped": [float(f) for f in clipped.mean(axis=0)],
                                 "fraction_any": float(clipped.any(axis=1).mean())}
        if ledger is not None:
            E = ledger.total
            dE = np.diff(E)
            free = ~clipped.any(axis=1) if cmd is not None else np.ones(t.size, bool)
            ok = free[:-1] & free[1:]
            scale = float(np.abs(E).max()) or 1.0
            inc = float(dE[ok].max()) if ok.any() else None
            out["energy"] = {"function": ledger.function, "initial": float(E[0]), "final": float(E[-1]),
                             "unsaturated_steps": int(ok.sum()),
                             "max_step_increase_unsaturated": inc,
                             "max_rel_step_increase_unsaturated": None if inc is None else inc / scale,
                             "non_increasing_unsaturated": None if inc is None else bool(inc <= 1e-6 * scale),
                             "max_rel_step_increase": float(dE.max() / scale) if dE.size else 0.0}

        th = run.column(run.info.controllers[0], "theta_hat")
        if th is not None and bool(run.param("gravity", False)):
            out["theta_hat"] = {"initial": [float(v) for v in th[0]], "final": [float(v) for v in th[-1]],
                                "min": [float(v) for v in th.min(axis=0)],
                                "max": [float(v) for v in th.max(axis=0)]}
        out["verdict"] = reach["verdict"]
        out["verdict_pass"] = reach["pass"]
        return out


def speed_peaks(speed: np.ndarray, frac: float = 0.1) -> int:
    """Local maxima of a sampled speed above frac × its maximum (a plateau counts once)."""
    s = np.asarray(speed, dtype=float)
    if s.size < 3:
        return 0
    d = np.sign(np.diff(s))
    # carry the last non-zero slope over flat steps, so a plateau is one peak
    for k in range(1, d.size):
        if d[k] == 0:
            d[k] = d[k - 1]
    top = np.nonzero((d[:-1] > 0) & (d[1:] < 0))[0] + 1
    return int(np.sum(s[top] > frac * s.max()))
