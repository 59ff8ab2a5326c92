"""The batch API (cosim.batch): one vectorized plug-in call per tick for all agents of an
[agents] block. The shipped laws' `step_batch` must give results.parquet byte for byte
equal to their per-agent `step` (`agents.controller.batch = false`), on scalar and vector
ports, ring and complete graphs, constant and jittered delays, every initial-history
convention and a switching schedule; the CSR inputs are checked against `Neighbours`
directly; a faulty batch plug-in fails the run naming the agent and the port."""

from __future__ import annotations

import textwrap

import numpy as np
import pytest

from cosim.batch import BatchLayout, batch_inputs, csr_sum, gather
from cosim.controller import Context
from cosim.controllers import Kuramoto
from cosim.controllers._common import nbr_sum
from cosim.run import run_scenario
from cosim.runtime import ControllerRuntime, Delivery, Slot

from scenario_tools import results, run_json

N = 4
PHASES = "[0.0, 0.7, -0.4, 1.1]"
# (plant table, output, input) of the plants the laws run on
PHASE = ('fmu = "phase_oscillator"\nparameters = { omega = [-1.0, -0.5, 0.5, 1.0] }\n'
         f'start = {{ theta = {PHASES} }}', '"theta"', '"u"')
MASS_V = ('fmu = "point_mass"\nstart = { q = 0.0, dq = [3.0, -4.0, -1.0, 2.0] }', '"dq"', '"tau"')
MASS_QV = ('fmu = "point_mass"\nparameters = { m = 2.0 }\nstart = { q = [1.0, -1.0, 0.5, 2.0], dq = 0.0 }',
           '["q", "dq"]', '"tau"')
ARM = ('fmu = "arm2"\nparameters = { g = 0.0 }\n'
       'start = { q1 = [0.3, -0.2, 0.9, 0.0], q2 = [0.1, 0.5, -0.3, 0.2], dq1 = [0.5, 0.0, -0.5, 1.0] }')
ARM_Q = (ARM, '["q1", "q2"]', '["tau1", "tau2"]')
ARM_DQ = (ARM, '["dq1", "dq2"]', '["tau1", "tau2"]')
ARM_QDQ = (ARM, '["q1", "q2", "dq1", "dq2"]', '["tau1", "tau2"]')

LAWS = {   # case → (plug-in, parameters, plant)
    "kuramoto": ("kuramoto", "{ K = 2.0 }", PHASE),
    "kuramoto-vector": ("kuramoto", "{ K = 0.5, N = 3 }", ARM_Q),
    "output_sync": ("output_sync", '{ K = { t = [0.0, 0.3], value = [1.0, 2.0] } }', MASS_V),
    "output_sync-vector": ("output_sync", "{ K = 0.7 }", ARM_DQ),
    "output_sync-anti": ("output_sync", "{ K = 0.5, sigma = -1 }", MASS_V),
    "nonlinear_sync-tanh": ("nonlinear_sync", '{ chi = "tanh", K = 1.5, a = 2.0 }', MASS_V),
    "nonlinear_sync-sin-vector": ("nonlinear_sync", '{ chi = "sin", K = 0.5 }', ARM_DQ),
    "nonlinear_sync-spring": ("nonlinear_sync",
                              '{ chi = "spring_damper", K = 1.0, B = 0.2, x0 = { "1" = 1.0, "2" = -1.0, '
                              '"3" = 0.5, "4" = 0.0 } }', MASS_V),
    "nonlinear_sync-spring-vector": ("nonlinear_sync", '{ chi = "spring_damper", K = 0.8, B = 0.1, z0 = 0.25 }',
                                     ARM_DQ),
    "spring_damper": ("spring_damper", "{ K = 1.0, B = 0.5 }", MASS_QV),
    "spring_damper-vector": ("spring_damper", "{ K = 0.6, B = 0.3 }", ARM_QDQ),
    "delayed_tracking": ("delayed_tracking", '{ model = "point_mass", m = 2.0, lam = 1.5, K = 1.0 }', MASS_QV),
    "delayed_tracking-continuous": ("delayed_tracking",
                                    '{ model = "point_mass", sampling = "continuous", K = 0.5 }', MASS_QV),
}

# (topology, delay, initial history): every law runs once per row
NETWORKS = [
    ("ring", "0.05", "none"),
    ("complete", '{ model = "jitter", mean = 0.04, std = 0.02 }', "hold_initial"),
    ("complete", "0.03", "zero"),
]


