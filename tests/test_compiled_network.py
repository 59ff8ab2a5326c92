"""The compiled loop with controllers: the shipped coupling laws and constant-delay links
in C give the same result bytes and link statistics as the Python loop; whatever it does
not compile falls back to the Python loop with the reason in run.json."""

from __future__ import annotations

import ctypes
import shutil

import pyarrow.parquet as pq
import pytest

from cosim import kernel
from cosim.run import run_scenario
from scenario_tools import write

HEAD = """
[simulation]
stop_time = {stop}
step = 0.001
engine = "{engine}"

[network]
initial_history = "{history}"
"""

LAW = """
[agents.controller]
plugin = "{law}"
parameters = {params}

[agents.graph]
topology = "{topology}"
delay = {delay}
"""

# scalar ports: phase oscillators (θ → u)
OSC = HEAD + """
[agents]
n = 4
output = "theta"
input = "u"

[agents.plant]
fmu = "phase_oscillator"
parameters = {{ omega = [1.0, -0.7, 0.3, 0.45] }}
start = {{ theta = [0.1, 1.3, -0.8, 2.9] }}
""" + LAW + "weight = 0.8\n"

# vector ports: two-link arms (joint velocities → torques)
ARM = HEAD + """
[agents]
n = 3
output = {output}
input = ["tau1", "tau2"]

[agents.plant]
fmu = "arm2"
parameters = {{ d1 = 1.0, d2 = 1.0, m1 = [1.0, 1.5, 1.2] }}
start = {{ q1 = [-1.2, -1.9, 0.3], q2 = [0.4, -0.3, 0.1], dq1 = [0.5, 0.0, -0.4], dq2 = [0.0, -0.5, 0.2] }}
""" + LAW

LAWS = {
    "kuramoto": ("kuramoto", "{ K = 2.5 }"),
    "output_sync": ("output_sync", "{ K = 1.5 }"),
    "output_sync_anti_table": ("output_sync", "{ sigma = -1, K = { t = [0.0, 0.03, 0.07], value = [1.0, 3.0, 0.5] } }"),
    "output_sync_linear_table": ("output_sync", '{ K = { t = [0.01, 0.03, 0.07], value = [1.0, 3.0, 0.5], '
                                 'interp = "linear" } }'),
    "nonlinear_linear": ("nonlinear_sync", '{ chi = "linear", K = 1.2 }'),
    "nonlinear_sin": ("nonlinear_sync", '{ chi = "sin", K = 2.0, a = 1.7 }'),
    "nonlinear_saturation": ("nonlinear_sync", '{ chi = "saturation", K = 2.0, limit = 0.6 }'),
    "nonlinear_spring_z0": ("nonlinear_sync", '{ chi = "spring_damper", K = 2.0, B = 0.3, z0 = 0.1 }'),
    "nonlinear_spring_x0": ("nonlinear_sync", '{ chi = "spring_damper", K = 3.0, B = 0.1, '
                            'x0 = { "1" = 0.5, "2" = -1.0, "3" = 0.25, "4" = 2.0 } }'),
}
# (topology, initial history, delay): every history, delays 0, one step and many steps,
# ring and complete graph
CASES = [("ring", "hold_initial", 0.0), ("complete", "zero", 0.001), ("ring", "none", 0.02),
         ("complete", "hold_initial", 0.013)]


def both_engines(tmp_path, text: str, **fmt):
    """Run the scenario with the Python loop and the compiled loop: (python, compiled)."""
    outs = []
    tmp_path.mkdir(parents=True, exist_ok=True)
    for engine in ("python", "compiled"):
        path = write(tmp_path, text.format(engine=engine, **fmt), f"{engine}.toml")
        outs.append(run_scenario(path, tmp_path / engine, plots=False))
    return outs


