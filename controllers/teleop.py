"""Bilateral teleoperation of two arm2 arms across a delayed network (docs/teleoperation.md).

Two plug-ins, one per arm: ``teleop_master`` (on the master arm, which the operator moves)
and ``teleop_slave`` (on the slave arm, optionally pressing on a wall). Their messages cross
[[connection]]s ``master.w_out → slave.w_in`` and ``slave.w_out → master.w_in`` with any link
model. Three couplings (``coupling``, the same value on both sides):

``"wave"`` — position-force exchange through wave variables, per joint, impedance b > 0.
At each end, with the port velocity ŷ and the coupling torque χ on the own arm (the
project's scattering convention, docs/theory.md §4.1):

    s_out = (b ŷ − χ)/√(2b),    s_in = (b ŷ + χ)/√(2b),    ½(s_out² − s_in²) = −ŷᵀχ

(the textbook u = (b q̇ + τ)/√(2b), v = (b q̇ − τ)/√(2b) with τ = −χ the force the master
puts into the channel). Master end: ŷ = q̇_m, so χ_m = √(2b) s_in − b q̇_m and
s_out = √(2b) q̇_m − s_in. Slave end: ŷ = ẋ_d is a velocity command, integrated to x_d,
and a local PD  χ_s = K (x_d − q_s) + B (ẋ_d − q̇_s)  drives the slave; solving
b ẋ_d + χ_s = √(2b) s_in gives ẋ_d = (√(2b) s_in − K e + B q̇_s)/(b + B), e = x_d − q_s.

``"matched"`` — as "wave", but the slave end is terminated by the wave impedance: a shunt
damper b at the port (port force χ = χ_s + b ẋ_d), so ẋ_d = (√(2b) s_in − K e + B q̇_s)/(2b + B)
and s_out = −χ_s/√(2b): in free motion (χ_s → 0) nothing is reflected back to the master,
and a wave that the master reflects dies at the slave instead of echoing every round trip.

``"naive"`` — each side sends [q, q̇] and applies a PD to the other's delayed values:
τ_c = kp (q_other(t − T) − q) + kd (q̇_other(t − T) − q̇). Stable for small delays, unstable
beyond the critical delay of docs/teleoperation.md (linearized about the posture).

Both sides hold nothing before the first message arrives (no coupling torque; zero wave).
The slave adds gravity compensation G(q_s) (``gravity = true``); the master only when its
``gravity = true`` (else the operator plug-in may do it). Arm parameters are this plug-in's
own (the arm2 plant's defaults): no FMU is read, so both run unchanged as processes.

The wall (``wall_x``, inside the slave controller so the contact force acts without a network
hop): a one-sided spring-damper in task space, contact while the slave's end point has
x ≥ x_wall: F_x = −max(0, k_w (x − x_wall) + b_w ẋ), ẋ = (J q̇_s)_x, applied as Jᵀ F.

Evidence (``teleop_master`` sets ``plain_run_evidence``; it finds the slave by the parameters
``slave_plant`` and ``slave_controller``): the ledger

    L = V_m + V_s + E_ch + U − W_op − W_g       (non-increasing for "wave"/"matched")

V the arms' storage (arm2's ``V``), E_ch = Σ of both ends' ``Ech`` = h Σ ½(s_out² − s_in²)
= the wave energy in flight, U the slave's stored spring energy (PD spring and wall; for
"naive" ½ kp ‖q_m − q_s‖²), W_op = Σ τ_op,kᵀ(q_m,k+1 − q_m,k) the operator's work and W_g the
gravity compensation's (exact for torques held over a step). The dissipated energy D
(slave's B, shunt and wall dampers) closes the balance L + D = L(0) up to sampling error.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from cosim.controller import Controller, Port
from cosim.evidence import Ledger

from .delayed_tracking import ARM2_DEFAULTS, arm2_matrices
from .operator import arm2_tip

COUPLINGS = ("wave", "matched", "naive")


def num(p: dict, k: str, lo: float | None = None, strict: bool = False) -> float:
    """p[k] as a finite float (≥ lo, or > lo when strict), else a ValueError naming it."""
    v = p[k]
    try:
        if isinstance(v, bool):
            raise TypeError
        x = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{k} = {v!r} must be a number") from None
    if not math.isfinite(x):
        raise ValueError(f"{k} = {v!r} must be finite")
    if lo is not None and (x <= lo if strict else x < lo):
        raise ValueError(f"{k} = {x:g} must be {'>' if strict else '>='} {lo:g}")
    return x


def vec2(p: dict, k: str) -> np.ndarray:
    """p[k] as a finite vector of 2 numbers, else a ValueError naming it."""
    v = p[k]
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{k} = {v!r} must be a list of 2 numbers") from None
    if a.shape != (2,) or not np.isfinite(a).all():
        raise ValueError(f"{k} = {v!r} must be a list of 2 finite numbers")
    return a


def check_arm(p: dict) -> None:
    for k in ("m1", "m2", "l1", "l2"):
        num(p, k, 0.0, strict=True)
    for k in ("lc1", "lc2", "I1", "I2", "g", "d1", "d2"):
        num(p, k, 0.0)


def _check_common(p: dict) -> None:
    if p["coupling"] not in COUPLINGS:
        raise ValueError(f"coupling = {p['coupling']!r}: use one of {', '.join(COUPLINGS)}")
    if p["coupling"] != "naive":
        try:
            num(p, "b", 0.0, strict=True)
        except ValueError as exc:
            raise ValueError(f"{exc} (the wave impedance must be > 0)") from None
    for k in ("kp", "kd"):
        num(p, k, 0.0)
    num(p, "tau_max", 0.0, strict=True)
    if not isinstance(p["gravity"], bool):
        raise ValueError(f"gravity = {p['gravity']!r} must be true or false")
    check_arm(p)


def _wave_ports(coupling: str) -> int:
    return 2 if coupling != "naive" else 4


class _Side(Controller):
    parameters = {"coupling": "wave", "b": 2.0, "kp": 20.0, "kd": 2.0, "gravity": True,
                  "tau_max": 500.0, **ARM2_DEFAULTS}

    @classmethod
    def declare_ports(cls, params):
        ins, outs = dict(cls.inputs), dict(cls.outputs)
        n = _wave_ports(params.get("coupling", "wave"))
        ins["w_in"] = Port("from the other side: wave s (2) or delayed [q, q̇] (4, naive)", size=n)
        outs["w_out"] = Port("to the other side: wave s (2) or [q, q̇] (4, naive)", size=n)
        return ins, outs

    def _setup_common(self):
        p = self.params
        self.cpl = p["coupling"]
        self.b = float(p["b"])
        self.sq = math.sqrt(2.0 * self.b) if self.cpl != "naive" else 0.0
        self.kp, self.kd = float(p["kp"]), float(p["kd"])
        self.h = float(self.context.step) if self.context is not None else 1e-3
        self.Ech = 0.0

    def _naive(self, w, q, dq):
        """The naive exchange: a PD on the other side's delayed [q, q̇]; sends its own."""
        if w is None:
            chi = np.zeros(2)
        else:
            w = np.asarray(w, float).ravel()
            chi = self.kp * (w[:2] - q) + self.kd * (w[2:] - dq)
        return chi, np.concatenate([q, dq])

    def _clip(self, tau):
        m = float(self.params["tau_max"])
        return np.clip(tau, -m, m)


