"""The muscle_arm FMU (Tahara & Luo, §2.1 and the Hill model (56)–(58)): a planar two-link arm driven by six muscles.

Checks, each with a tolerance derived in its docstring: FMI validation and simulation of both
FMI versions and both interfaces; Co-Simulation (RK4) against fmpy's ME with CVode; the ME
derivatives and every output against an independent Python mirror (moment arms by complex-step
differentiation of the muscle lengths); the power identity dq^T tau = ldot^T F and
ldot = -dl/dt (W and W^T consistent); dissipation with zero input; tension only; the Hill
model's isometric force; bad parameters including a rank-deficient W.
"""

from __future__ import annotations

import cmath
import math

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.validation import validate_fmu

from cosim import build
from cosim.cli import main
from fmu_driver import Plant, assert_rejected, defaults
from scenario_tools import results, write

VERSIONS = (2, 3)
U = [f"u[{i}]" for i in range(1, 7)]
LEN = [f"l[{i}]" for i in range(1, 7)]
LDOT = [f"ldot[{i}]" for i in range(1, 7)]
FORCE = [f"F[{i}]" for i in range(1, 7)]
CONFIGS = [(model, geometry) for model in (0, 1) for geometry in (0, 1)]


@pytest.fixture(scope="module")
def arm_fmus(fmu_cache):
    """{fmi_version: .fmu}, built once (the cache is shared with the rest of the session)."""
    return dict(zip(VERSIONS, build.build_models(["muscle_arm"], fmi_versions=VERSIONS)))




# ------------------------------------------------------------------ mirror

# (body of the origin A, body of the insertion B, point names); bodies as in model.c:
# 0 trunk (origin shoulder), 1 link 1 (origin shoulder), 2 link 1 (origin elbow), 3 link 2 (origin elbow)
MUSCLES = [(0, 1, "a1", "b1"), (0, 1, "a2", "b2"), (2, 3, "a3", "b3"), (2, 3, "a4", "b4"),
           (0, 3, "a51", "a52"), (0, 3, "a61", "a62")]


def lengths(p, q1, q2):
    """Muscle lengths (complex-safe, for complex-step differentiation)."""
    if p["geometry"] == 0:
        return [p[f"l0[{i}]"] - p[f"W1[{i}]"] * (q1 - p["q1_rest"]) - p[f"W2[{i}]"] * (q2 - p["q2_rest"])
                for i in range(1, 7)]
    out = []
    for body_a, body_b, na, nb in MUSCLES:
        ends = []
        for body, name in ((body_a, na), (body_b, nb)):
            px, py = p[name + "x"], p[name + "y"]
            angle = {0: 0.0, 1: q1, 2: q1, 3: q1 + q2}[body]
            c, s = cmath.cos(angle), cmath.sin(angle)
            ox, oy = (p["L1"] * cmath.cos(q1), p["L1"] * cmath.sin(q1)) if body in (2, 3) else (0.0, 0.0)
            ends.append((ox + c * px - s * py, oy + s * px + c * py))
        (ax, ay), (bx, by) = ends
        out.append(cmath.sqrt((bx - ax) ** 2 + (by - ay) ** 2))
    return out


def moment_arms(p, q1, q2):
    """W = -(dl/dq)^T by complex step (exact to round-off, independent of the C derivative)."""
    h = 1e-30
    d1 = [-(v.imag / h) for v in lengths(p, complex(q1, h), complex(q2, 0.0))]
    d2 = [-(v.imag / h) for v in lengths(p, complex(q1, 0.0), complex(q2, h))]
    return np.array([d1, d2])


def hill(alpha, f0, l0, v):
    """(57) verbatim, with a = 0.25 f0 and b = 0.9 l0."""
    a, b = 0.25 * f0, 0.9 * l0
    if v >= 0:
        return alpha * (b * f0 - a * v) / (abs(v) + b)
    return alpha * (b * f0 - (2 * f0 + a) * v) / (abs(v) + b)