def assert_same(py, cc, status="complete"):
    assert py.status == cc.status == status, (py.run["error"], cc.run["error"])
    assert cc.run["engine"] == "compiled" and py.run["engine"] == "python"
    assert (py.out_dir / "results.parquet").read_bytes() == (cc.out_dir / "results.parquet").read_bytes()
    assert py.run["links"] == cc.run["links"]
    assert py.run["ticks_done"] == cc.run["ticks_done"]           # what "simulated" reports
    # the Python loop steps the shipped laws as a batch, whose message also names the batch
    pe, ce = py.run["error"] or {}, cc.run["error"] or {}
    assert {k: v for k, v in pe.items() if k != "message"} == {k: v for k, v in ce.items() if k != "message"}
    assert pe.get("message", "").startswith(ce.get("message", ""))


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c[0]}-{c[1]}-{c[2]}")
@pytest.mark.parametrize("name", list(LAWS))
def test_scalar_law_same_bytes_as_python_loop(tmp_path, name, case):
    law, params = LAWS[name]
    topology, history, delay = case
    py, cc = both_engines(tmp_path, OSC, stop=0.1, law=law, params=params, topology=topology,
                          history=history, delay=delay)
    assert_same(py, cc)
    links = cc.run["links"]
    assert sum(s["delivered"] for s in links.values()) > 0
    if delay:       # every edge delivers after `delay` and every message sent is counted
        edge = next(s for k, s in links.items() if "nbr" in k)
        assert edge["max_delivery_delay_s"] == pytest.approx(delay)
        assert edge["sent"] == 101 and edge["delivered"] == 101 - round(delay / 0.001)


SPRING = HEAD + """
[agents]
n = 3
output = ["q", "dq"]
input = "tau"

[agents.plant]
fmu = "point_mass"
parameters = {{ m = [1.0, 2.0, 0.5] }}
start = {{ q = [1.0, -1.0, 0.3], dq = [0.0, 0.4, -0.2] }}

[agents.controller]
plugin = "spring_damper"
parameters = {{ K = 3.0, B = 0.5 }}

[agents.graph]
topology = "{topology}"
delay = {delay}
"""


TRACKING = SPRING.replace('plugin = "spring_damper"\nparameters = {{ K = 3.0, B = 0.5 }}',
                          'plugin = "delayed_tracking"\nparameters = {{ m = [1.0, 2.0, 0.5], lam = 1.5, '
                          'K = 2.0, sampling = "{sampling}" }}')


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c[0]}-{c[1]}-{c[2]}")
def test_spring_damper_same_bytes_as_python_loop(tmp_path, case):
    topology, history, delay = case
    assert_same(*both_engines(tmp_path, SPRING, stop=0.1, topology=topology, history=history, delay=delay))


@pytest.mark.parametrize("sampling", ["exact", "continuous"])
@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c[0]}-{c[1]}-{c[2]}")
def test_delayed_tracking_same_bytes_as_python_loop(tmp_path, case, sampling):
    topology, history, delay = case
    assert TRACKING != SPRING
    assert_same(*both_engines(tmp_path, TRACKING, stop=0.1, topology=topology, history=history, delay=delay,
                              sampling=sampling))


@pytest.mark.parametrize("law,params,output", [
    ("kuramoto", "{ K = 2.0 }", '["dq1", "dq2"]'),
    ("output_sync", "{ K = 5.0 }", '["dq1", "dq2"]'),
    ("nonlinear_sync", '{ chi = "sin", K = 3.0 }', '["dq1", "dq2"]'),
    ("spring_damper", "{ K = 4.0, B = 1.0 }", '["q1", "q2", "dq1", "dq2"]'),
])
def test_vector_ports_same_bytes_as_python_loop(tmp_path, law, params, output):
    for i, (topology, history, delay) in enumerate([("complete", "none", 0.005), ("ring", "zero", 0.0)]):
        py, cc = both_engines(tmp_path / str(i), ARM, stop=0.1, law=law, params=params, output=output,
                              topology=topology, history=history, delay=delay)
        assert_same(py, cc)