class TeleopMaster(_Side):
    """Master side: wave end (χ = √(2b) s_in − b q̇) or naive PD on the slave's delayed state."""

    inputs = {"q": Port("master joint angles", size=2, unit="rad"),
              "dq": Port("master joint velocities", size=2, unit="rad/s"),
              "tau_h": Port("operator torque (operator.tau)", size=2, unit="N.m")}
    outputs = {"tau": Port("joint torques on the master", size=2, unit="N.m"),
               "tau_op": Port("operator torque applied this step", size=2, unit="N.m"),
               "tau_g": Port("gravity compensation applied", size=2, unit="N.m"),
               "chi": Port("coupling torque on the master", size=2, unit="N.m"),
               "Ech": Port("energy into the channel through this end", unit="J")}
    parameters = {**_Side.parameters, "gravity": False,
                  # evidence: the peers, the verdict window and tolerances
                  "slave_plant": "slave", "slave_controller": "slave_ctl", "operator": "operator",
                  "verdict_after": None, "vmax": 20.0, "growth_tol": 0.2, "balance_tol": 0.05,
                  "wall_after": None}
    plain_run_evidence = True

    @classmethod
    def check_parameters(cls, params):
        p = super().check_parameters(params)
        _check_common(p)
        for k in ("vmax", "growth_tol", "balance_tol"):
            num(p, k, 0.0)
        for k in ("verdict_after", "wall_after"):
            if p[k] is not None:
                num(p, k, 0.0)
        for k in ("slave_plant", "slave_controller", "operator"):
            if not isinstance(p[k], str):
                raise ValueError(f"{k} = {p[k]!r} must be a component name")
        return p

    def setup(self, context):
        self._setup_common()

    def step(self, t, inputs):
        q = np.asarray(inputs["q"], float).ravel()
        dq = np.asarray(inputs["dq"], float).ravel()
        th = inputs.get("tau_h")
        tau_h = np.zeros(2) if th is None else np.asarray(th, float).ravel()
        w = inputs.get("w_in")
        if self.cpl == "naive":
            chi, w_out = self._naive(w, q, dq)
        else:
            s = np.zeros(2) if w is None else np.asarray(w, float).ravel()
            chi = self.sq * s - self.b * dq
            w_out = self.sq * dq - s
            ech = self.Ech
            self.Ech += self.h * 0.5 * float(w_out @ w_out - s @ s)
        G = arm2_matrices(self.params, q, dq)[2] if self.params["gravity"] else np.zeros(2)
        tau = self._clip(chi + tau_h + G)
        return {"tau": tau, "tau_op": tau_h, "tau_g": G, "chi": chi, "w_out": w_out,
                "Ech": ech if self.cpl != "naive" else 0.0}

    # -- evidence ------------------------------------------------------------------------
    @classmethod
    def _series(cls, run):
        me_plant, me = run.info.plants[0], run.info.controllers[0]
        sp, sc = str(run.param("slave_plant", "slave")), str(run.param("slave_controller", "slave_ctl"))
        col = run.column
        need = {"Vm": (me_plant, "V"), "Vs": (sp, "V"), "qm1": (me_plant, "q1"), "qm2": (me_plant, "q2"),
                "qs1": (sp, "q1"), "qs2": (sp, "q2"), "dqm1": (me_plant, "dq1"), "dqm2": (me_plant, "dq2"),
                "dqs1": (sp, "dq1"), "dqs2": (sp, "dq2"),
                "top": (me, "tau_op"), "tgm": (me, "tau_g"), "tgs": (sc, "tau_g"),
                "Em": (me, "Ech"), "Es": (sc, "Ech"), "U": (sc, "U"), "D": (sc, "D"),
                "Fc": (sc, "F_c"), "xs": (sp, "x"), "xm": (me_plant, "x"), "ys": (sp, "y"), "ym": (me_plant, "y")}
        out = {}
        for k, (c, v) in need.items():
            a = col(c, v)
            if a is None:
                return None, f"no column {c}.{v}"
            out[k] = a[:, 0] if a.shape[1] == 1 else a
        out["qm"] = np.stack([out["qm1"], out["qm2"]], axis=1)
        out["qs"] = np.stack([out["qs1"], out["qs2"]], axis=1)
        out["dqm"] = np.stack([out["dqm1"], out["dqm2"]], axis=1)
        out["dqs"] = np.stack([out["dqs1"], out["dqs2"]], axis=1)
        return out, None

    @staticmethod
    def _work(tau, q):
        """W_k = Σ_{l<k} τ_lᵀ (q_{l+1} − q_l): exact work of a torque held over each step."""
        p = np.einsum("ij,ij->i", tau[:-1], np.diff(q, axis=0))
        return np.concatenate([[0.0], np.cumsum(p)])

    @classmethod
    def energy(cls, run):
        s, _ = cls._series(run)
        if s is None:
            return None
        W_op = cls._work(s["top"], s["qm"])
        W_g = cls._work(s["tgm"], s["qm"]) + cls._work(s["tgs"], s["qs"])
        terms = {"V_master": s["Vm"], "V_slave": s["Vs"]}
        if run.param("coupling", "wave") == "naive":
            kp = float(run.param("kp", 20.0))
            terms["coupling_springs"] = 0.5 * kp * np.sum((s["qm"] - s["qs"]) ** 2, axis=1) + s["U"]
            fn = "V_m + V_s + ½kp‖q_m − q_s‖² + U_wall − W_op − W_g (undelayed storage of the naive PD)"
        else:
            terms["channel"] = s["Em"] + s["Es"]
            terms["slave_springs"] = s["U"]
            fn = "V_m + V_s + E_ch (waves in flight) + U (PD spring, wall) − W_op − W_g"
        terms["minus_operator_work"] = -W_op
        terms["minus_gravity_comp_work"] = -W_g
        return Ledger(fn, terms)

    @classmethod
    def metrics(cls, run):
        s, why = cls._series(run)
        if s is None:
            return {"teleop": {"verdict": "undetermined", "reason": why}, "verdict": "undetermined",
                    "verdict_pass": False}
        t = run.t
        led = cls.energy(run)
        L = led.total
        # the plants' own joint damping (the arm parameters d1, d2 of this plug-in, repeated
        # from the plants): ∫ d‖q̇‖² by the trapezoid rule, for both arms
        dd = np.array([float(run.param("d1", 0.0)), float(run.param("d2", 0.0))])
        pw = (s["dqm"] ** 2 + s["dqs"] ** 2) @ dd
        D = s["D"] + np.concatenate([[0.0], np.cumsum(0.5 * (pw[1:] + pw[:-1]) * np.diff(t))])
        stop = float(run.info.stop_time) if run.info.stop_time is not None else float(t[-1])
        after = run.param("verdict_after", None)
        after = 0.5 * stop if after is None else float(after)
        sec: dict[str, Any] = {"coupling": run.param("coupling", "wave"), "window": [after, stop]}
        # tracking: joint and task space
        ej = s["qm"] - s["qs"]
        ex = np.stack([s["xm"] - s["xs"], s["ym"] - s["ys"]], axis=1)
        fin = np.isfinite(ej).all(axis=1)
        sec["tracking"] = {"max_joint_error": float(np.abs(ej[fin]).max()) if fin.any() else None,
                           "rms_joint_error": float(np.sqrt(np.mean(np.sum(ej[fin] ** 2, axis=1)))) if fin.any() else None,
                           "final_tip_error": float(np.linalg.norm(ex[-1])) if np.isfinite(ex[-1]).all() else None}
        # the energy balance
        scale = max(float(np.nanmax(np.abs(s["Vm"] - s["Vm"][0]) + np.abs(s["Vs"] - s["Vs"][0]))),
                    float(np.nanmax(np.abs(led.terms["minus_operator_work"]))), 1e-9)
        growth = L - L[0]
        bal = L + D - L[0]
        sec["energy"] = {"balance": "L(t) + D(t) = L(0): stored + in flight − supplied + dissipated",
                         "scale_J": scale, "max_growth_J": float(np.nanmax(growth)),
                         "max_growth_rel": float(np.nanmax(growth)) / scale,
                         "max_balance_residual_rel": float(np.nanmax(np.abs(bal))) / scale,
                         "channel_min_J": float(np.nanmin(led.terms["channel"])) if "channel" in led.terms else None,
                         "dissipated_J": float(D[-1]) if np.isfinite(D[-1]) else None}
        tol = float(run.param("balance_tol", 0.05))
        sec["energy"]["passive"] = bool(np.nanmax(growth) <= tol * scale)
        # force tracking at the wall: operator force (task space) vs contact force
        wa = run.param("wall_after", None)
        if wa is not None:
            Fc = s["Fc"]
            win = t >= float(wa) - 1e-12
            fh = _operator_force(run)
            if fh is not None and win.any():
                err = np.linalg.norm(fh[win] + Fc[win], axis=1)
                sec["wall"] = {"window_from": float(wa), "mean_contact_Fx": float(np.mean(Fc[win, 0])),
                               "mean_operator_Fx": float(np.mean(fh[win, 0])),
                               "mean_force_error": float(np.mean(err)),
                               "rel_force_error": float(np.mean(err) / max(np.mean(np.linalg.norm(Fc[win], axis=1)), 1e-9))}
        # verdict
        win = t >= after - 1e-12
        if run.status != "complete" or float(t[-1]) < stop - 0.5 * run.dt or win.sum() < 4:
            sec.update(verdict="undetermined",
                       reason=f"the run {run.status}; recorded to t = {float(t[-1]):g} s, window [{after:g}, {stop:g}] s")
        else:
            v = np.concatenate([s["dqm"], s["dqs"]], axis=1)
            vmax = float(np.max(np.abs(v[win])))
            e = np.abs(ej[win]).max(axis=1)
            half = e.size // 2
            a1, a2 = float(e[:half].max()), float(e[half:].max())
            rate = float(np.log(max(a2, 1e-300) / max(a1, 1e-300)) / (0.5 * (stop - after))) if a1 > 0 and a2 > 0 else 0.0
            sec.update(max_velocity=vmax, error_peak_first_half=a1, error_peak_second_half=a2,
                       growth_rate=rate)
            unstable = vmax > float(run.param("vmax", 20.0)) or (a2 > 1e-6 and a2 > (1.0 + float(run.param("growth_tol", 0.2))) * a1)
            sec["verdict"] = "unstable" if unstable else "stable"
        return {"teleop": sec, "verdict": sec["verdict"], "verdict_pass": sec["verdict"] == "stable"}


