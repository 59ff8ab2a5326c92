"""Namvar & Aghili's cooperative force-motion law (plug-in na_cooperative) on the plant
dual_arm_surface: scenarios/namvar_aghili/surface_push.toml (RC-17).

Default suite (about 25 s of CPU): bad input at `cosim check`; the first second in-process —
constraint drift, the force loop solved within the step, the errors of Theorem 1 falling, the
two decentralized estimators agreeing bit for bit; 0.3 s identical in-process, over Zenoh and
over CAN with one process per arm; the e_F floor of (40) along the ideal motion (closed form). Slow (`-m slow`, a few minutes each): the whole 15 s run
against RC-17, and the variant with a 2 ms sensor delay.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

import cosim.run as run_mod
from cosim.cli import main

SCEN = Path(__file__).resolve().parents[1] / "scenarios" / "namvar_aghili"


def _check_fails(capsys, *overrides):
    args = ["check", str(SCEN / "surface_push.toml")]
    for o in overrides:
        args += ["--set", o]
    code = main(args)
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def test_check_accepts_the_example_and_reports_condition_41(capsys):
    assert main(["check", str(SCEN / "surface_push.toml")]) == 0
    out = capsys.readouterr().out
    assert "tip chi2 in [0.000, 0.479] m" in out
    assert "(41)" in out and "c = 2.5 does not" in out


@pytest.mark.parametrize("override,needles", [
    ("plant.objarms.parameters.chi3_start=1.4407",            # the printed chi(0) = (0, y0)
     ("objarms", "the surface does not meet the object tip", "0.08")),
    ("plant.objarms.parameters.q12_start=0.7",
     ("objarms", "grasp geometry inconsistent with the start posture: arm 1")),
    ("controller.arm1.parameters.v_amp=20.0",
     ("arm1", "unreachable references", "grasp point")),
    ("controller.arm2.parameters.gamma=-10",                 # the printed gain
     ("arm2", "gamma = -10", "must be > 0")),
])
def test_bad_input_is_one_message_at_check(capsys, override, needles):
    err = _check_fails(capsys, override)
    for n in needles:
        assert n in err, err


def _columns(table):
    return {c: table.column(c).to_numpy() for c in table.column_names}


@pytest.fixture(scope="module")
def first_second(tmp_path_factory):
    out = tmp_path_factory.mktemp("na") / "inproc"
    res = run_mod.run_scenario(SCEN / "surface_push.toml", out, overrides=["simulation.stop_time=1.0"])
    assert res.status == "complete", res.run.get("error")
    return _columns(pq.read_table(res.results)), res.run


def test_first_second_drift_and_force_loop(first_second):
    """Drift: round-off (minimal coordinates), bound 1e-8. The force loop: λ_now, the contact
    force the two torques of step k produce at the state of step k (solved in the plug-in from
    its model), against the λ the plant measures at step k+1 under those torques; the state
    moves in between, so they differ by about h·|∂λ/∂t| at fixed torque: measured 0.15 N while
    the tip first speeds up (to 0.35 s; λ moves by up to 0.6 N a step there), then below
    0.025 N; bounds 0.2 N, and 0.04 N after 0.4 s. Without the solve the loop diverges in a few steps (the rigid contact makes it
    algebraic with gain m β ≫ 2)."""
    c, _ = first_second
    assert np.abs(c["objarms.drift"]).max() < 1e-8
    miss = np.abs(c["objarms.lam"][2:] - c["arm1.lam_now"][1:-1])
    assert miss.max() < 0.2
    assert miss[c["time"][2:] >= 0.4].max() < 0.04
    assert np.array_equal(c["arm1.lam_now"], c["arm2.lam_now"])


def test_first_second_errors_fall(first_second):
    """Within 1 s (seed's Figs. 3–5 show the same early decay): ‖s‖ from 2.8 to below 2 % of
    it, ‖e_F‖ from 4.2 N to below 0.02 N, |λ − λ_d| below 0.5 N once the first step has solved
    the force loop, and the tip moving along the surface with P χ̇_d (‖P χ̃̇‖ < 0.05 m/s at 1 s)."""
    c, _ = first_second
    t = c["time"]
    s = c["arm1.s_norm"]
    assert s[0] > 2.0 and s[-1] < 0.02 * s[0]
    assert c["arm1.eF"][0] > 4.0 and c["arm1.eF"][-1] < 0.02
    assert np.abs(c["arm1.lam_err"][t >= 0.01]).max() < 0.5
    assert c["arm1.Pchi_err"][-1] < 0.05
    assert c["objarms.chi2"][-1] > 0.5                     # the tip went 0.6 m along the parabola


def test_decentralized_estimators_agree(first_second):
    """Each controller runs θ̂ (40), ϑ̂ (44) and the filters on the same measurements: equal bit
    for bit, so neither needs the other's state."""
    c, _ = first_second
    for k in ("theta_hat[0]", "theta_hat[1]", "vartheta_hat", "s_norm", "eF"):
        assert np.array_equal(c[f"arm1.{k}"], c[f"arm2.{k}"]), k


def test_over_zenoh_and_can_identical_to_inproc(tmp_path):
    """One process per arm (`process = true`) over Zenoh and over CAN: the same bytes."""
    tables = {}
    for carrier in ("inproc", "zenoh", "can"):
        res = run_mod.run_scenario(SCEN / "surface_push.toml", tmp_path / carrier,
                                   overrides=["simulation.stop_time=0.3"], carrier=carrier)
        assert res.status == "complete", res.run.get("error")
        tables[carrier] = pq.read_table(res.results)
        if carrier != "inproc":
            stats = res.run["host_stats"]
            assert set(stats) == {"arm1", "arm2"}
            assert all(s["carrier"] == carrier and s["exit"] == 0 for s in stats.values())
    assert tables["inproc"].num_rows == 301
    assert tables["zenoh"].equals(tables["inproc"])
    assert tables["can"].equals(tables["inproc"])


def _eF_term_alone(c, theta0, horizon=5.0, record_from=1.0, max_step=1e-3):
    """θ̂ under the e_F term of (40) alone, θ̂̇ = −c κ̂ λ Ēᵀ𝒫 ē_F as the plug-in computes it
    (its gradient term subtracted: s = 0, the state Theorem 1 reaches), along the motion the
    references ask for: tip on the true surface with χ̇ = P χ̇_d, λ = λ_d, F = J λ (15)–(17).
    Returns t, χ2, χ̇2, λ, θ̂ (2, n) and ‖e_F‖ on a 1 ms grid over [record_from, horizon] s.
    LSODA (stiff: the e_F term has the rate ~10³ 1/s); max_step = 0.01 serves long horizons."""
    from types import SimpleNamespace

    from scipy.integrate import solve_ivp

    from cosim.controllers.cooperative import SURFACE, NACooperative

    law = NACooperative({"arm": 1, "c": c, "theta0": list(theta0)})
    law.setup(SimpleNamespace(step=1e-3))
    a, x0 = float(SURFACE["a"]), float(SURFACE["x0"])

    def motion(t, chi2):
        n = np.array([2 * a * (chi2 - x0), 1.0])
        J = n / np.linalg.norm(n)
        v = law.ref.chi_rate(t)
        return v - J * (J @ v), J * law.ref.lam(t)             # P χ̇_d, F = J λ_d

    def adaptation(t, z):
        dchi, F = motion(t, z[0])
        lam, P = law.measurements(t, np.array([z[0], 0.0, 0.0]), np.array([*dchi, 0.0]), F)[:2]
        m = {"chi2": z[0], "lam": lam, "F": tuple(F), "P0": tuple(P[0]), "dchi": tuple(dchi),
             "sx": (0.0, 0.0, 0.0), "s_lam": 0.0}
        Jh, _, eF, s, _, dtheta, _ = law._adaptation(z[1:], 0.0, m)
        grad = Jh[1] * lam * s[0]                                # κ̂ λ Ēᵀs, Ē = [(2χ2, −2); 0]
        return dchi, eF, (dtheta[0] - grad * 2 * z[0], dtheta[1] + 2 * grad)

    def rhs(t, z):
        dchi, _, dtheta = adaptation(t, z)
        return [dchi[0], *dtheta]

    sol = solve_ivp(rhs, (0.0, horizon),
                    [0.0, *theta0], method="LSODA", rtol=1e-10, atol=1e-12, max_step=max_step, dense_output=True)
    assert sol.success, sol.message
    t = np.arange(int(round(record_from * 1000)), int(round(horizon * 1000)) + 1) * 1e-3
    z = sol.sol(t)
    rows = [adaptation(tk, z[:, k]) for k, tk in enumerate(t)]
    dchi2 = np.array([r[0][0] for r in rows])
    eF = np.array([math.hypot(*r[1]) for r in rows])
    lam = np.array([law.ref.lam(tk) for tk in t])
    return t, z[0], dchi2, lam, z[1:], eF


def test_eF_floor_is_the_lag_of_the_adaptation_law():
    """Why ‖e_F‖ plateaus at ~1e-2 (RC-17 asks 1e-3; docs/cooperative.md, Review): on the
    parabola the true slope 2a(χ2 − x0) is affine in χ2, so with θ̃1 = â − a ≠ 0 the estimated
    slope goes wrong at the rate 2 χ̇2 θ̃1 while the tip moves, and the e_F term of (40) pulls it
    back at the rate k = c λ² κ⁴ ‖Ē‖². Its quasi-steady lag is
    ‖e_F‖ ≈ 2 |χ̇2| |θ̃1| / (c |λ| κ² ‖Ē‖²): nonzero until θ̃ → 0, whatever the plant does.
    Measured with the plug-in's own (40) along the ideal motion: max ‖e_F‖ over [3, 5] s
    1.72e-2 at c = 2.5 (the formula 1.72e-2), one tenth of it at c = 25, and round-off with
    θ̂(0) = θ. The formula is the first term in 1/(k T) (k ≈ 10³ 1/s at c = 2.5, motion period
    T = 2 s), so it misses by ∝ 1/c: measured 0.27 % of the peak at c = 2.5, 0.027 % at c = 25;
    bound 0.025/c (1 %, 0.1 %). Dropping κ̂ from (40) misses by 16 %, flipping the sign of its e_F term
    makes e_F grow."""
    from cosim.controllers.cooperative import SURFACE

    a, x0 = float(SURFACE["a"]), float(SURFACE["x0"])
    peaks = {}
    for c in (2.5, 25.0):
        t, chi2, dchi2, lam, theta, eF = _eF_term_alone(c, (0.2, 0.004))
        w = t >= 3.0
        kappa2 = 1.0 / (1.0 + (2 * a * (chi2 - x0)) ** 2)
        lag = 2 * np.abs(dchi2 * (theta[0] - a)) / (c * np.abs(lam) * kappa2 * (4 * chi2 ** 2 + 4))
        peaks[c] = eF[w].max()
        miss = np.abs(eF - lag)[w].max() / lag[w].max()
        assert miss < 2.5e-2 / c, (c, miss)                          # measured 2.7e-3, 2.7e-4
        assert np.abs(theta[0] - a).min() > 1.5                      # θ̃ stays: â ≤ 0.5 against a = 2
    assert 1e-2 < peaks[2.5] < 2e-2                                 # 10–20× the RC-17 bound 1e-3
    assert abs(peaks[25.0] / peaks[2.5] - 0.1) < 0.002
    *_, eF_true = _eF_term_alone(2.5, (a, a * x0), horizon=2.0)
    assert eF_true.max() < 1e-9


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    res = run_mod.run_scenario(SCEN / "surface_push.toml", tmp_path_factory.mktemp("na15") / "full")
    assert res.status == "complete", res.run.get("error")
    return _columns(pq.read_table(res.results)), res.run["metrics"]


def _window_max(c, key, a, b):
    t = c["time"]
    return float(np.abs(c[key][(t >= a) & (t < b)]).max())


@pytest.mark.slow
def test_rc17_measured_envelope(full_run):
    """What the 15 s run at h = 1 ms shows (docs/cooperative.md, Results): drift round-off; the
    orientation error shrinks (max over [10, 15] s is 0.006 rad, a quarter of that over
    [1, 5] s); the force and motion errors stay bounded (max |λ − λ_d| 0.58 N, ‖P χ̃̇‖ 1.4 m/s,
    ‖e_F‖ 0.58 N in the window; bounds 1.5× those); θ̂ ends far from θ, as Fig. 5-d has it."""
    c, m = full_run
    assert np.abs(c["objarms.drift"]).max() < 1e-8
    assert _window_max(c, "arm1.eta_err", 10, 15.1) < 0.25 * _window_max(c, "arm1.eta_err", 1, 5)
    assert _window_max(c, "arm1.lam_err", 10, 15.1) < 0.9
    assert _window_max(c, "arm1.Pchi_err", 10, 15.1) < 2.1
    assert _window_max(c, "arm1.eF", 10, 15.1) < 0.9
    sec = m["controllers"]["arm1"]["rc17"]
    true, est = np.array(sec["theta"]["true"]), np.array(sec["theta"]["final_estimate"])
    assert np.abs(est - true).max() > 0.1


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="RC-17 is not reproduced at h = 1 ms: the errors burst each "
                                      "time the tip crosses the apex region, and e_F has the floor "
                                      "~1e-2 of (40) at c = 2.5 even unsampled (docs/cooperative.md)")