# explicit controllers: a controller period of 3 steps, delays on both sides of the
# controllers, weights, recorded controller outputs among plant columns
EXPLICIT = """
[simulation]
stop_time = 0.2
step = 0.001
engine = "{engine}"

[[plant]]
name = "a"
fmu = "phase_oscillator"
parameters = {{ omega = 1.0 }}
start = {{ theta = 0.5 }}
[[plant]]
name = "b"
fmu = "phase_oscillator"
parameters = {{ omega = -0.5 }}

[[controller]]
name = "ka"
plugin = "output_sync"
period = 0.003
parameters = {{ K = 2.0 }}
[[controller]]
name = "kb"
plugin = "kuramoto"
parameters = {{ K = 1.0, N = 3 }}

[[connection]]
from = "a.theta"
to = "ka.y"
[[connection]]
from = "b.theta"
to = "ka.nbr"
delay = 0.004
weight = 0.25
initial_history = "zero"
[[connection]]
from = "ka.u"
to = "a.u"
delay = 0.007
initial_history = "none"
[[connection]]
from = "b.theta"
to = "kb.y"
delay = 0.002
[[connection]]
from = "a.theta"
to = "kb.nbr"
delay = 0.01
[[connection]]
from = "kb.u"
to = "b.u"
delay = 0.001
"""


def test_controller_periods_and_controller_to_plant_delays(tmp_path):
    py, cc = both_engines(tmp_path, EXPLICIT)
    assert_same(py, cc)
    cols = pq.read_table(cc.out_dir / "results.parquet").column_names
    assert cols.index("ka.u") > cols.index("a.theta") and "kb.u" in cols
    links = cc.run["links"]
    assert links["ka.u->a.u"]["sent"] == 67          # ticks 0, 3, …, 198
    assert links["ka.u->a.u"]["max_delivery_delay_s"] == pytest.approx(0.007)


def test_swapped_terms_in_c_change_the_bytes(tmp_path, monkeypatch):
    """The byte test can fail: the kernel with the Kuramoto difference reversed differs."""
    src = kernel._SRC.read_text()
    bad = src.replace("acc += w * sin(yj - y[e]);", "acc += w * sin(y[e] - yj);")
    assert bad != src
    (tmp_path / "_kernel.c").write_text(bad)
    monkeypatch.setattr(kernel, "_SRC", tmp_path / "_kernel.c")
    monkeypatch.setattr(kernel, "_lib", None)
    monkeypatch.setenv("COSIM_KERNEL_CACHE", str(tmp_path / "cache"))
    py, cc = both_engines(tmp_path, OSC, stop=0.02, law="kuramoto", params="{ K = 2.5 }",
                          topology="ring", history="hold_initial", delay=0.0)
    assert cc.run["engine"] == "compiled"
    assert (py.out_dir / "results.parquet").read_bytes() != (cc.out_dir / "results.parquet").read_bytes()


NAN_GAIN = OSC.replace("stop_time = {stop}", "stop_time = 0.1\nrecord_every = 2")


def test_a_law_that_overflows_fails_the_same_way_with_the_rows_kept(tmp_path):
    params = "{ K = { t = [0.0, 0.051], value = [1.0, 1e308] } }"
    py, cc = both_engines(tmp_path, NAN_GAIN, law="output_sync", params=params, topology="complete",
                          history="hold_initial", delay=0.002)
    assert_same(py, cc, status="failed")
    err = cc.run["error"]
    assert err["message"].startswith("controller 'c1' output 'u' is [") and "not finite" in err["message"]
    assert err["time"] == pytest.approx(0.051)
    assert pq.read_table(cc.out_dir / "results.parquet").num_rows == 26      # t = 0, 0.002, …, 0.05


def test_a_plant_that_overflows_fails_the_same_way(tmp_path):
    text = OSC.replace("omega = [1.0, -0.7, 0.3, 0.45]", "omega = [1.0, 1.7e308, 0.3, 0.45]")
    py, cc = both_engines(tmp_path, text, stop=2.0, law="kuramoto", params="{ K = 1.0 }",
                          topology="ring", history="zero", delay=0.003)
    assert_same(py, cc, status="failed")
    assert cc.run["error"]["message"].startswith("plant 'p2'")
    assert "fmi2DoStep returned error at t = 0 s" in cc.run["error"]["message"]


PYTHON_LAWS = [      # stepped in Python from inside the compiled loop, per agent or as a batch
    ("nonlinear_sync", '{ chi = "tanh", K = 1.5 }', "true"),           # numpy's tanh: not in C
    ("nonlinear_sync", '{ chi = "cubic", K = 0.7 }', "false"),
    ("plugins_for_tests:FaultySync", "{ K = 1.0 }", "true"),            # a user's plug-in
    ("plugins_for_tests:FaultySync", "{ K = 1.0 }", "false"),
]