def _operator_force(run):
    """The operator's task-space force: column F of the controller named by `operator`."""
    return run.column(str(run.param("operator", "operator")), "F")


class TeleopSlave(_Side):
    """Slave side: wave end with a local PD on the integrated velocity command, or naive PD;
    gravity compensation and the wall."""

    inputs = {"q": Port("slave joint angles", size=2, unit="rad"),
              "dq": Port("slave joint velocities", size=2, unit="rad/s")}
    outputs = {"tau": Port("joint torques on the slave", size=2, unit="N.m"),
               "tau_g": Port("gravity compensation applied", size=2, unit="N.m"),
               "chi": Port("coupling torque on the slave", size=2, unit="N.m"),
               "Ech": Port("energy into the channel through this end", unit="J"),
               "U": Port("stored: PD spring ½K‖x_d − q‖² + wall ½k_w pen²", unit="J"),
               "D": Port("energy dissipated so far (B, shunt and wall dampers)", unit="J"),
               "F_c": Port("contact force of the wall on the end point", size=2, unit="N"),
               "pen": Port("penetration x − x_wall (≥ 0 in contact)", unit="m"),
               "xd": Port("integrated velocity command x_d (wave)", size=2, unit="rad")}
    parameters = {**_Side.parameters, "K": 50.0, "B": 5.0,
                  "wall_x": None, "k_wall": 5000.0, "b_wall": 50.0, "q0": [0.0, math.pi / 2]}

    @classmethod
    def check_parameters(cls, params):
        p = super().check_parameters(params)
        _check_common(p)
        for k in ("K", "B", "k_wall", "b_wall"):
            num(p, k, 0.0)
        q0 = vec2(p, "q0")
        if p["wall_x"] is not None:
            x0 = float(arm2_tip(p, q0)[0][0])
            if x0 >= num(p, "wall_x"):
                raise ValueError(f"wall_x = {p['wall_x']}: the slave's start posture q0 = {q0.tolist()} has its end "
                                 f"point at x = {x0:.4g} m, inside the wall (x >= wall_x); move the wall beyond "
                                 "x0 or start the slave outside it")
        return p

    def setup(self, context):
        self._setup_common()
        self.xd = None
        self.D = 0.0
        p = self.params
        self.K, self.B = float(p["K"]), float(p["B"])
        self.wall = None if p["wall_x"] is None else float(p["wall_x"])

    def step(self, t, inputs):
        p = self.params
        q = np.asarray(inputs["q"], float).ravel()
        dq = np.asarray(inputs["dq"], float).ravel()
        w = inputs.get("w_in")
        d_now = self.D
        ech = self.Ech
        U = 0.0
        if self.xd is None:
            self.xd = q.copy()
        if self.cpl == "naive":
            chi, w_out = self._naive(w, q, dq)
        else:
            s = np.zeros(2) if w is None else np.asarray(w, float).ravel()
            e = self.xd - q
            U += 0.5 * self.K * float(e @ e)
            shunt = self.b if self.cpl == "matched" else 0.0
            yhat = (self.sq * s - self.K * e + self.B * dq) / (self.b + shunt + self.B)
            chi = self.K * e + self.B * (yhat - dq)              # on the arm
            port = chi + shunt * yhat                             # into the port's termination
            w_out = (self.b * yhat - port) / self.sq
            self.Ech += self.h * 0.5 * float(w_out @ w_out - s @ s)
            self.D += self.h * (self.B * float((yhat - dq) @ (yhat - dq)) + shunt * float(yhat @ yhat))
            self.xd = self.xd + self.h * yhat
        # the wall
        Fc, pen = np.zeros(2), 0.0
        if self.wall is not None:
            x, J = arm2_tip(p, q)
            pen = float(x[0] - self.wall)
            if pen > 0.0:
                vx = float((J @ dq)[0])
                kw, bw = float(p["k_wall"]), float(p["b_wall"])
                Fc[0] = -max(0.0, kw * pen + bw * vx)
                U += 0.5 * kw * pen ** 2
                self.D += self.h * (-Fc[0] * vx - kw * pen * vx)
            tau_w = J.T @ Fc
        else:
            tau_w = np.zeros(2)
        G = arm2_matrices(p, q, dq)[2] if p["gravity"] else np.zeros(2)
        tau = self._clip(chi + tau_w + G)
        return {"tau": tau, "tau_g": G, "chi": chi, "w_out": w_out, "Ech": ech, "U": U, "D": d_now,
                "F_c": Fc, "pen": pen, "xd": self.xd.copy()}