def mirror(p, q, dq, u):
    """Everything the FMU computes, from Tahara & Luo (2), (3), (8)/(10), (11)–(12), (18), (57)–(58) and docs/models.md."""
    q1, q2 = q
    l = np.array([complex(v).real for v in lengths(p, q1, q2)])
    W = moment_arms(p, q1, q2)
    ldot = W.T @ dq
    F = np.empty(6)
    for i in range(6):
        k = f"[{i + 1}]"
        if p["muscle_model"] == 0:
            abar = min(max(u[i], 0.0), p["abar_max" + k])
            F[i] = abar - (abar * p["b" + k] + p["b0" + k]) * ldot[i]
        else:
            alpha = min(max(u[i] / p["fm0" + k], 0.0), 1.0)
            F[i] = hill(alpha, p["fm0" + k], p["l0" + k], ldot[i]) - p["b0" + k] * ldot[i]
        if p["tension_only"]:
            F[i] = max(F[i], 0.0)
    tau = W @ F
    L1, L2, Lg1, Lg2, M1, M2, I1, I2, g = (p[k] for k in ("L1", "L2", "Lg1", "Lg2", "M1", "M2", "I1", "I2", "g"))
    c2, s2 = math.cos(q2), math.sin(q2)
    h12 = I2 + M2 * (Lg2**2 + L1 * Lg2 * c2)
    H = np.array([[I1 + I2 + M1 * Lg1**2 + M2 * (L1**2 + Lg2**2 + 2 * L1 * Lg2 * c2), h12],
                  [h12, I2 + M2 * Lg2**2]])
    hh = M2 * L1 * Lg2 * s2
    C = np.array([[-hh * dq[1], -hh * (dq[0] + dq[1])], [hh * dq[0], 0.0]])
    # G = Z(q) Theta, (19)-(20)
    c1, c12 = math.cos(q1), math.cos(q1 + q2)
    Z = g * np.array([[Lg1 * c1, L1 * c1 + Lg2 * c12], [0.0, Lg2 * c12]])
    G = Z @ np.array([M1, M2])
    ddq = np.linalg.solve(H, tau - C @ dq - G)
    J = np.array([[-L1 * math.sin(q1) - L2 * math.sin(q1 + q2), -L2 * math.sin(q1 + q2)],
                  [L1 * math.cos(q1) + L2 * math.cos(q1 + q2), L2 * math.cos(q1 + q2)]])
    K = 0.5 * dq @ H @ dq
    P = g * ((M1 * Lg1 + M2 * L1) * (1 + math.sin(q1)) + M2 * Lg2 * (1 + math.sin(q1 + q2)))
    end = [L1 * math.cos(q1) + L2 * math.cos(q1 + q2), L1 * math.sin(q1) + L2 * math.sin(q1 + q2)]
    out = dict(zip(LEN, l)) | dict(zip(LDOT, ldot)) | dict(zip(FORCE, F))
    out |= dict(tau1=tau[0], tau2=tau[1], K=K, V=K + P, x=end[0], y=end[1], dx=(J @ dq)[0], dy=(J @ dq)[1])
    return ddq, out, W


def random_params(rng, base, model, geometry):
    p = dict(base, muscle_model=model, geometry=geometry, tension_only=float(rng.integers(0, 2)),
             g=float(rng.choice([0.0, 9.81])))
    for k in ("L1", "L2", "M1", "M2", "Lg1", "Lg2", "I1", "I2"):
        p[k] = base[k] * rng.uniform(0.7, 1.4)
    for i in range(1, 7):
        for k in ("b", "b0", "l0", "fm0", "abar_max"):
            p[f"{k}[{i}]"] = base[f"{k}[{i}]"] * rng.uniform(0.5, 1.5)
        p[f"W1[{i}]"] = base[f"W1[{i}]"] * rng.uniform(0.7, 1.3)
        p[f"W2[{i}]"] = base[f"W2[{i}]"] * rng.uniform(0.7, 1.3)
    for name in [m[2] for m in MUSCLES] + [m[3] for m in MUSCLES]:
        for c in "xy":
            p[name + c] = base[name + c] + rng.normal(scale=0.003)
    return p


# ------------------------------------------------------- FMI: names, validation