@pytest.mark.parametrize("history,delay", [("none", 0.013), ("hold_initial", 0.0), ("zero", 0.001)])
@pytest.mark.parametrize("law,params,batch", PYTHON_LAWS)
def test_python_plugins_step_inside_the_compiled_loop_with_the_same_bytes(tmp_path, law, params, batch,
                                                                          history, delay):
    text = OSC + "\n"
    text = text.replace("[agents.graph]", f"batch = {batch}\n\n[agents.graph]")
    py, cc = both_engines(tmp_path, text, stop=0.1, law=law, params=params, topology="complete",
                          history=history, delay=delay)
    assert_same(py, cc)
    assert cc.run["engine_reason"] is None
    assert ("batch" in cc.run["controllers"]["c1"]) == (batch == "true" and law == "nonlinear_sync")


def test_a_python_plugin_that_raises_inside_the_compiled_loop_fails_naming_it(tmp_path):
    text = OSC.replace("stop_time = {stop}", "stop_time = 0.1\nrecord_every = 2")
    params = '{ K = 1.0, at = 0.051, mode = "raise" }'
    py, cc = both_engines(tmp_path, text, law="plugins_for_tests:FaultySync", params=params,
                          topology="ring", history="hold_initial", delay=0.002)
    assert_same(py, cc, status="failed")
    assert cc.run["error"]["component"] == "c1" and "raised at t = 0.051 s" in cc.run["error"]["message"]
    assert pq.read_table(cc.out_dir / "results.parquet").num_rows == 26      # t = 0, 0.002, …, 0.05


def test_structures_are_checked_against_the_c_side(monkeypatch):
    lib = kernel.load_library()
    assert kernel.layout_mismatch(lib) is None

    class KLink(ctypes.Structure):      # dst_kind wider than the C side's: dst moves
        _fields_ = [(n, ctypes.c_longlong if n == "dst_kind" else t) for n, t in kernel.KLink._fields_]
    shared = tuple(KLink if s is kernel.KLink else s for s in kernel.SHARED)
    why = kernel.layout_mismatch(lib, shared)
    assert why is not None and why.startswith("KLink.")
    monkeypatch.setattr(kernel, "SHARED", shared)
    monkeypatch.setattr(kernel, "_lib", None)
    from cosim.errors import BadInput
    with pytest.raises(BadInput, match="does not match cosim.kernel: KLink"):
        kernel.load_library()


def test_no_compiler_and_an_empty_cache_run_in_python(tmp_path, monkeypatch):
    text = OSC.format(engine="auto", stop=0.01, law="kuramoto", params="{ K = 1.0 }",
                      topology="ring", history="hold_initial", delay=0.002)
    run_scenario(write(tmp_path, text), tmp_path / "cc", plots=False)   # FMUs built with a compiler
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path / "empty-bin"))
    monkeypatch.setenv("COSIM_KERNEL_CACHE", str(tmp_path / "empty-cache"))
    monkeypatch.setattr(kernel, "_lib", None)
    assert shutil.which("cc") is None and shutil.which("gcc") is None and shutil.which("clang") is None
    res = run_scenario(write(tmp_path, text), tmp_path / "nocc", plots=False)
    assert res.status == "complete"
    assert res.run["engine"] == "python" and "no C compiler" in res.run["engine_reason"]
    assert (tmp_path / "nocc" / "results.parquet").read_bytes() == \
        (tmp_path / "cc" / "results.parquet").read_bytes()


def test_cache_key_names_compiler_flags_and_machine(tmp_path, monkeypatch):
    import platform
    monkeypatch.setenv("COSIM_KERNEL_CACHE", str(tmp_path))
    cc = shutil.which("cc") or shutil.which("gcc")
    a = kernel._library_path(cc)
    assert a.name.endswith(f"_{platform.machine()}.so")
    monkeypatch.setattr(kernel, "CFLAGS", kernel.CFLAGS + ("-g",))
    assert kernel._library_path(cc) != a