def test_rc17_claims(full_run):
    """RC-17 after 10 s ([A] thresholds): |η̃| < 0.1°, ‖P χ̃̇‖ < 1e-3 m/s, |λ − λ_d| < 0.1 N,
    ‖e_F‖, ‖e_χ‖ < 1e-3, and u → 0. Strict xfail: passing would mean the claim is reproduced."""
    _, m = full_run
    sec = m["controllers"]["arm1"]["rc17"]
    assert m["verdict"] == "converged" and m["verdict_pass"] is True
    assert sec["u_norm"]["max_in_window"] < 1e-2 * sec["u_norm"]["max_first_second"]


@pytest.mark.slow
def test_sensor_delay_variant_degrades_force_tracking(full_run, tmp_path):
    """With every sensor 2 ms late (the held torques travel with them) the force-loop solve
    works on old forces: the run stays bounded but the contact-force error in the window
    grows (measured rms 0.24 N against 0.09 N without delay)."""
    c, _ = full_run
    res = run_mod.run_scenario(SCEN / "surface_push_delayed.toml", tmp_path / "delayed")
    assert res.status == "complete", res.run.get("error")
    d = _columns(pq.read_table(res.results))
    w = c["time"] >= 10

    def rms(x):
        return float(np.sqrt(np.mean(x[w] ** 2)))

    assert rms(d["arm1.lam_err"]) > 1.5 * rms(c["arm1.lam_err"])
    assert _window_max(d, "arm1.lam_err", 10, 15.1) < 3.0