def test_validates_and_names_its_variables(arm_fmus):
    for version, path in arm_fmus.items():
        assert validate_fmu(str(path)) == [], f"FMI{version}"
        md = read_model_description(str(path))
        by = {}
        for var in md.modelVariables:
            by.setdefault(var.causality, []).append(var.name)
            if var.causality in ("parameter", "input", "output"):
                assert var.description and var.unit, f"{var.name} needs a description and a unit"
        assert by["input"] == U
        assert by["output"] == ["q1", "q2", "dq1", "dq2", "x", "y", "dx", "dy"] + LEN + LDOT + FORCE + \
            ["tau1", "tau2", "K", "V"]
        p = defaults(path)
        # the [A] placeholder set of docs/models.md is the default
        assert (p["L1"], p["L2"], p["M1"], p["M2"], p["Lg1"], p["Lg2"]) == (0.30, 0.33, 2.0, 1.5, 0.15, 0.165)
        assert p["I1"] == pytest.approx(2.0 * 0.09 / 12) and p["I2"] == pytest.approx(1.5 * 0.33**2 / 12)
        assert [p[f"W1[{i}]"] for i in range(1, 7)] == [0.03, -0.03, 0, 0, 0.03, -0.03]
        assert [p[f"W2[{i}]"] for i in range(1, 7)] == [0, 0, 0.03, -0.03, 0.03, -0.03]
        assert all(p[f"b[{i}]"] == 10.0 and p[f"b0[{i}]"] == 2.0 for i in range(1, 7))
        assert (p["g"], p["muscle_model"], p["geometry"], p["tension_only"]) == (0.0, 0.0, 0.0, 1.0)
        start = {v.name: float(v.start) for v in md.modelVariables if v.name in ("q1", "q2")}
        assert start == {"q1": pytest.approx(math.pi / 6), "q2": pytest.approx(math.pi / 2)}


@pytest.mark.parametrize("version", VERSIONS)
def test_passive_outputs_have_no_direct_feedthrough(arm_fmus, version):
    md = read_model_description(str(arm_fmus[version]))
    deps = {u.variable.name: {d.name for d in u.dependencies} if u.dependencies is not None else None
            for u in md.outputs}
    for name in ("q1", "q2", "dq1", "dq2", "x", "y", "dx", "dy", "K", "V") + tuple(LEN + LDOT):
        assert deps[name] is not None and not deps[name] & set(U), name
    for i in range(1, 7):
        assert deps[f"F[{i}]"] & set(U) == {f"u[{i}]"}
    assert deps["tau1"] >= set(U)


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("interface", ("CoSimulation", "ModelExchange"))
def test_simulates_with_fmpy(arm_fmus, version, interface):
    """fmpy's simulate_fmu runs both interfaces with default parameters; internal co-contraction
    only (u = 20 N on every muscle, 1_6 is in the null space of the default W) exerts no torque,
    so the arm stays at its start posture x0 = (0.0948, 0.4358) m (docs/models.md) exactly."""
    res = simulate_fmu(str(arm_fmus[version]), fmi_type=interface, stop_time=2.0, output_interval=0.01,
                       start_values={u: 20.0 for u in U}, output=["x", "y", "q1", "K"] + FORCE)
    assert len(res) == 201
    np.testing.assert_allclose(res["x"], 0.30 * math.cos(math.pi / 6) + 0.33 * math.cos(2 * math.pi / 3), atol=1e-15)
    np.testing.assert_allclose(res["y"], 0.4358, atol=1e-4)
    assert np.all(res["K"] == 0.0) and all(np.all(res[f] == 20.0) for f in FORCE)


# ------------------------------------------------------------ mirror, identities

