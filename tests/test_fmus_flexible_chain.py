"""The flexible_chain FMU (Svinin, Goncharenko & Hosoe, eqs. (31)–(34)): a hand carrying an n-mass flexible object.

Checks, each with a tolerance derived in its docstring: FMI validation and simulation of
both FMI versions and both interfaces; Co-Simulation (RK4) against fmpy's ME with CVode; the
clamped-hand natural frequencies from the FMU's own linearization against formula (42);
the energy balance under force drive (integrated) and the pointwise power balance of both
drive modes; the rest-to-rest drive of (51) (RC-16); bad parameters, bad build variants and
a scenario that names the variant.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.validation import validate_fmu

from cosim import build
from cosim.cli import main
from cosim.errors import BadInput
from fmu_driver import Plant, assert_rejected
from scenario_tools import results, write

VERSIONS = (2, 3)
SIZES = (1, 2, 3, 10)
M_O, K_O = 3.0, 10.0          # Svinin et al.'s object (Figs. 6-7)
OMEGA = math.sqrt(K_O / M_O)


@pytest.fixture(scope="module")
def chain_fmus(fmu_cache):
    """{(n, fmi_version): .fmu} for n = 1, 2, 3, 10, each variant built once (n = 10 is the default)."""
    refs = [f"flexible_chain@{n}" for n in SIZES]
    paths = build.build_models(refs, fmi_versions=VERSIONS)
    keys = [(n, v) for n in SIZES for v in VERSIONS]
    return dict(zip(keys, paths))


def chain_names(n):
    return [f"x[{i}]" for i in range(1, n + 1)], [f"v[{i}]" for i in range(1, n + 1)]


def formula_42(n, omega=OMEGA):
    return np.array([2 * n * omega * math.cos((n - k + 1) * math.pi / (2 * n + 1)) for k in range(1, n + 1)])


# ------------------------------------------------------- FMI: names, validation

@pytest.mark.parametrize("n", SIZES)
def test_validates_and_has_the_variant_variables(chain_fmus, n):
    x, v = chain_names(n)
    for version in VERSIONS:
        path = chain_fmus[n, version]
        assert path.name == f"flexible_chain_n{n}.fmu"
        assert validate_fmu(str(path)) == [], f"n = {n} FMI{version}"
        md = read_model_description(str(path))
        by = {}
        for var in md.modelVariables:
            by.setdefault(var.causality, []).append(var.name)
            if var.causality in ("parameter", "input", "output"):
                assert var.description and var.unit, f"{var.name} needs a description and a unit"
        assert by["output"] == x + v + ["xh", "vh", "Fh", "xo", "vo", "V", "Eo"]
        assert by["input"] == ["F", "xh_in", "vh_in", "ah_in"]
        assert set(by["parameter"]) == {"drive", "m_h", "m_o", "k_o", "rk4_step"}
        assert [d.variable.derivative.name for d in md.derivatives] == ["hand_x", "hand_v"] + x + v
        assert f"[n = {n}]" in md.description


@pytest.mark.parametrize("version", VERSIONS)
def test_no_direct_feedthrough_from_the_force(chain_fmus, version):
    """Under force drive the passive output vh (and every mass state) does not depend on F;
    the applied-force output Fh does, by definition."""
    md = read_model_description(str(chain_fmus[3, version]))
    deps = {u.variable.name: {d.name for d in u.dependencies} for u in md.outputs}
    for name in ["vh", "xh", "xo", "vo", "V"] + sum(chain_names(3), []):
        assert "F" not in deps[name], name
    assert deps["vh"] == {"hand_v", "vh_in"}
    assert "F" in deps["Fh"]
    assert deps["xo"] == {"x[3]"}


@pytest.mark.parametrize("n", (1, 10))
@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("interface", ("CoSimulation", "ModelExchange"))
def test_simulates_with_fmpy(chain_fmus, n, version, interface):
    """fmpy's own simulate_fmu runs both interfaces; a constant force moves the centre of mass
    as (F / (m_h + m_o)) t^2 / 2 exactly (momentum theorem), whatever the internal vibration."""
    F, m_h, t_end = 0.6, 0.5, 2.0
    res = simulate_fmu(str(chain_fmus[n, version]), fmi_type=interface, stop_time=t_end, output_interval=0.01,
                       start_values={"F": F, "m_h": m_h}, relative_tolerance=1e-10,
                       output=["xh"] + chain_names(n)[0] + ["Fh", "V"])
    assert len(res) == 201
    centre = (m_h * res["xh"] + (M_O / n) * sum(res[f"x[{i}]"] for i in range(1, n + 1))) / (m_h + M_O)
    expected = 0.5 * F / (m_h + M_O) * res["time"] ** 2
    err = np.max(np.abs(centre - expected))
    print(f"n = {n} FMI{version} {interface}: centre-of-mass error {err:.3g} m")
    assert err < 1e-8
    assert np.all(res["Fh"] == F)


# ------------------------------------------------------------ CS versus CVode

CS_ME_CASES = {
    "force n=3": dict(n=3, start={"F": 0.4, "x[1]": 0.02, "v[3]": -0.1, "m_h": 0.8}),
    "force n=10": dict(n=10, start={"F": -0.3, "x[4]": 0.01, "v[10]": 0.05, "m_h": 1.2}),
    "kinematic n=10": dict(n=10, start={"drive": 1, "xh_in": 0.05, "vh_in": 0.0, "x[2]": -0.01}),
}


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("case", sorted(CS_ME_CASES))
def test_cs_matches_me_cvode(chain_fmus, case, version):
    """CS (RK4, rk4_step = 1 ms, 10 ms communication steps) against fmpy ME with CVode
    (rtol 1e-12) over 5 s, with constant inputs.

    Tolerance: the fastest mode of the n = 10 chain with the hand is p ~ 2 sqrt(n k_o n / m_o)
    ~ 37 rad/s, so p h = 0.037 and RK4's phase error over T = 5 s is ~ p T (p h)^4 / 120 ~ 3e-6
    of that mode's share of the 0.2 m/s vibration velocity: measured 7e-9 m and 2.5e-7 m/s
    against RK4 at 0.1 ms; CVode at rtol 1e-12 is 10x closer (at rtol 1e-10 it would be the
    larger error, 5e-8 m, 1.6e-6 m/s). Bounds 5e-8 m and 2e-6 m/s leave ~8x margin; a wrong
    coefficient (m, k, a missing spring, the hand coupling) changes the motion at O(1e-3) or
    more, a wrong RK4 stage at O(h) ~ 1e-3.
    """
    c = CS_ME_CASES[case]
    n = c["n"]
    x, v = chain_names(n)
    outputs = x + v + ["xh", "vh", "V"]
    common = dict(start_time=0.0, stop_time=5.0, output_interval=0.01, start_values=dict(c["start"]),
                  output=outputs)
    path = str(chain_fmus[n, version])
    cs = simulate_fmu(path, fmi_type="CoSimulation", **common)
    me = simulate_fmu(path, fmi_type="ModelExchange", relative_tolerance=1e-12, **common)
    assert len(cs) == len(me) == 501
    ex = max(np.max(np.abs(cs[k] - me[k])) for k in x + ["xh"])
    ev = max(np.max(np.abs(cs[k] - me[k])) for k in v + ["vh"])
    swing = max(np.ptp(cs[k]) for k in x)
    print(f"{case} FMI{version}: max |CS - ME| position {ex:.3g} m, velocity {ev:.3g} m/s, swing {swing:.3g} m")
    assert swing > 0.005, "the case must move"
    assert ex < 5e-8 and ev < 2e-6


# ----------------------------------------------------- natural frequencies (42)

def linearization(plant, x0=None, eps=1e-3):
    """State matrix A = d(dx/dt)/dx by central differences of the ME derivatives.

    The model is linear, so the central difference is exact up to round-off:
    |error| ~ 1e-16 |A| |x| / eps with |x| ~ eps, i.e. ~1e-16 |A|.
    """
    nx = len(plant.states)
    x0 = np.zeros(nx) if x0 is None else x0
    cols = [(plant.derivatives(x0 + eps * e) - plant.derivatives(x0 - eps * e)) / (2 * eps) for e in np.eye(nx)]
    return np.column_stack(cols)


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("m_o,k_o", [(M_O, K_O), (0.7, 2.5)])
def test_clamped_hand_natural_frequencies_formula_42(chain_fmus, n, version, m_o, k_o):
    """With the hand clamped (kinematic drive, xh_in = 0) the chain's natural frequencies are
    p_k = 2 n omega cos((n - k + 1) pi / (2n + 1)), omega = sqrt(k_o / m_o)  (Svinin et al. (42)).

    They come from the FMU's own linearization: A by finite differences of the ME derivatives
    (exact to round-off, the model being linear), the eigenvalues of the stiffness block
    -dv'/dx are p_k^2, and those of the whole chain block are +-i p_k. Both agree with (42) to
    1e-6 relative (measured ~1e-14). Splitting the object wrongly (m_i = m_o or k_i = k_o instead
    of m_o/n and n k_o) scales every p_k by 1/n or sqrt(n), and a missing end condition (a spring
    beyond x_n, or the hand not clamped) shifts them at O(1/n^2): all fail by orders of magnitude.
    """
    plant = Plant(chain_fmus[n, version], "ME", {"drive": 1, "xh_in": 0.0, "m_o": m_o, "k_o": k_o}).initialize()
    try:
        A = linearization(plant)
    finally:
        plant.free()
    x, v = chain_names(n)
    ix = [plant.states.index(s) for s in x]
    iv = [plant.states.index(s) for s in v]
    ih = [plant.states.index(s) for s in ("hand_x", "hand_v")]
    np.testing.assert_array_equal(A[ih, :], 0.0)            # the clamped hand does not move
    np.testing.assert_allclose(A[np.ix_(ix, iv)], np.eye(n), rtol=0, atol=1e-12)  # x' = v
    np.testing.assert_allclose(A[np.ix_(iv, iv)], 0.0, atol=1e-9)                 # no damping
    expected = formula_42(n, math.sqrt(k_o / m_o))
    p_stiff = np.sqrt(np.sort(np.linalg.eigvalsh(-0.5 * (A[np.ix_(iv, ix)] + A[np.ix_(iv, ix)].T))))
    ev = np.linalg.eigvals(A[np.ix_(ix + iv, ix + iv)])
    p_full = np.sort(ev.imag[ev.imag > 0])
    err_stiff = np.max(np.abs(p_stiff / expected - 1))
    err_full = np.max(np.abs(p_full / expected - 1))
    print(f"n = {n} FMI{version} m_o = {m_o} k_o = {k_o}: p = {p_stiff[:3]}..., rel err {err_stiff:.2g} / "
          f"{err_full:.2g}")
    assert len(p_full) == n and np.max(np.abs(ev.real)) < 1e-9 * expected[-1]
    # the stiffness block is symmetric for uniform masses; the symmetrized eigvalsh equals eigvals
    np.testing.assert_allclose(A[np.ix_(iv, ix)], A[np.ix_(iv, ix)].T, rtol=0, atol=1e-12 * expected[-1] ** 2)
    assert err_stiff < 1e-6 and err_full < 1e-6


def test_force_drive_couples_the_hand(chain_fmus):
    """Force drive: the hand row is m_h xh'' = F + n k_o (x_1 - xh) and mass 1 feels the hand, so
    hand plus object float freely: the linearization has exactly one rigid-body mode (a double
    zero eigenvalue; as a Jordan block it is perturbed to ~sqrt(eps) ~ 1e-8 numerically) and n + 1
    undamped oscillating modes. Catches a hand that is clamped or disconnected in force mode."""
    n, m_h = 3, 0.8
    k, m = n * K_O, M_O / n
    plant = Plant(chain_fmus[n, 2], "ME", {"drive": 0, "m_h": m_h, "m_o": M_O, "k_o": K_O}).initialize()
    try:
        A = linearization(plant)
        ddx = plant.derivatives(np.zeros(len(plant.states)))
        plant.set(F=0.24)
        ddx_f = plant.derivatives(np.zeros(len(plant.states)))
    finally:
        plant.free()
    ihx, ihv, ix1, iv1 = (plant.states.index(s) for s in ("hand_x", "hand_v", "x[1]", "v[1]"))
    assert A[ihx, ihv] == 1.0
    np.testing.assert_allclose([A[ihv, ihx], A[ihv, ix1], A[iv1, ihx]], [-k / m_h, k / m_h, k / m], rtol=1e-12)
    assert np.all(ddx == 0.0) and ddx_f[ihv] == pytest.approx(0.24 / m_h, rel=1e-15)
    ev = np.linalg.eigvals(A)
    rigid = np.abs(ev) < 1e-6
    assert np.sum(rigid) == 2
    assert np.all(np.abs(ev[~rigid].imag) > 1.0) and np.max(np.abs(ev[~rigid].real)) < 1e-9


# ------------------------------------------------------------------ energy

def _force(t):
    return 0.5 * math.sin(1.7 * t) + 0.3 * math.cos(5.3 * t) - 0.1


@pytest.mark.parametrize("n,version", [(3, 2), (10, 3)])
def test_energy_balance_under_force_drive(chain_fmus, n, version):
    """Lossless chain: V(t) - V(0) = integral of F vh dt (V: the storage output). The co-simulation holds F constant on
    each 1 ms communication step, so the supplied energy is exactly sum_k F_k (xh(t_k+1) -
    xh(t_k)), leaving only RK4's energy error: ~ T p (p h)^4 / 100 relative with p ~ 37 rad/s
    (n = 10), h = rk4_step = 0.25 ms, T = 10 s: ~ 3e-10. Tolerance 1e-8 of the energy scale; a
    missing hand term (1/2 m_h vh^2), a spring counted with the wrong stiffness, or a force
    entering with 1/m_h wrong breaks it at O(1e-1).
    """
    plant = Plant(chain_fmus[n, version], "CS", {"m_h": 0.7, "rk4_step": 2.5e-4, "x[1]": 0.01}).initialize()
    h, steps = 1e-3, 10000
    E = np.empty(steps + 1)
    supplied = np.zeros(steps + 1)
    try:
        xh, E[0] = plant.get("xh", "V")
        for k in range(steps):
            F = _force(k * h)
            plant.set(F=F)
            plant.step(k * h, h)
            xh_new, E[k + 1], Fh = plant.get("xh", "V", "Fh")
            assert Fh == F
            supplied[k + 1] = supplied[k] + F * (xh_new - xh)
            xh = xh_new
    finally:
        plant.free()
    scale = np.max(np.abs(E)) + np.max(np.abs(supplied))
    err = np.max(np.abs(E - E[0] - supplied)) / scale
    print(f"n = {n} FMI{version}: energy balance error {err:.3g} of {scale:.3g} J")
    assert np.ptp(supplied) > 0.2 * scale
    assert err < 1e-8


@pytest.mark.parametrize("drive", (0, 1))
def test_pointwise_power_balance(chain_fmus, drive):
    """dV/dt = Fh vh at random states and inputs, in both drive modes (V: the storage output).

    dV/dt is the central difference of the output V along the motion: states moved by
    +-eps x', and in kinematic mode the inputs by xh_in +- eps vh_in, vh_in +- eps ah_in (the
    prescribed motion's own derivatives). V is quadratic, so the difference is exact up to
    round-off (~1e-16 V / eps = 1e-13 J for eps = 1e-3): tolerance 1e-9 relative. Checks that V,
    Fh (in kinematic mode m_h ah_in - k (x_1 - xh_in)) and the equations of motion agree.
    """
    rng = np.random.default_rng(3 + drive)
    n, eps = 10, 1e-3
    plant = Plant(chain_fmus[n, 2], "ME", {"drive": drive, "m_h": 0.9}).initialize()
    try:
        for _ in range(20):
            x0 = rng.normal(scale=0.05, size=len(plant.states))
            u = dict(F=rng.normal(), xh_in=rng.normal(scale=0.05), vh_in=rng.normal(scale=0.2),
                     ah_in=rng.normal())
            plant.set(**u)
            dx = plant.derivatives(x0)
            Fh, vh = plant.get("Fh", "vh")
            energies = []
            for s in (1, -1):
                if drive:
                    plant.set(xh_in=u["xh_in"] + s * eps * u["vh_in"], vh_in=u["vh_in"] + s * eps * u["ah_in"])
                plant.set_states(x0 + s * eps * dx)
                energies.append(plant.get("V")[0])
            plant.set(**u)
            dE = (energies[0] - energies[1]) / (2 * eps)
            power = Fh * vh
            assert abs(dE - power) < 1e-9 * (abs(power) + max(energies)), (dE, power)
            if drive == 0:
                assert Fh == u["F"] and vh == x0[plant.states.index("hand_v")]
            else:
                assert vh == u["vh_in"]
    finally:
        plant.free()


# ------------------------------------------------------ rest-to-rest (RC-16)

def poly_drive(n, L, T, omega2):
    """The lowest-order rest-to-rest object motion (49) and the hand motion (51) that produces it,
    as a function of t returning (x_o, x_h, v_h, a_h).

    x_o = L I_tau(2n+3, 2n+3) (regularized incomplete Beta), tau = t/T; the hand follows
    x_h = sum_l C(n+l, n-l) x_o^(2l) / (n omega)^(2l). All coefficients are rational (omega2 =
    omega^2 = k_o/m_o is), so the polynomials are built and evaluated exactly in Fractions: in
    floating point the degree-(4n+5) monomials lose ~8 digits (cf. the conditioning note in docs/models.md).
    """
    a = 2 * n + 3
    core = [Fraction((-1) ** j * math.comb(a - 1, j)) for j in range(a)]     # (1 - tau)^(a-1)
    core = [Fraction(0)] * (a - 1) + core                                    # times tau^(a-1)
    integral = [Fraction(0)] + [c / (j + 1) for j, c in enumerate(core)]
    total = sum(integral)
    xo = [Fraction(L) * c / total for c in integral]

    def deriv(p, times=1):
        for _ in range(times):
            p = [j * c for j, c in enumerate(p)][1:]
        return p

    def add(p, q, w):
        return [(p[j] if j < len(p) else 0) + w * (q[j] if j < len(q) else 0) for j in range(max(len(p), len(q)))]

    xh = xo
    for l in range(1, n + 1):
        xh = add(xh, deriv(xo, 2 * l), Fraction(math.comb(n + l, n - l)) / (n * n * omega2 * T * T) ** l)
    vh, ah = deriv(xh), deriv(xh, 2)

    def horner(p, tau):
        value = Fraction(0)
        for c in reversed(p):
            value = value * tau + c
        return value

    def plan(t):
        tau = Fraction(t) / T
        return (float(horner(xo, tau)), float(horner(xh, tau)), float(horner(vh, tau) / T),
                float(horner(ah, tau) / T**2))
    return plan


@pytest.mark.parametrize("n", (1, 3))
def test_rest_to_rest_kinematic_drive(chain_fmus, n):
    """RC-16: driving the hand with x_h(t) of (51) for the polynomial object motion (49) moves
    every mass from 0 to L and leaves it at rest after T (Svinin et al. (44), (51)).

    The hand is sampled at the midpoint of each 1 ms communication step and held (ZOH): this
    is the exact drive plus a 1 kHz sawtooth of amplitude vh h / 2 ~ 2e-5 m, which the chain
    (p <= 10 rad/s) attenuates by (p / 2 pi kHz)^2 ~ 3e-6, plus a mean error ~ ah h^2 / 24 ~ 1e-8
    m. So the residual is << the RC-16 bound 1e-6 m and 1e-6 m/s; the object also tracks the
    plan x_o(t) to 1e-6 m. A chain that does not obey (31)-(34) (e.g. k_i = k_o) leaves
    residual vibration of order L = 0.2 m.
    """
    L, T, h = Fraction(1, 5), Fraction(5, 2), 1e-3
    plan = poly_drive(n, L, T, Fraction(10, 3))
    # (Svinin et al., the properties after (52)): x_h(T/2) = L/2 and rest at both ends, exactly
    assert plan(T / 2)[:2] == (0.1, 0.1)
    assert plan(0) == (0.0, 0.0, 0.0, 0.0) and plan(T) == (0.2, 0.2, 0.0, 0.0)
    L, T = float(L), float(T)
    plant = Plant(chain_fmus[n, 2], "CS", {"drive": 1, "m_o": M_O, "k_o": K_O}).initialize()
    x, v = chain_names(n)
    steps = int(round((T + 3.0) / h))
    track = resid_x = resid_v = 0.0
    try:
        for k in range(steps):
            tm = (k + 0.5) * h
            if tm < T:
                _, xh, vh, ah = plan(tm)
                plant.set(xh_in=xh, vh_in=vh, ah_in=ah)
            else:
                plant.set(xh_in=L, vh_in=0.0, ah_in=0.0)
            plant.step(k * h, h)
            t = (k + 1) * h
            pos = plant.get(*x)
            if t <= T:
                track = max(track, abs(pos[-1] - plan(t)[0]))
            else:
                vel = plant.get(*v)
                resid_x = max(resid_x, np.max(np.abs(pos - L)))
                resid_v = max(resid_v, np.max(np.abs(vel)))
    finally:
        plant.free()
    print(f"n = {n}: object tracking error {track:.3g} m, residual {resid_x:.3g} m, {resid_v:.3g} m/s")
    assert track < 1e-6
    assert resid_x < 1e-6 and resid_v < 1e-6


# ---------------------------------------------------------------- bad input

BAD_PARAMETERS = [
    ({"m_o": -3.0}, "m_o = -3 kg (object mass) must be > 0"),
    ({"m_o": 0.0}, "m_o = 0 kg"),
    ({"k_o": -1.0}, "k_o = -1 N/m (object stiffness) must be > 0"),
    ({"m_h": -0.5}, "m_h = -0.5 kg (hand mass) must be > 0"),
    ({"m_h": 0.0}, "when the hand is force-driven"),
    ({"drive": 1, "m_h": -1.0}, "m_h = -1 kg (hand mass) must be >= 0"),
    ({"drive": 2}, "drive = 2 must be 0 (force input F) or 1"),
    ({"rk4_step": 0.0}, "rk4_step = 0 s must be > 0"),
]


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("params,text", BAD_PARAMETERS)
def test_bad_parameters_are_an_fmi_error(chain_fmus, params, text, version):
    """exitInitializationMode returns Error (status 3) and logs one line naming the parameter."""
    assert_rejected(chain_fmus[3, version], params, text)


@pytest.mark.parametrize("ref", ["flexible_chain@40", "flexible_chain@0", "flexible_chain@n=31"])
def test_variant_outside_range_is_bad_input(ref):
    """n is structural (the variable list depends on it), so it is rejected before any build."""
    with pytest.raises(BadInput) as info:
        build.build_models([ref])
    msg = str(info.value)
    assert "flexible_chain" in msg and "outside [1, 30]" in msg and "n = " in msg, msg
    assert len(msg.splitlines()) == 1


def test_cli_build_of_a_bad_variant_exits_2(capsys):
    assert main(["build", "flexible_chain@40"]) == 2
    err = capsys.readouterr().err
    assert "flexible_chain" in err and "n = 40" in err and "[1, 30]" in err


SCENARIO = """
description = "a ten-mass object pushed by a constant hand force"