def scenario(tmp_path, plugin, params, plant, topology, delay, history, extra="", name="s.toml"):
    table, output, inp = plant
    text = f"""
    [simulation]
    stop_time = 0.5
    step = 0.01
    seed = 3
    [network]
    initial_history = "{history}"
    [agents]
    n = {N}
    output = {output}
    input = {inp}
    [agents.plant]
    {{plant}}
    [agents.controller]
    plugin = "{plugin}"
    parameters = {params}
    [agents.graph]
    topology = "{topology}"
    delay = {delay}
    {extra}
    """
    path = tmp_path / name
    path.write_text(textwrap.dedent(text).replace("{plant}", table))
    return path


PYTHON_LOOP = ['simulation.engine="python"']     # the compiled loop would run these laws itself


def both(tmp_path, path):
    """(batch run folder, per-agent run folder) of one scenario, in the Python loop."""
    a = run_scenario(path, tmp_path / "batch", PYTHON_LOOP, plots=False)
    b = run_scenario(path, tmp_path / "per_agent", PYTHON_LOOP + ["agents.controller.batch=false"], plots=False)
    assert a.status == b.status == "complete", (a.run["error"], b.run["error"])
    assert a.run["controllers"]["c1"]["batch"] == "c1…c4"
    assert "batch" not in b.run["controllers"]["c1"]
    return a.out_dir, b.out_dir


@pytest.mark.parametrize("net", NETWORKS, ids=[f"{t}-{h}" for t, _, h in NETWORKS])
@pytest.mark.parametrize("case", LAWS)
def test_batch_results_equal_per_agent_bytes(tmp_path, case, net):
    plugin, params, plant = LAWS[case]
    a, b = both(tmp_path, scenario(tmp_path, plugin, params, plant, *net))
    assert (a / "results.parquet").read_bytes() == (b / "results.parquet").read_bytes()
    cols = results(a)
    u = cols["c1.u"] if "c1.u" in cols else cols["c1.u[0]"]
    assert np.abs(u[1:]).max() > 1e-3            # the coupling did act