@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("model,geometry", CONFIGS)
def test_matches_independent_mirror(arm_fmus, version, model, geometry):
    """At random parameters, states and inputs (including inputs below 0 and above the
    saturation, fast shortening where the tension clamp acts, with and without gravity) the
    ME derivatives and every output equal the mirror above: rtol 1e-9 (both are double
    precision evaluations of the same closed forms; the mirror's moment arms come from complex-
    step differentiation of the lengths, exact to ~1e-16, not from the C derivative)."""
    rng = np.random.default_rng(10 * model + geometry + 100 * version)
    base = defaults(arm_fmus[version])
    names = list(mirror(base, (0.5, 1.0), np.zeros(2), np.zeros(6))[1])
    for _ in range(8):
        p = random_params(rng, base, model, geometry)
        q = rng.uniform([-0.3, 0.1], [2.5, 2.6])
        p["q1"], p["q2"] = q  # start posture (the rank check uses it)
        plant = Plant(arm_fmus[version], "ME", {k: v for k, v in p.items() if k != "rk4_step"}).initialize()
        try:
            for _ in range(6):
                dq = rng.uniform(-4, 4, 2) * rng.choice([0.01, 1.0, 3.0])
                u = rng.uniform(-100, 1600, 6)
                plant.set(**dict(zip(U, u)))
                dx = plant.derivatives([q[0], q[1], dq[0], dq[1]])
                got = dict(zip(names, plant.get(*names)))
                ddq, want, _ = mirror(p, q, dq, u)
                np.testing.assert_allclose(dx, [dq[0], dq[1], ddq[0], ddq[1]], rtol=1e-9, atol=1e-12)
                for k in names:
                    assert got[k] == pytest.approx(want[k], rel=1e-9, abs=1e-12), k
        finally:
            plant.free()


@pytest.mark.parametrize("geometry", (0, 1))
def test_power_identity_and_ldot_is_minus_dl_dt(arm_fmus, geometry):
    """W and W^T consistent: dq^T tau = ldot^T F to round-off (1e-12 relative, sums of six
    products), and the contraction velocity is the shortening rate of the length output:
    ldot = -(l(q + eps dq) - l(q - eps dq)) / (2 eps). The central difference has truncation
    error ~ eps^2 |l'''| ~ 1e-12 and round-off ~ 1e-16 * 0.3 m / eps ~ 3e-11 for eps = 1e-6, so
    1e-8 of |ldot| + 1e-9 m/s is safe; a moment arm with the wrong sign, the wrong joint, or
    lengths from a different geometry than W fails at O(1)."""
    rng = np.random.default_rng(40 + geometry)
    plant = Plant(arm_fmus[2], "ME", {"geometry": geometry, "muscle_model": 1}).initialize()
    eps = 1e-6
    try:
        for _ in range(50):
            q = rng.uniform([-0.3, 0.1], [2.5, 2.6])
            dq = rng.uniform(-3, 3, 2)
            plant.set(**dict(zip(U, rng.uniform(0, 900, 6))))
            plant.set_states([q[0], q[1], dq[0], dq[1]])
            ldot, F = plant.get(*LDOT), plant.get(*FORCE)
            tau, dqs = plant.get("tau1", "tau2"), plant.get("dq1", "dq2")
            power = dqs @ tau
            assert abs(power - ldot @ F) <= 1e-12 * np.sum(np.abs(ldot * F)), (power, ldot @ F)
            plant.set_states([q[0] + eps * dq[0], q[1] + eps * dq[1], dq[0], dq[1]])
            lp = plant.get(*LEN)
            plant.set_states([q[0] - eps * dq[0], q[1] - eps * dq[1], dq[0], dq[1]])
            lm = plant.get(*LEN)
            np.testing.assert_allclose(-(lp - lm) / (2 * eps), ldot, rtol=1e-8, atol=1e-9)
    finally:
        plant.free()


