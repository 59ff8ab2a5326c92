"""Approximate-Jacobian control of a 2-link arm (Cheah, "Approximate Jacobian Control for
Robot Manipulators", the book's chapter; docs/approximate_jacobian.md).

Two plug-ins for the `arm2` plant (planar, gravity along −y). Neither reads the FMU: the
controller's *own* estimates of the kinematics (L1, L2) and of the dynamics are its
parameters, so the same class runs in-process or as a process over Zenoh/CAN.

``approx_jacobian_setpoint`` — §3, eq. (6) with the adaptive gravity term (25)–(26):

    e  = x − x_d                  (x measured: the plant's end-point outputs x, y)
    τ  = −Ĵᵀ(q) k_p s(e) − b_v q̇ + Z(q) ψ̂                                       (25)
    ψ̂̇ = −L Zᵀ(q) (q̇ + α Ĵᵀ(q) s(e))                                            (26)

    Ĵ(q) the 2-link Jacobian with the estimated lengths L1, L2; s(·) the componentwise
    saturation s_i(θ) = clip(θ, ±gamma) — strictly increasing for |θ| < γ, = ±γ beyond,
    s_i² ≤ 2 S_i with S_i(θ) = ∫₀^θ s_i (so c̄ = 2 in (8)); Z(q) = [[c1, c12], [0, c12]] the
    gravity regressor of arm2, g(q) = Z(q) ψ with ψ = (g(m1 lc1 + m2 l1), g m2 lc2) (24).

    `check_notes` evaluates Theorem 1's gain conditions — b_v > α c0, (11) and (21) — for
    the parameters (see `setpoint_gain_condition`), for `cosim check`.

``adaptive_jacobian_tracking`` — §4, eqs. (32)–(47):

    ẋ_r = ẋ_d − α Δx,  q̇_r = Ĵ⁻¹(q, θ̂_k) ẋ_r,  ŝ_x = Y_k(q, q̇) θ̂_k − ẋ_r = Ĵ q̇ − ẋ_r,
    s = q̇ − q̇_r = Ĵ⁻¹ ŝ_x,  q̈_r = Ĵ⁻¹ ẍ_r + (d/dt Ĵ⁻¹) ẋ_r,  ẍ_r = ẍ_d − α Δẋ
    τ  = −Ĵᵀ(Kv Δẋ + Kp Δx) − Ĵᵀ K ŝ_x + Y_d(q, q̇, q̇_r, q̈_r) θ̂_d                 (44)
    θ̂̇_k = L_k Y_kᵀ(q, q̇)(Kv Δẋ + Kp Δx)                                          (46)
    θ̂̇_d = −L_d Y_dᵀ(q, q̇, q̇_r, q̈_r) s                                            (47)

    θ_k = (L1, L2): J(q)q̇ = Y_k(q, q̇) θ_k, Y_k = [[−s1 q̇1, −s12 (q̇1+q̇2)], [c1 q̇1, c12 (q̇1+q̇2)]].
    θ_d = (p1..p5) with M11 = p1 + 2 p3 c2, M12 = p2 + p3 c2, M22 = p2, C = p3 s2 [[−q̇2,
    −(q̇1+q̇2)], [q̇1, 0]], g = (p4 c1 + p5 c12, p5 c12). The desired path is a circle
    x_d(t) = centre + radius (cos ωt, sin ωt). Δẋ uses the measured end point
    differentiated backward over the controller period (the law needs ẋ, as the book says).

Both estimate updates are explicit Euler over the controller period.

Input ``y`` = [q1, q2, dq1, dq2, x, y] of the arm (connect those six plant outputs).
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from cosim.controller import Controller, Port

ARM2_TRUE = {"m1": 1.0, "m2": 1.0, "l1": 1.0, "l2": 1.0, "lc1": 0.5, "lc2": 0.5,
             "I1": 1.0 / 12.0, "I2": 1.0 / 12.0, "g": 9.81}
MIN_SIGMA = 0.05          # σ_min(Ĵ) below this at the start or the set point: singular


# -- arm geometry ---------------------------------------------------------------------------
def jac(L1: float, L2: float, q) -> np.ndarray:
    s1, c1 = math.sin(q[0]), math.cos(q[0])
    s12, c12 = math.sin(q[0] + q[1]), math.cos(q[0] + q[1])
    return np.array([[-L1 * s1 - L2 * s12, -L2 * s12], [L1 * c1 + L2 * c12, L2 * c12]])


def fk(L1: float, L2: float, q) -> np.ndarray:
    return np.array([L1 * math.cos(q[0]) + L2 * math.cos(q[0] + q[1]),
                     L1 * math.sin(q[0]) + L2 * math.sin(q[0] + q[1])])


def ik_elbow(L1: float, L2: float, x) -> float | None:
    """cos of the elbow angle that puts the end point at x, or None out of reach."""
    c2 = (x[0] ** 2 + x[1] ** 2 - L1 ** 2 - L2 ** 2) / (2.0 * L1 * L2)
    return None if abs(c2) > 1.0 else c2


def gravity_regressor(q) -> np.ndarray:
    c1, c12 = math.cos(q[0]), math.cos(q[0] + q[1])
    return np.array([[c1, c12], [0.0, c12]])


def inertia(p: Mapping[str, float], q2: float) -> np.ndarray:
    a = p["m2"] * p["l1"] * p["lc2"]
    m22 = p["I2"] + p["m2"] * p["lc2"] ** 2
    m11 = p["I1"] + p["m1"] * p["lc1"] ** 2 + p["m2"] * p["l1"] ** 2 + m22 + 2 * a * math.cos(q2)
    m12 = m22 + a * math.cos(q2)
    return np.array([[m11, m12], [m12, m22]])


def _floats(v: Any, n: int, name: str) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float).ravel()
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {v!r}: give {n} numbers") from None
    if a.size == 1 and n > 1:
        a = np.repeat(a, n)
    if a.size != n or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} = {v!r}: give {n} finite numbers")
    return a


BIG = 1e9                 # gains, estimates and sizes beyond this are not a controller's


def _positive(p: Mapping[str, Any], name: str, n: int = 1, allow_zero: bool = False,
              lo: float = 1e-9, hi: float = BIG) -> np.ndarray:
    """n numbers in (0 or lo, hi]: > 0 (≥ 0 with allow_zero), not below lo unless 0, ≤ hi."""
    a = _floats(p[name], n, name)
    if not np.all(a >= 0 if allow_zero else a > 0):
        raise ValueError(f"{name} = {p[name]!r}: must be {'≥' if allow_zero else '>'} 0")
    if np.any((a != 0) & (a < lo)) or np.any(a > hi):
        raise ValueError(f"{name} = {p[name]!r}: must lie between {lo:g} and {hi:g}")
    return a


def _bounded(p: Mapping[str, Any], name: str, n: int, hi: float = BIG) -> np.ndarray:
    a = _floats(p[name], n, name)
    if np.any(np.abs(a) > hi):
        raise ValueError(f"{name} = {p[name]!r}: each value must lie within ±{hi:g}")
    return a


def _check_lengths(p, names=("L1", "L2")) -> tuple[float, float]:
    if len(names) == 1:
        L = _floats(p[names[0]], 2, names[0])
        what = f"{names[0]} = {p[names[0]]!r}"
    else:
        L = np.array([_floats(p[k], 1, k)[0] for k in names])
        what = f"{names[0]} = {p[names[0]]!r}, {names[1]} = {p[names[1]]!r}"
    if not np.all((L >= 1e-6) & (L <= 1e6)):
        raise ValueError(f"{what}: the estimated link lengths must be > 0 (between 1e-06 and 1e+06 m)")
    return float(L[0]), float(L[1])


def _check_reach(L1: float, L2: float, x, what: str) -> float:
    """The elbow angle (elbow-up branch, q2 > 0) the estimated kinematics give for x."""
    r = float(np.hypot(*x))
    c2 = ik_elbow(L1, L2, x)
    if c2 is None:
        raise ValueError(f"{what} = [{x[0]:g}, {x[1]:g}] is out of reach: its distance from the shoulder is "
                         f"{r:.4g} m, the estimated arm (L1 = {L1:g}, L2 = {L2:g}) reaches "
                         f"{abs(L1 - L2):.4g} m to {L1 + L2:.4g} m; pick a point inside that ring")
    q2 = math.acos(c2)
    if math.sin(q2) * L1 * L2 < MIN_SIGMA * (L1 + L2):
        raise ValueError(f"{what} = [{x[0]:g}, {x[1]:g}] needs an (almost) straight or folded arm "
                         f"(elbow {math.degrees(q2):.3g}°): Ĵ is singular there; pick a point strictly "
                         f"between {abs(L1 - L2):.4g} m and {L1 + L2:.4g} m from the shoulder")
    return q2


def _start_q(plant: Mapping[str, Any] | None) -> np.ndarray:
    start = dict((plant or {}).get("start") or {})
    q = np.array([float(start.get("q1", 0.0)), float(start.get("q2", 0.0))])
    if not np.all(np.isfinite(q)):
        raise ValueError(f"the plant's start (q1, q2) = ({q[0]:g}, {q[1]:g}) rad is not finite")
    return np.mod(q + math.pi, 2 * math.pi) - math.pi


def _true_lengths(plant: Mapping[str, Any] | None) -> tuple[float, float]:
    par = dict((plant or {}).get("parameters") or {})
    return float(par.get("l1", ARM2_TRUE["l1"])), float(par.get("l2", ARM2_TRUE["l2"]))


def _singular_start_note(L1, L2, q0) -> str | None:
    sv = np.linalg.svd(jac(L1, L2, q0), compute_uv=False)
    if sv[-1] < MIN_SIGMA:
        return (f"Ĵ is singular at the start q(0) = ({q0[0]:.4g}, {q0[1]:.4g}) rad with L1 = {L1:g}, "
                f"L2 = {L2:g} (σ_min = {sv[-1]:.3g} < {MIN_SIGMA:g}): Ĵ loses rank there, so Ĵᵀ(·) "
                "drops a task direction and Ĵ⁻¹ does not exist; start the arm bent (sin q2 ≠ 0)")
    return None


# -- Theorem 1's gain condition --------------------------------------------------------------
def setpoint_gain_condition(params: Mapping[str, Any], q0=None) -> dict:
    """Theorem 1's sufficient conditions for the parameters, over the elbow range between
    the start and the set point (± `check_margin`), with c̄ = 2 for the saturation:

        p    = max ‖Jᵀ − Ĵᵀ‖ for |L_i − L̂_i| ≤ L_err_i                        (7)
        c0   = max of the bound (14): α|…| ≤ α c0 ‖q̇‖²  (needs ‖M‖: the designer's
               inertia estimate m1, m2, lc1, lc2, I1, I2, l1 = L1)
        λ_Ĵ  = min σ_min(Ĵ)²
        (11) k_p + α b_v > ½ α² c̄ max λ_max(Ĵ M Ĵᵀ)   (V of (10) positive definite)
        b_v > α c0,  and (21) min{2(1 − αc0/b_v)/(ā + α), 2āαλ_Ĵ/(ā + α)} > p,  ā = k_p/b_v."""
    L1, L2 = float(params["L1"]), float(params["L2"])
    kp, bv, alpha = float(params["kp"]), float(params["bv"]), float(params["alpha"])
    gamma = float(params["gamma"])
    dL = _floats(params["L_err"], 2, "L_err")
    xd = _floats(params["x_d"], 2, "x_d")
    q0 = np.zeros(2) if q0 is None else np.asarray(q0, float)
    q2d = _check_reach(L1, L2, xd, "x_d")
    # the elbow-up branch: compare |q2|
    lo, hi = sorted((abs(q0[1]) % (2 * math.pi), q2d))
    m = float(params.get("check_margin", 0.2))
    q2s = np.linspace(max(lo - m, 1e-6), min(hi + m, math.pi - 1e-6), 241)
    inert = {k: float(params[k]) for k in ("m1", "m2", "lc1", "lc2", "I1", "I2")}
    inert["l1"] = L1
    sbar = gamma * math.sqrt(2.0)                      # max ‖s(e)‖
    p = c0 = vmax = 0.0
    lam = math.inf
    for q2 in q2s:
        q = np.array([0.0, q2])                        # norms depend on q2 only
        Jh = jac(L1, L2, q)
        dJ1 = np.array([[0.0, 0.0], [dL[0], 0.0]])          # ∂J/∂l1 · ΔL1 at q1 = 0
        s12, c12 = math.sin(q2), math.cos(q2)
        dJ2 = np.array([[-s12, -s12], [c12, c12]]) * dL[1]
        # worst sign combination of the two length errors
        p = max(p, max(np.linalg.norm(a * dJ1 + b * dJ2, 2) for a in (1, -1) for b in (1, -1)))
        sv = np.linalg.svd(Jh, compute_uv=False)
        lam = min(lam, sv[-1] ** 2)
        M = inertia(inert, q2)
        nM, nJ = np.linalg.norm(M, 2), sv[0]
        # ∂Ĵ/∂q1 and ∂Ĵ/∂q2
        Jq1 = np.array([[-L1 - L2 * c12, -L2 * c12], [-L2 * s12, -L2 * s12]])
        Jq2 = np.array([[-L2 * c12, -L2 * c12], [-L2 * s12, -L2 * s12]])
        dJn = math.hypot(np.linalg.norm(Jq1, 2), np.linalg.norm(Jq2, 2))
        h = inert["m2"] * L1 * inert["lc2"] * abs(math.sin(q2))
        t1 = sbar * nJ * h * (1.0 + math.sqrt(2.0)) / 2.0      # sᵀĴ(½Ṁ − S)q̇ = sᵀĴ Cᵀq̇
        t2 = (nJ + p) * nJ * nM                                # ṡᵀĴMq̇, ‖ṡ‖ ≤ ‖J q̇‖
        t3 = sbar * dJn * nM                                   # sᵀ(dĴ/dt)Mq̇
        c0 = max(c0, t1 + t2 + t3)
        vmax = max(vmax, np.linalg.eigvalsh(Jh @ M @ Jh.T)[-1])
    abar = kp / bv
    first = 2.0 * (1.0 - alpha * c0 / bv) / (abar + alpha)
    second = 2.0 * abar * alpha * lam / (abar + alpha)
    c11 = kp + alpha * bv > 0.5 * alpha ** 2 * 2.0 * vmax
    res = {"c11_lhs": kp + alpha * bv, "c11_rhs": alpha ** 2 * vmax, "p": p, "c0": c0, "lambda_J": lam, "abar": abar, "alpha": alpha,
           "bv_gt_alpha_c0": bv > alpha * c0, "cond11": bool(c11),
           "first": first, "second": second, "cond21": bool(min(first, second) > p),
           "q2_range": [float(q2s[0]), float(q2s[-1])]}
    res["holds"] = bool(res["bv_gt_alpha_c0"] and c11 and res["cond21"])
    return res


class _ModelFreeLaw(Controller):
    """Cheah's Lyapunov functions ((10), (49)) need the true M and J, which the controller
    does not have: no energy ledger and no conserved quantity are claimed."""

    @classmethod
    def energy(cls, run):
        return None

    @classmethod
    def invariant(cls, run):
        return None


class ApproxJacobianSetpoint(_ModelFreeLaw):
    """τ = −Ĵᵀk_p s(x − x_d) − b_v q̇ + Z(q)ψ̂,  ψ̂̇ = −L Zᵀ(q̇ + αĴᵀs)  (Cheah (25)–(26))."""

    inputs = {"y": Port("[q1, q2, dq1, dq2, x, y] of the arm", size=6)}
    outputs = {"u": Port("joint torques τ", size=2, unit="N.m"),
               "e": Port("x − x_d", size=2, unit="m"),
               "psi_hat": Port("gravity estimates ψ̂ (26)", size=2, unit="N.m")}
    parameters = {"x_d": [1.2, 0.6], "L1": 1.1, "L2": 0.9, "kp": 60.0, "bv": 20.0,
                  "alpha": 0.5, "gamma": 0.1, "L_adapt": [20.0, 20.0], "psi_hat0": [0.0, 0.0],
                  # for the gain check only (the law itself does not use them):
                  "L_err": [0.1, 0.1], "m1": 1.0, "m2": 1.0, "lc1": 0.5, "lc2": 0.5,
                  "I1": 1.0 / 12.0, "I2": 1.0 / 12.0, "check_margin": 0.2,
                  # the verdict
                  "tol": 1e-4, "settle_by": None}
    plain_run_evidence = True

    @classmethod
    def check_parameters(cls, params):
        p = super().check_parameters(params)
        L1, L2 = _check_lengths(p)
        xd = _bounded(p, "x_d", 2, 1e6)
        _check_reach(L1, L2, xd, "x_d")
        for k in ("kp", "bv", "alpha", "gamma", "tol"):
            _positive(p, k)
        _positive(p, "L_adapt", 2, allow_zero=True)
        _bounded(p, "psi_hat0", 2)
        _positive(p, "L_err", 2, allow_zero=True, hi=1e6)
        for k in ("m1", "m2", "lc1", "lc2", "I1", "I2"):
            _positive(p, k, allow_zero=k != "m1" and k != "m2", hi=1e6)
        _positive(p, "check_margin", allow_zero=True, hi=math.pi)
        if p["settle_by"] is not None and not float(p["settle_by"]) >= 0:
            raise ValueError(f"settle_by = {p['settle_by']!r}: a time in s ≥ 0")
        return p

    @classmethod
    def check_plant(cls, params, plant):
        note = _singular_start_note(float(params["L1"]), float(params["L2"]), _start_q(plant))
        if note:
            raise ValueError(note)

    @classmethod
    def check_notes(cls, params, plant=None):
        cls.check_plant(params, plant)
        q0 = _start_q(plant)
        r = setpoint_gain_condition(params, q0)
        ok = lambda b: "holds" if b else "FAILS"  # noqa: E731
        l1, l2 = _true_lengths(plant)
        actual = max(abs(l1 - float(params["L1"])), 0), abs(l2 - float(params["L2"]))
        within = actual[0] <= _floats(params["L_err"], 2, "L_err")[0] + 1e-12 and \
            actual[1] <= _floats(params["L_err"], 2, "L_err")[1] + 1e-12
        return [
            f"Cheah Theorem 1 (approximate-Jacobian set point, adaptive gravity (25)–(26)) over "
            f"q2 ∈ [{r['q2_range'][0]:.3f}, {r['q2_range'][1]:.3f}] rad: "
            + ("all gain conditions hold" if r["holds"] else "the gain condition FAILS (sufficient only: "
               "the run may still converge)"),
            f"  (7)  p = max‖Jᵀ − Ĵᵀ‖ = {r['p']:.4g} for |L − L̂| ≤ L_err = {list(params['L_err'])}"
            f" (the plant's l1, l2 = {l1:g}, {l2:g}: {'within' if within else 'OUTSIDE'} L_err)",
            f"  b_v > αc0: {float(params['bv']):g} > {r['alpha'] * r['c0']:.4g} (c0 = {r['c0']:.4g}) "
            f"{ok(r['bv_gt_alpha_c0'])}",
            f"  (11) k_p + αb_v > ½α²c̄ max λ(ĴMĴᵀ) (c̄ = 2): {r['c11_lhs']:.4g} > {r['c11_rhs']:.4g} "
            f"{ok(r['cond11'])}",
            f"  (21) min{{2(1 − αc0/b_v)/(ā+α) = {r['first']:.4g}, 2āαλ_Ĵ/(ā+α) = {r['second']:.4g}}} "
            f"> p = {r['p']:.4g} (ā = k_p/b_v = {r['abar']:.4g}, λ_Ĵ = {r['lambda_J']:.4g}): "
            f"{ok(r['cond21'])}",
        ]

    def setup(self, context):
        p = self.params
        self.h = float(context.step)
        self.xd = _floats(p["x_d"], 2, "x_d")
        self.L1, self.L2 = float(p["L1"]), float(p["L2"])
        self.kp, self.bv, self.alpha = float(p["kp"]), float(p["bv"]), float(p["alpha"])
        self.gamma = float(p["gamma"])
        self.La = np.diag(_floats(p["L_adapt"], 2, "L_adapt"))
        self.psi = _floats(p["psi_hat0"], 2, "psi_hat0").copy()
        self.first = True

    def step(self, t: float, inputs: dict[str, Any]) -> dict[str, Any]:
        y = np.asarray(inputs["y"], dtype=float).ravel()
        q, dq, x = y[:2], y[2:4], y[4:6]
        if self.first:
            self.first = False
            note = _singular_start_note(self.L1, self.L2, q)
            if note:
                raise ValueError(note)
        e = x - self.xd
        s = np.clip(e, -self.gamma, self.gamma)
        Jh = jac(self.L1, self.L2, q)
        Z = gravity_regressor(q)
        psi = self.psi.copy()
        tau = -Jh.T @ (self.kp * s) - self.bv * dq + Z @ psi                      # (25)
        self.psi = psi - self.h * (self.La @ (Z.T @ (dq + self.alpha * (Jh.T @ s))))   # (26)
        return {"u": tau, "e": e, "psi_hat": psi}

    # -- evidence ---------------------------------------------------------------------------
    @classmethod
    def metrics(cls, run):
        out = _reach_metrics(run, "e", float(run.param("tol", 1e-4)), run.param("settle_by"),
                             "psi_hat", "‖x − x_d‖ to the set point", "reach")
        # Theorem 1's gain condition for this run's gains, from its recorded start (for sweeps)
        plant, cols = run.info.plants[0] if run.info.plants else None, run.cols
        q1, q2 = cols.get(f"{plant}.q1"), cols.get(f"{plant}.q2")
        if q1 is not None and q2 is not None and len(q1):
            params = {k: run.param(k, v) for k, v in cls.parameters.items()}
            try:
                r = setpoint_gain_condition(cls.check_parameters(params), _start_q(
                    {"start": {"q1": float(q1[0]), "q2": float(q2[0])}}))
            except (ValueError, TypeError) as exc:
                run.notes.append(f"gain_condition: {exc}")
            else:
                out["gain_condition"] = {k: (bool(v) if isinstance(v, (bool, np.bool_)) else
                                             [float(x) for x in v] if isinstance(v, list) else float(v))
                                         for k, v in r.items()}
        return out


def _reach_metrics(run, col: str, tol: float, by, est: str | tuple[str, ...], what: str,
                   section: str) -> dict:
    """The error ‖col‖ over the run and a windowed verdict: "reached" when it stays ≤ tol over
    [by, stop] (by = ¾ stop by default), "undetermined" when the run did not complete."""
    ctrl = run.info.controllers[0]
    e = run.column(ctrl, col)
    if e is None:
        run.notes.append(f"{what}: needs the controller's output {col} recorded")
        return {}
    t = run.t
    err = np.linalg.norm(e, axis=1)
    stop = float(run.info.stop_time) if run.info.stop_time is not None else float(t[-1])
    by = 0.75 * stop if by is None else float(by)
    win = t >= by - 1e-12
    m: dict[str, Any] = {"quantity": what, "tol": tol, "window": [by, stop],
                         "initial_error": float(err[0]), "final_error": float(err[-1]),
                         "max_error": float(np.nanmax(err))}
    complete = float(t[-1]) >= stop - 0.5 * run.dt
    if run.status != "complete" or not complete:
        m.update(verdict="undetermined", passed=False,
                 reason=f"the run {run.status}; the record ends at t = {float(t[-1]):g} s of {stop:g} s")
    elif not win.any():
        m.update(verdict="undetermined", passed=False, reason=f"window start {by:g} s leaves no sample")
    else:
        worst = float(err[win].max())
        m["max_error_in_window"] = worst
        m["passed"] = bool(np.all(np.isfinite(err)) and worst <= tol)
        m["verdict"] = "reached" if m["passed"] else "not reached"
    out = {section: m}
    for name in ((est,) if isinstance(est, str) else est):
        th = run.column(ctrl, name)
        if th is not None:
            out[name] = {"initial": [float(v) for v in th[0]], "final": [float(v) for v in th[-1]],
                         "min": [float(v) for v in th.min(axis=0)], "max": [float(v) for v in th.max(axis=0)]}
    out["verdict"] = m["verdict"]
    out["verdict_pass"] = m["passed"]
    return out


# -- §4: the adaptive Jacobian tracking law ---------------------------------------------------
def kin_regressor(q, dq) -> np.ndarray:
    """Y_k(q, q̇) with J(q) q̇ = Y_k θ_k, θ_k = (L1, L2) (Property 4)."""
    s1, c1 = math.sin(q[0]), math.cos(q[0])
    s12, c12 = math.sin(q[0] + q[1]), math.cos(q[0] + q[1])
    w = dq[0] + dq[1]
    return np.array([[-s1 * dq[0], -s12 * w], [c1 * dq[0], c12 * w]])


def dyn_regressor(q, dq, v, a) -> np.ndarray:
    """Y_d(q, q̇, v, a) with M(q) a + C(q, q̇) v + g(q) = Y_d θ_d (Property 3, (42)) for arm2:
    θ_d = (p1, p2, p3, p4, p5), M11 = p1 + 2p3 c2, M12 = p2 + p3 c2, M22 = p2,
    C = p3 s2 [[−q̇2, −(q̇1 + q̇2)], [q̇1, 0]], g = (p4 c1 + p5 c12, p5 c12)."""
    c1, c2, s2, c12 = math.cos(q[0]), math.cos(q[1]), math.sin(q[1]), math.cos(q[0] + q[1])
    return np.array([
        [a[0], a[1], 2 * c2 * a[0] + c2 * a[1] - s2 * dq[1] * v[0] - s2 * (dq[0] + dq[1]) * v[1], c1, c12],
        [0.0, a[0] + a[1], c2 * a[0] + s2 * dq[0] * v[0], 0.0, c12]])


def arm2_theta_d(p: Mapping[str, float]) -> np.ndarray:
    """θ_d of `dyn_regressor` for arm2 parameters (the plant's truth, for comparisons)."""
    p2 = p["I2"] + p["m2"] * p["lc2"] ** 2
    return np.array([p["I1"] + p["m1"] * p["lc1"] ** 2 + p["m2"] * p["l1"] ** 2 + p2, p2,
                     p["m2"] * p["l1"] * p["lc2"], p["g"] * (p["m1"] * p["lc1"] + p["m2"] * p["l1"]),
                     p["g"] * p["m2"] * p["lc2"]])


def circle(centre, radius: float, omega: float, t: float):
    """x_d, ẋ_d, ẍ_d of x_d(t) = centre + radius (cos ωt, sin ωt)."""
    c, s = math.cos(omega * t), math.sin(omega * t)
    return (centre + radius * np.array([c, s]), radius * omega * np.array([-s, c]),
            -radius * omega ** 2 * np.array([c, s]))


class AdaptiveJacobianTracking(_ModelFreeLaw):
    """Cheah's adaptive Jacobian tracking law (44)–(47) on a circle, θ_k = (L̂1, L̂2)."""

    inputs = {"y": Port("[q1, q2, dq1, dq2, x, y] of the arm", size=6)}
    outputs = {"u": Port("joint torques τ", size=2, unit="N.m"),
               "e": Port("Δx = x − x_d", size=2, unit="m"),
               "de": Port("Δẋ = ẋ − ẋ_d", size=2, unit="m/s"),
               "x_d": Port("desired end point", size=2, unit="m"),
               "s_x": Port("adaptive sliding vector ŝ_x (45)", size=2, unit="m/s"),
               "theta_k": Port("kinematic estimates θ̂_k = (L̂1, L̂2) (46)", size=2, unit="m"),
               "theta_d": Port("dynamic estimates θ̂_d (47)", size=5)}
    parameters = {"centre": [1.2, 0.2], "radius": 0.3, "omega": 0.5,
                  "theta_k0": [1.1, 0.9], "theta_d0": [1.5, 0.3, 0.45, 13.0, 4.5],
                  "alpha": 5.0, "Kp": 100.0, "Kv": 20.0, "K": 20.0,
                  "Lk": [0.5, 0.5], "Ld": [1.0, 1.0, 1.0, 10.0, 10.0],
                  "tol": 1e-3, "track_by": None}
    plain_run_evidence = True

    @classmethod
    def check_parameters(cls, params):
        p = super().check_parameters(params)
        th = np.array(_check_lengths(p, ("theta_k0",)))
        c = _bounded(p, "centre", 2, 1e6)
        r = float(_positive(p, "radius", allow_zero=True, hi=1e6)[0])
        d = float(np.hypot(*c))
        if d <= r or d < 1e-6:
            raise ValueError(f"centre = [{c[0]:g}, {c[1]:g}], radius = {r:g}: the circle goes round (or through) "
                             "the shoulder, through the arm's singular folded posture")
        # the nearest and farthest points of the circle from the shoulder
        for name, pt in (("the circle's nearest point", c * (1 - r / d)),
                         ("the circle's farthest point", c * (1 + r / d))):
            _check_reach(th[0], th[1], pt, name)
        _bounded(p, "omega", 1, 1e3)
        _bounded(p, "theta_d0", 5)
        for k, n in (("alpha", 1), ("Kp", 2), ("Kv", 2), ("K", 2), ("Lk", 2), ("Ld", 5), ("tol", 1)):
            _positive(p, k, n)
        if p["track_by"] is not None and not float(p["track_by"]) >= 0:
            raise ValueError(f"track_by = {p['track_by']!r}: a time in s ≥ 0")
        return p

    @classmethod
    def check_notes(cls, params, plant=None):
        th = _floats(params["theta_k0"], 2, "theta_k0")
        note = _singular_start_note(th[0], th[1], _start_q(plant))
        if note:
            raise ValueError(note)
        l1, l2 = _true_lengths(plant)
        return [f"Cheah Theorem 3 (adaptive Jacobian tracking (44)–(47)): needs Ĵ(q, θ̂_k) non-singular on the "
                f"way — θ̂_k(0) = ({th[0]:g}, {th[1]:g}) m, the plant's (l1, l2) = ({l1:g}, {l2:g}) m; no gain "
                "condition beyond positive definite Kp, Kv, K, L_k, L_d, α > 0"]

    def setup(self, context):
        p = self.params
        self.h = float(context.step)
        self.c, self.r, self.w = _floats(p["centre"], 2, "centre"), float(p["radius"]), float(p["omega"])
        self.thk = _floats(p["theta_k0"], 2, "theta_k0").copy()
        self.thd = _floats(p["theta_d0"], 5, "theta_d0").copy()
        self.alpha = float(p["alpha"])
        self.Kp, self.Kv, self.K = (np.diag(_floats(p[k], 2, k)) for k in ("Kp", "Kv", "K"))
        self.Lk, self.Ld = np.diag(_floats(p["Lk"], 2, "Lk")), np.diag(_floats(p["Ld"], 5, "Ld"))
        self.x_prev = None

    def step(self, t: float, inputs: dict[str, Any]) -> dict[str, Any]:
        y = np.asarray(inputs["y"], dtype=float).ravel()
        q, dq, x = y[:2], y[2:4], y[4:6]
        thk, thd = self.thk.copy(), self.thd.copy()
        Jh = jac(thk[0], thk[1], q)
        if self.x_prev is None:
            note = _singular_start_note(thk[0], thk[1], q)
            if note:
                raise ValueError(note)
            xdot = Jh @ dq                         # no earlier sample: the estimate Ĵq̇
        else:
            xdot = (x - self.x_prev) / self.h      # the measured end point, differentiated
        self.x_prev = x.copy()
        xd, xd_dot, xd_dd = circle(self.c, self.r, self.w, t)
        dx, ddx = x - xd, xdot - xd_dot
        xr_dot = xd_dot - self.alpha * dx                            # (32)
        xr_dd = xd_dd - self.alpha * ddx                             # (33)
        Ji = np.linalg.inv(Jh)
        qr_dot = Ji @ xr_dot                                         # (37)
        Yk = kin_regressor(q, dq)
        sx = Yk @ thk - xr_dot                                       # (45)
        s = dq - qr_dot                                              # (39)
        f = self.Kv @ ddx + self.Kp @ dx
        thk_dot = self.Lk @ (Yk.T @ f)                               # (46)
        # dĴ/dt = ∂Ĵ/∂q q̇ + Ĵ(q; θ̂̇_k)  (Ĵ is linear in θ̂_k)
        s1, c1 = math.sin(q[0]), math.cos(q[0])
        s12, c12 = math.sin(q[0] + q[1]), math.cos(q[0] + q[1])
        w12 = dq[0] + dq[1]
        Jh_dot = np.array([[-thk[0] * c1 * dq[0] - thk[1] * c12 * w12, -thk[1] * c12 * w12],
                           [-thk[0] * s1 * dq[0] - thk[1] * s12 * w12, -thk[1] * s12 * w12]]) \
            + jac(thk_dot[0], thk_dot[1], q)
        qr_dd = Ji @ (xr_dd - Jh_dot @ qr_dot)                       # (38)
        Yd = dyn_regressor(q, dq, qr_dot, qr_dd)                     # (42)
        tau = -Jh.T @ f - Jh.T @ (self.K @ sx) + Yd @ thd            # (44)
        self.thk = thk + self.h * thk_dot
        self.thd = thd - self.h * (self.Ld @ (Yd.T @ s))             # (47)
        return {"u": tau, "e": dx, "de": ddx, "x_d": xd, "s_x": sx, "theta_k": thk, "theta_d": thd}

    @classmethod
    def metrics(cls, run):
        out = _reach_metrics(run, "e", float(run.param("tol", 1e-3)), run.param("track_by"),
                             ("theta_k", "theta_d"), "‖x − x_d(t)‖ on the circle", "tracking")
        ctrl = run.info.controllers[0]
        de, e = run.column(ctrl, "de"), run.column(ctrl, "e")
        if de is not None and "tracking" in out:
            t = run.t
            stop = float(t[-1])
            period = 2 * math.pi / abs(float(run.param("omega", 0.5))) if float(run.param("omega", 0.5)) else stop
            last = t >= stop - period
            first = t <= t[0] + period
            m = out["tracking"]
            m["rms_error_first_period"] = float(np.sqrt((np.linalg.norm(e[first], axis=1) ** 2).mean()))
            m["rms_error_last_period"] = float(np.sqrt((np.linalg.norm(e[last], axis=1) ** 2).mean()))
            m["max_velocity_error_last_period"] = float(np.linalg.norm(de[last], axis=1).max())
        return out