def test_batch_outputs_of_the_laws_match(tmp_path):
    """Vc of the spring-damper χ and r, ubar, Vr of delayed_tracking are recorded and
    equal. Vc is 0 until the edges deliver (history "none", delay 0.05 s), then the initial
    stretches x0[j] − x0[1] = −2 and −1 of agent 1's ring edges give ½ K (4 + 1)."""
    plugin, params, plant = LAWS["nonlinear_sync-spring"]
    a, b = both(tmp_path, scenario(tmp_path, plugin, params, plant, *NETWORKS[0]))
    ra, rb = results(a), results(b)
    vc = ra["c1.Vc"]
    assert vc[:5].tolist() == [0.0] * 5 and vc[5] == pytest.approx(2.5, rel=1e-15)
    for c in ra:
        np.testing.assert_array_equal(ra[c], rb[c])
    plugin, params, plant = LAWS["delayed_tracking"]
    a, b = both(tmp_path / "dt", scenario(tmp_path, plugin, params, plant, *NETWORKS[0], name="dt.toml"))
    ra, rb = results(a), results(b)
    for c in ("c2.r", "c2.ubar", "c2.Vr", "c2.u"):
        np.testing.assert_array_equal(ra[c], rb[c])
    # r = dq + λ q and Vr = ½ m r², from the recorded plant outputs of the previous row
    np.testing.assert_allclose(ra["c2.r"], ra["p2.dq"] + 1.5 * ra["p2.q"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(ra["c2.Vr"], 0.5 * 2.0 * ra["c2.r"] ** 2, rtol=1e-14)


def test_batch_equal_under_a_switching_schedule(tmp_path):
    """Links switched off are absent from the CSR rows, as from `Neighbours`."""
    plugin, params, plant = LAWS["nonlinear_sync-spring"]
    extra = 'schedule = [{ edges = [[1, 2], [2, 3]], dwell = 0.1 }, { edges = [[3, 4], [4, 1], [1, 3]], dwell = 0.15 }]'
    path = scenario(tmp_path, plugin, params, plant, "edges", "0.02", "none", extra)
    a, b = both(tmp_path, path)
    assert (a / "results.parquet").read_bytes() == (b / "results.parquet").read_bytes()


# -- the data structure ------------------------------------------------------------------

def _runtimes(n_nbr=(2, 3, 0), size=1):
    rts = []
    for a, k in enumerate(n_nbr):
        slots = [Slot("y", size, f"p{a + 1}")] + [
            Slot("nbr", size, f"p{(a + j + 1) % len(n_nbr) + 1}", 0.5 + j, {"edge": (j, a)}) for j in range(k)]
        ctx = Context(name=f"c{a + 1}", step=0.01, start_time=0.0, seed=0, plant=f"p{a + 1}",
                      agent=a + 1, n_agents=len(n_nbr))
        rts.append(ControllerRuntime(f"c{a + 1}", Kuramoto, {"K": 1.0, "N": 0}, slots, ctx, (),
                                     {"y": size, "nbr": size, "u": size}))
    return rts


def test_csr_rows_hold_what_neighbours_hold():
    rts = _runtimes(size=2)
    rng = np.random.default_rng(1)
    deliveries = []
    for rt in rts:
        vals = [rng.normal(size=2) for _ in rt.slots]
        vals[-1] = None if len(vals) > 2 else vals[-1]          # agent 1, 2: last slot not yet delivered
        active = [True] * len(vals)
        if len(vals) == 4:
            active[1] = False                                      # agent 2: first link switched off
        deliveries.append(Delivery(vals, active))
    layout = BatchLayout(rts, ["p1", "p2", "p3"])
    inputs = batch_inputs(layout, gather(layout, [v for d in deliveries for v in d.values],
                                         [x for d in deliveries for x in d.active]))
    nbr, y = inputs["nbr"], inputs["y"]
    assert nbr.ptr.tolist() == [0, 1, 2, 2]
    assert nbr.values.shape == (2, 2) and y.values.shape == (3, 2) and y.present.all()
    for a, (rt, d) in enumerate(zip(rts, deliveries)):
        ref = rt.assemble(d)["nbr"]
        sl = slice(nbr.ptr[a], nbr.ptr[a + 1])
        np.testing.assert_array_equal(nbr.values[sl].reshape(ref.values.shape), ref.values)
        np.testing.assert_array_equal(nbr.weights[sl], ref.weights)
        assert [nbr.meta[e] for e in nbr.edge[sl]] == list(ref.meta)
        assert [f"p{s + 1}" for s in nbr.source[sl]] == list(ref.sources)
        np.testing.assert_array_equal(y.values[a], d.values[0])
    vals, w, mask = nbr.dense()
    assert mask.sum() == 2 and mask[0, 1] and mask[1, 0]          # agent 1 from p2, agent 2 from p1
    assert w[1, 0] == 1.5 and np.array_equal(vals[0, 1], nbr.values[0])


def test_csr_sum_is_sequential_in_slot_order():
    """Not numpy's pairwise sum: 1e16 + 1 − 1e16 … in slot order gives what nbr_sum gives."""
    terms = np.array([1e16, 1.0, -1e16, 1.0, 3.0, 1e-3, 2.0])
    ptr = np.array([0, 4, 4, 7])
    got = csr_sum(terms, ptr)
    assert got.tolist() == [nbr_sum(terms[0:4]), 0.0, nbr_sum(terms[4:7])]
    assert got[0] == 1.0                      # ((1e16 + 1) − 1e16) + 1: the first 1 is lost


# -- bad input ---------------------------------------------------------------------------

FAULTY = '''
import numpy as np
from cosim.controller import Controller, Port

class _Base(Controller):
    inputs = {"y": Port("own"), "nbr": Port("neighbours", multi=True)}
    outputs = {"u": Port("input")}
    parameters = {}
    batch = True
    def step(self, t, inputs):
        return {"u": 0.0}

class WrongShape(_Base):
    def step_batch(self, t, inputs):
        return {"u": np.zeros(len(inputs["y"].values) - 1)}

class NotFinite(_Base):
    def step_batch(self, t, inputs):
        u = np.zeros(len(inputs["y"].values))
        if t >= 0.1:
            u[2] = np.nan
        return {"u": u}

class Missing(_Base):
    def step_batch(self, t, inputs):
        return {"v": np.zeros(len(inputs["y"].values))}

class RaisesInSetup(_Base):
    def setup(self, context):
        raise ValueError(f"no batch of {context.n_agents} for me")

class Raises(_Base):
    def step_batch(self, t, inputs):
        if t >= 0.1:
            raise RuntimeError("boom")
        return {"u": np.zeros(len(inputs["y"].values))}
'''


@pytest.mark.parametrize("cls, where, words", [
    ("WrongShape", "c1", ["'u'", "shape (3,)", "(4, 1)", "c1…c4"]),
    ("NotFinite", "c3", ["controller 'c3'", "'u'", "not finite"]),
    ("Missing", "c1", ["'u'", "did not return", "c1…c4"]),
    ("Raises", "c1", ["c1…c4", "boom", "batch of Raises"]),
    ("RaisesInSetup", "c1", ["c1…c4", "raised in setup", "no batch of 4"]),
])
def test_a_faulty_batch_plugin_fails_naming_it(tmp_path, cls, where, words):
    (tmp_path / "batch_faults.py").write_text(FAULTY)
    path = scenario(tmp_path, f"batch_faults:{cls}", "{}", MASS_V, "ring", "0.0", "hold_initial")
    res = run_scenario(path, tmp_path / "out", plots=False)
    err = res.run["error"]
    assert res.status == "failed" and err["component"] == where, err
    for w in words:
        assert w in err["message"], err["message"]
    late = cls in ("NotFinite", "Raises")
    assert res.run["rows"] == (10 if late else 0)      # rows up to t = 0.09 kept
    if late:
        assert results(res.out_dir)["time"][-1] == pytest.approx(0.09)
    assert run_json(res.out_dir)["status"] == "failed"


def test_the_batch_context_lists_its_agents():
    """A batch instance's context lists its agents in row order."""
    from cosim.batch import batch_context
    ctx = batch_context(_runtimes())
    assert (ctx.name, ctx.agent, ctx.agents, ctx.controllers, ctx.plants) == \
        ("c1…c3", None, (1, 2, 3), ("c1", "c2", "c3"), ("p1", "p2", "p3"))


def test_a_batch_steps_like_its_agents_from_deliveries():
    """The host contract path (a `Delivery` per member): one `step_batch` call gives each
    agent exactly its per-agent `step` outputs, with absent and switched-off entries."""
    from cosim.batch import BatchGroup, batch_context
    from cosim.host import BatchMemberHost
    rts, solo = _runtimes(size=2), _runtimes(size=2)
    group = BatchGroup(rts, batch_context(rts))
    hosts = [BatchMemberHost(group, k) for k in range(len(rts))]
    for h, rt in zip(hosts, solo):
        h.start()
        rt.setup()
    rng = np.random.default_rng(7)
    for tick in range(5):
        ds = []
        for rt in rts:
            vals = [rng.normal(size=2) if rng.random() > 0.3 or i == 0 else None for i in range(len(rt.slots))]
            ds.append(Delivery(vals, [i == 0 or rng.random() > 0.2 for i in range(len(vals))]))
        for h, d in zip(hosts, ds):
            h.submit(tick, 0.01 * tick, d)
        for h, rt, d in zip(hosts, solo, ds):
            np.testing.assert_array_equal(h.collect()["u"], rt.step(0.01 * tick, d)["u"])


def test_the_batch_key_is_checked(tmp_path, capsys):
    from cosim.cli import main
    plugin, params, plant = LAWS["kuramoto"]
    path = scenario(tmp_path, plugin, params, plant, *NETWORKS[0])
    assert main(["check", str(path), "--set", "agents.controller.batch=false"]) == 0
    capsys.readouterr()
    assert main(["check", str(path), "--set", "agents.controller.batch=maybe"]) == 2
    assert "agents.controller.batch" in capsys.readouterr().err


def test_a_law_the_compiled_loop_runs_is_not_batched(tmp_path):
    """Batching is for the Python loop: where the compiled loop can run the law itself it
    does (faster still), with the same bytes as the Python batch."""
    path = scenario(tmp_path, *LAWS["kuramoto"], *NETWORKS[0])
    comp = run_scenario(path, tmp_path / "compiled", plots=False)
    batch = run_scenario(path, tmp_path / "batch", PYTHON_LOOP, plots=False)
    assert comp.run["engine"] == "compiled" and "batch" not in comp.run["controllers"]["c1"]
    assert batch.run["engine"] == "python" and batch.run["controllers"]["c1"]["batch"] == "c1…c4"
    assert (comp.out_dir / "results.parquet").read_bytes() == (batch.out_dir / "results.parquet").read_bytes()