@pytest.mark.parametrize("model,geometry", CONFIGS)
def test_passive_from_saturated_input_to_ldot(arm_fmus, model, geometry):
    """dV/dt = ldot^T F <= ldot^T abar_sat: the arm with its muscles is passive from the
    saturated muscle input (abar_sat = sat(u, 0, abar_max), resp. fm0 sat(u/fm0, 0, 1)) to the
    contraction velocity, with storage V, for both muscle models (the dissipation is
    (abar b + b0) ldot^2, resp. (1 - p) abar ldot + (abar c + c0) ldot^2 >= 0 by (58)), with the
    tension clamp and with gravity. dV/dt is the central difference of the output V along the
    motion (eps = 1e-6: error ~ eps^2 |V'''| + 1e-16 V / eps ~ 1e-10 W), so the slack 1e-8 W
    is safe; the dissipation itself is 0.3 .. 100 W here (measured), so a missing damping term fails."""
    rng = np.random.default_rng(50 + 2 * model + geometry)
    base = defaults(arm_fmus[2])
    plant = Plant(arm_fmus[2], "ME", {"muscle_model": model, "geometry": geometry, "g": 9.81}).initialize()
    eps = 1e-6
    gaps = []
    try:
        for _ in range(40):
            q = rng.uniform([-0.3, 0.1], [2.5, 2.6])
            dq = rng.uniform(-3, 3, 2)
            u = rng.uniform(-100, 1200, 6)
            plant.set(**dict(zip(U, u)))
            x0 = np.array([q[0], q[1], dq[0], dq[1]])
            dx = plant.derivatives(x0)
            ldot = plant.get(*LDOT)
            V = []
            for s in (1, -1):
                plant.set_states(x0 + s * eps * dx)
                V.append(plant.get("V")[0])
            dV = (V[0] - V[1]) / (2 * eps)
            cap = [base[f"abar_max[{i}]"] if model == 0 else base[f"fm0[{i}]"] for i in range(1, 7)]
            supply = ldot @ np.clip(u, 0.0, cap)
            gaps.append(supply - dV)
            assert dV <= supply + 1e-8, (dV, supply)
    finally:
        plant.free()
    print(f"model {model} geometry {geometry}: supply - dV/dt min {min(gaps):.3g}, median {np.median(gaps):.3g} W")
    assert np.median(gaps) > 1e-3  # strictly dissipative in the bulk of the samples


def test_geometry_moment_arms_vary_with_posture_and_match_the_p6_scale(arm_fmus):
    """With geometry = 1 the default insertion points give moment arms of 2-4 cm at the start
    posture ("about 2~3 cm", Tahara & Luo, after Fig. 6) with the signs of the [A] set (flexors +, extensors -),
    the muscles at their rest lengths l0 there (to 0.5 mm, the rounding of l0), and W changes
    with posture."""
    plant = Plant(arm_fmus[2], "ME", {"geometry": 1}).initialize()
    p = defaults(arm_fmus[2])
    try:
        q0 = (math.pi / 6, math.pi / 2)
        W0 = moment_arms(dict(p, geometry=1), *q0)
        lens = plant.get(*LEN)
    finally:
        plant.free()
    signs = np.sign([[1, -1, 0, 0, 1, -1], [0, 0, 1, -1, 1, -1]])
    np.testing.assert_array_equal(np.sign(np.round(W0, 12)), signs)
    arms = np.abs(W0[signs != 0])
    assert np.all((arms > 0.02) & (arms < 0.04)), W0
    np.testing.assert_allclose(lens, [p[f"l0[{i}]"] for i in range(1, 7)], atol=5e-4)
    W1 = moment_arms(dict(p, geometry=1), 1.8, 1.5)
    assert np.max(np.abs(W1 - W0)) > 0.005


# ---------------------------------------------------------------- CS vs ME

CS_ME_INPUTS = {"u[1]": 30.0, "u[2]": 20.0, "u[3]": 20.0, "u[4]": 26.0, "u[5]": 20.0, "u[6]": 18.0}