[simulation]
stop_time = 0.5
step = 0.001

[[plant]]
name = "obj"
fmu = "flexible_chain@10"
parameters = {{ m_o = {m_o}, k_o = 10.0, m_h = 1.0 }}
start = {{ F = 0.5 }}
"""


def test_scenario_uses_the_variant(tmp_path, capsys, chain_fmus):
    """`cosim check` resolves fmu = "flexible_chain@10" through cosim.build.builtin_fmu and lists
    the variant's variables; a run follows the momentum theorem; a bad parameter fails the run
    naming the plant and the parameter."""
    path = write(tmp_path, SCENARIO.format(m_o=3.0))
    assert main(["check", str(path)]) == 0
    out = capsys.readouterr().out
    assert "flexible_chain_n10.fmu" in out and "'x[10]'" in out and "'xo'" in out
    assert main(["orchestrate", str(path), "--out", str(tmp_path / "run"), "--quiet"]) == 0
    res = results(tmp_path / "run")
    key = next(k for k in res if k.endswith("xh"))
    t = res[next(k for k in res if k in ("time", "t"))]
    centre = (res[key] + 0.3 * sum(res[key.replace("xh", f"x[{i}]")] for i in range(1, 11))) / 4.0
    np.testing.assert_allclose(centre, 0.5 * 0.5 / 4.0 * t**2, atol=1e-9)
    capsys.readouterr()
    bad = write(tmp_path, SCENARIO.format(m_o=-3.0), "bad.toml")
    code = main(["orchestrate", str(bad), "--out", str(tmp_path / "bad"), "--quiet"])
    err = capsys.readouterr().err
    # the FMU refuses the parameter at initialization: bad input, exit 2
    assert code == 2 and "plant[obj]" in err and "m_o = -3 kg (object mass) must be > 0" in err, err