def naive_critical_delay(q0=(0.0, math.pi / 2), kp: float = 20.0, kd: float = 2.0, d: float = 0.0,
                         arm: dict | None = None) -> dict:
    """The smallest constant one-way delay T at which the naive coupling, linearized about
    the posture q0, has a root on the imaginary axis (docs/teleoperation.md, "Critical delay").

    With exact gravity compensation, equal gains kp·I, kd·I and joint damping d·I on both arms,
    the linearization M0 q̈ + d q̇ = kp (q_other(t − T) − q) + kd (q̇_other(t − T) − q̇) decouples
    along the eigenvectors of M0 = M(q0) (mode masses μ). The sum and difference of the two arms'
    mode coordinates give  μs² + (kd + d)s + kp = ±(kp + kd s) e^{−sT}. On s = jω the moduli agree
    iff μ²ω² = 2kpμ − 2kd d − d², and the phase condition then fixes T (both signs, the first
    positive T). Returns the per-mode results and the minimum."""
    p = {**ARM2_DEFAULTS, **(arm or {})}
    M = arm2_matrices(p, np.asarray(q0, float), np.zeros(2))[0]
    modes = []
    for mu in np.linalg.eigvalsh(M):
        w2 = (2.0 * kp * mu - 2.0 * kd * d - d * d) / mu ** 2
        if w2 <= 0:
            modes.append({"mu": float(mu), "omega": None, "T": math.inf})
            continue
        w = math.sqrt(w2)
        lhs = complex(kp - mu * w2, (kd + d) * w)
        rhs = complex(kp, kd * w)
        dphi = np.angle(lhs) - np.angle(rhs)             # arg(lhs / rhs)
        # "−" sign: lhs/rhs = −e^{−jωT} → −ωT ≡ dphi − π;  "+" sign: −ωT ≡ dphi
        Ts = [((math.pi - dphi) % (2 * math.pi)) / w, ((-dphi) % (2 * math.pi)) / w]
        T = min(x for x in Ts if x > 0)
        s = 1j * w
        res = min(abs(mu * s * s + (kd + d) * s + kp - sg * (kp + kd * s) * np.exp(-s * T)) for sg in (1, -1))
        modes.append({"mu": float(mu), "omega": w, "T": T, "residual": float(res)})
    return {"T_c": min(m["T"] for m in modes), "modes": modes}