@pytest.mark.parametrize("model,geometry,version", [c + (2,) for c in CONFIGS] + [(1, 1, 3)])
def test_cs_matches_me_cvode(arm_fmus, model, geometry, version):
    """CS (RK4, rk4_step = 1 ms, 10 ms communication steps) against fmpy ME with CVode (rtol
    1e-10) over 5 s, constant unbalanced inputs (the arm turns by ~1-3 rad).

    Tolerance: the fastest time scale is the muscle damping W (AB + B0) W^T / H ~ 0.7 / 0.05 ~
    15 1/s, so lambda h = 0.015 and RK4's global error is ~ lambda T (lambda h)^4 / 120 ~ 3e-8
    (relative to the ~1 rad motion); CVode adds ~1e-9. Measured: 5e-10 .. 8e-9 rad (m) and
    1e-9 .. 3e-8 rad/s, the larger values with the posture-dependent moment arms. Bounds 1e-7
    and 1e-6 leave >= 10x margin; a wrong term in H, C or the muscle forces changes the motion
    at O(1e-2) or more.
    """
    start = dict(CS_ME_INPUTS, muscle_model=model, geometry=geometry, q2=1.2)
    out = ["q1", "q2", "dq1", "dq2", "x", "y", "K"]
    common = dict(start_time=0.0, stop_time=5.0, output_interval=0.01, start_values=start, output=out)
    path = str(arm_fmus[version])
    cs = simulate_fmu(path, fmi_type="CoSimulation", **common)
    me = simulate_fmu(path, fmi_type="ModelExchange", relative_tolerance=1e-10, **common)
    eq = max(np.max(np.abs(cs[k] - me[k])) for k in ("q1", "q2", "x", "y"))
    edq = max(np.max(np.abs(cs[k] - me[k])) for k in ("dq1", "dq2"))
    turn = max(np.ptp(cs["q1"]), np.ptp(cs["q2"]))
    print(f"model {model} geometry {geometry} FMI{version}: |CS - ME| {eq:.3g} rad|m, {edq:.3g} rad/s; "
          f"turn {turn:.3g} rad")
    assert turn > 0.5
    assert eq < 1e-7 and edq < 1e-6


# ---------------------------------------------------------- dissipation, tension

def run_cs(path, params, stop, h, outputs, inputs=None):
    plant = Plant(path, "CS", params).initialize()
    n = int(round(stop / h))
    Y = np.empty((n + 1, len(outputs)))
    try:
        Y[0] = plant.get(*outputs)
        for k in range(n):
            if inputs is not None:
                plant.set(**inputs(k * h))
            plant.step(k * h, h)
            Y[k + 1] = plant.get(*outputs)
    finally:
        plant.free()
    return Y


@pytest.mark.parametrize("model,geometry", CONFIGS)
@pytest.mark.parametrize("tension_only", (0, 1))
def test_zero_input_dissipates(arm_fmus, model, geometry, tension_only):
    """Zero muscle input, intrinsic damping b0 > 0: the muscle power ldot^T F = -sum b0 ldot_i^2
    (tension_only = 0), or minus the same sum over the lengthening muscles (tension_only = 1),
    is <= 0, so in the horizontal plane K(t) is non-increasing, and with gravity the storage
    V = K + P is. Checked at every 10 ms over 10 s; the allowance 1e-10 K(0) per step is RK4's
    energy error (~(lambda h)^5 per step, lambda ~ 5 1/s). K must also fall measurably (>= 5 %).
    Control: with b0 = 0 nothing is dissipated (K conserved to 1e-8), so a sign error in b0
    (an energy source) or a missing damping term would fail one of the two checks."""
    path = arm_fmus[2]
    common = {"muscle_model": model, "geometry": geometry, "tension_only": tension_only, "dq1": 2.0, "dq2": -3.0}
    for g, name in ((0.0, "K"), (9.81, "V")):
        E = run_cs(path, dict(common, g=g), 10.0, 0.01, [name])[:, 0]
        rise = np.max(np.diff(E))
        print(f"model {model} geometry {geometry} tension_only {tension_only} g {g}: {name} {E[0]:.4g} -> "
              f"{E[-1]:.4g}, max rise {rise:.3g}")
        assert rise <= 1e-10 * E[0], f"{name} increased by {rise:.3g}"
        assert E[-1] < 0.95 * E[0]
    b0_zero = {f"b0[{i}]": 0.0 for i in range(1, 7)}
    K = run_cs(path, dict(common, **b0_zero), 10.0, 0.01, ["K"])[:, 0]
    assert np.max(np.abs(K - K[0])) < 1e-8 * K[0]


@pytest.mark.parametrize("model,geometry", CONFIGS)
def test_muscle_forces_are_never_negative(arm_fmus, model, geometry):
    """Random piecewise-constant inputs (-200 .. 1500 N, new every 50 ms) drive the arm through
    fast motions; with tension_only = 1 (default) every muscle force stays >= 0 at every 1 ms
    sample, while the same run with tension_only = 0 does produce negative forces (so the
    check is not vacuous)."""
    rng = np.random.default_rng(7 + 2 * model + geometry)
    table = rng.uniform(-200, 1500, (41, 6)) * (rng.random((41, 6)) < 0.6)

    def inputs(t):
        return dict(zip(U, table[min(int(t / 0.05), 40)]))
    params = {"muscle_model": model, "geometry": geometry, "dq1": 4.0, "dq2": -6.0}
    F = run_cs(arm_fmus[2], params, 2.0, 1e-3, FORCE, inputs)
    Fraw = run_cs(arm_fmus[2], dict(params, tension_only=0), 2.0, 1e-3, FORCE, inputs)
    print(f"model {model} geometry {geometry}: min F {F.min():.3g} N (tension_only 0: {Fraw.min():.3g} N)")
    assert F.min() >= 0.0
    assert Fraw.min() < -1.0


@pytest.mark.parametrize("version", VERSIONS)
def test_hill_isometric_force(arm_fmus, version):
    """At ldot = 0 (dq = 0, any posture) the Hill force is the isometric force alpha fm0, with
    alpha = u / fm0 saturated to [0, 1]; the simplified model gives sat(u, 0, abar_max). Exact
    up to one rounding (rel 1e-15). Near ldot = 0 both branches of (57) meet with the same slope
    -alpha (fm0 + a) / b - b0 (a = 0.25 fm0, b = 0.9 l0), so F is C^1 there: checked by one-sided
    differences with ldot = +-1e-7 m/s (second-order term ~ 1e-7 relative, tolerance 1e-5)."""
    fm0 = [800.0, 1000.0, 600.0, 1200.0, 900.0, 700.0]
    u = [-30.0, 0.0, 300.0, 1200.0, 900.0, 2000.0]
    params = {"muscle_model": 1, **{f"fm0[{i}]": f for i, f in enumerate(fm0, 1)},
              **{f"abar_max[{i}]": 500.0 for i in range(1, 7)}}
    l0, b0 = defaults(arm_fmus[version])["l0[1]"], 2.0
    plant = Plant(arm_fmus[version], "ME", params).initialize()
    try:
        plant.set(**dict(zip(U, u)))
        for q in ((0.3, 1.0), (1.9, 0.4)):
            plant.set_states([q[0], q[1], 0.0, 0.0])
            np.testing.assert_allclose(plant.get(*FORCE), [f * min(max(x / f, 0), 1) for x, f in zip(u, fm0)],
                                       rtol=1e-15, atol=0)
        # muscle 1 (shoulder flexor, constant moment arm 0.03 m): ldot = 0.03 dq1
        eps = 1e-7
        one_sided = {}
        for u1 in (-30.0, 400.0):
            plant.set(**{"u[1]": u1})
            for s in (1, -1):
                plant.set_states([0.5, 1.0, s * eps / 0.03, 0.0])
                one_sided[u1, s] = plant.get("F[1]")[0]
        # inactive (u < 0): only the viscosity, and only while lengthening (tension only)
        assert one_sided[-30.0, 1] == 0.0 and one_sided[-30.0, -1] == pytest.approx(b0 * eps, rel=1e-6)
        slope = -(400.0 / 800.0) * (800.0 + 0.25 * 800.0) / (0.9 * l0) - b0
        assert (one_sided[400.0, 1] - 400.0) / eps == pytest.approx(slope, rel=1e-5)
        assert (400.0 - one_sided[400.0, -1]) / eps == pytest.approx(slope, rel=1e-5)
    finally:
        plant.free()
    plant = Plant(arm_fmus[version], "ME", dict(params, muscle_model=0)).initialize()
    try:
        plant.set(**dict(zip(U, u)))
        plant.set_states([0.3, 1.0, 0.0, 0.0])
        np.testing.assert_allclose(plant.get(*FORCE), [min(max(x, 0), 500.0) for x in u], rtol=1e-15, atol=0)
    finally:
        plant.free()


# ---------------------------------------------------------------- bad input

BAD_PARAMETERS = [
    ({"W2[1]": 0.03, "W2[2]": -0.03, "W2[3]": 0.0, "W2[4]": 0.0, "W2[5]": 0.03, "W2[6]": -0.03},
     "the moment-arm matrix W is rank-deficient at the start posture"),
    ({f"W2[{i}]": 0.0 for i in range(1, 7)}, "W1[1..6] and W2[1..6]"),
    ({"geometry": 1, "b3x": 0.0, "b3y": 0.0, "b4x": 0.0, "b4y": 0.0, "a52x": 0.0, "a52y": 0.0, "a62x": 0.0,
      "a62y": 0.0}, "rank-deficient at the start posture q = (0.523599, 1.5708) rad"),
    ({"geometry": 1, "b1x": -0.0346, "b1y": 0.02, "q1": 0.0}, "muscle 1 (shoulder flexor) has length 0 m"),
    ({"M1": -2.0}, "M1 = -2 kg must be > 0"),
    ({"M2": 0.0}, "M2 = 0 kg must be > 0"),
    ({"L1": -0.3}, "L1 = -0.3 m must be > 0"),
    ({"I1": 0.0, "I2": 0.0, "Lg2": 0.0}, "the inertia matrix H is singular"),
    ({"b0[4]": -1.0}, "b0[4] = -1 N.s/m (elbow extensor) must be >= 0"),
    ({"b[2]": -10.0}, "b[2] = -10 s/m (shoulder extensor) must be >= 0"),
    ({"fm0[5]": 0.0}, "fm0[5] = 0 N (biarticular flexor) must be > 0"),
    ({"l0[6]": -0.1}, "l0[6] = -0.1 m (biarticular extensor) must be > 0"),
    ({"muscle_model": 2}, "muscle_model = 2 must be 0"),
    ({"geometry": 0.5}, "geometry = 0.5 must be 0"),
    ({"g": -9.81}, "g = -9.81 m/s2 must be >= 0"),
]


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("params,text", BAD_PARAMETERS)
def test_bad_parameters_are_an_fmi_error(arm_fmus, params, text, version):
    """exitInitializationMode returns Error (status 3) and logs one line naming the cause."""
    assert_rejected(arm_fmus[version], params, text)


SCENARIO = """
description = "muscle arm, co-contraction only"

[simulation]
stop_time = 0.2
step = 0.001

[[plant]]
name = "arm"
fmu = "muscle_arm"
parameters = {{ muscle_model = 1, geometry = 0, {extra} }}
start = {{ "u[1]" = 20.0, "u[2]" = 20.0, "u[3]" = 20.0, "u[4]" = 20.0, "u[5]" = 20.0, "u[6]" = 20.0 }}
"""


def test_scenario_runs_and_a_rank_deficient_w_names_the_plant(tmp_path, capsys, arm_fmus):
    path = write(tmp_path, SCENARIO.format(extra="g = 0.0"))
    assert main(["check", str(path)]) == 0
    assert main(["orchestrate", str(path), "--out", str(tmp_path / "run"), "--quiet"]) == 0
    res = results(tmp_path / "run")
    key = next(k for k in res if k.endswith("q1"))
    np.testing.assert_allclose(res[key], math.pi / 6, atol=1e-15)   # internal force only: no motion
    capsys.readouterr()
    bad = write(tmp_path, SCENARIO.format(extra='"W2[1]" = 0.03, "W2[2]" = -0.03, "W2[3]" = 0.0, "W2[4]" = 0.0, '
                                                '"W2[5]" = 0.03, "W2[6]" = -0.03'), "bad.toml")
    code = main(["orchestrate", str(bad), "--out", str(tmp_path / "bad"), "--quiet"])
    err = capsys.readouterr().err
    # the FMU refuses the parameters at initialization: bad input, exit 2
    assert code == 2 and "plant[arm]" in err and "rank-deficient" in err, err
