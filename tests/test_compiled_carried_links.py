"""Links the Python network carries from inside the compiled loop (random and time-varying
delays, loss, shared media, nodes, send triggers): plants and laws step in C, the network's
own objects move these links' messages at the master's points of the tick, so the result
bytes, link statistics, media and node statistics equal the Python loop's."""

from __future__ import annotations

import pathlib

import pytest

from cosim.run import run_scenario
from test_compiled_network import OSC, assert_same, both_engines

MODELS = {
    "jitter_preserve": 'delay = { model = "jitter", mean = 0.01, std = 0.004 }',
    "jitter_reorder": 'delay = { model = "jitter", mean = 0.01, std = 0.006, order = "reorder" }',
    "table": 'delay = { model = "table", t = [0.0, 0.05, 0.1], delay = [0.002, 0.02, 0.004] }',
    "function_reordering": 'delay = { model = "function", expr = "0.03 - 0.25*t" }',
    "half_step": "delay = 0.0015",
    "bernoulli": 'delay = 0.002\nloss = { model = "bernoulli", p = 0.3 }',
    "gilbert_elliott_jitter": 'delay = { model = "jitter", mean = 0.004, std = 0.002 }\n'
                              'loss = { model = "gilbert_elliott", p_gb = 0.1, p_bg = 0.3, loss_bad = 0.8 }',
    "can": 'delay = { model = "can", bus = "can0" }',
    "ethernet": 'delay = { model = "ethernet", bus = "eth0" }',
    "tdma": 'delay = { model = "tdma", bus = "tdma0" }',
    "wireless": 'delay = { model = "wireless", bus = "wlan0" }',
}
BUSES = """
[network.buses.can0]
bitrate = 125000
stuffing = "exact"
background = [{{ id = 5, period = 0.003, bytes = 8 }}]

[network.buses.eth0]
kind = "ethernet"
bitrate = 1000000

[network.buses.tdma0]
kind = "tdma"
bitrate = 1000000
slot = 0.0004
schedule = ["p1", "p2", "p3", "p4"]

[network.buses.wlan0]
kind = "wireless"
error_rate = 0.2
"""


@pytest.mark.parametrize("law,params", [("kuramoto", "{ K = 2.5 }"),
                                        ("nonlinear_sync", '{ chi = "tanh", K = 1.5 }')])
@pytest.mark.parametrize("history", ["hold_initial", "none"])
@pytest.mark.parametrize("model", list(MODELS))
def test_carried_links_give_the_python_loops_bytes(tmp_path, model, history, law, params):
    text = OSC.replace("step = 0.001", "step = 0.001\ntick = 0.0001\nseed = 7")
    text = text.replace("delay = {delay}", MODELS[model].replace("{", "{{").replace("}", "}}")) + BUSES
    py, cc = both_engines(tmp_path, text, stop=0.1, law=law, params=params, topology="ring",
                          history=history)
    assert_same(py, cc)
    assert cc.run["engine_reason"] is None
    assert py.run.get("buses") == cc.run.get("buses")
    links = cc.run["links"]
    assert sum(s["delivered"] for s in links.values()) > 0
    if model in ("bernoulli", "gilbert_elliott_jitter", "wireless"):
        assert sum(s["dropped"] for s in links.values()) > 0     # the loss model did act


NODE = """
simulation = {{ stop_time = 0.1, step = 0.001, tick = 0.0001, engine = "{engine}" }}
plant = [{{ name = "p1", fmu = "pendulum", start = {{ q = 1.0 }} }},
         {{ name = "p2", fmu = "pendulum", start = {{ q = 0.5 }} }}]
controller = [
  {{ name = "c1", plugin = "output_sync", parameters = {{ K = 2.0 }}, plant = "p1", sense = {{ y = "q" }}, actuate = {{ u = "u" }} }},
  {{ name = "c2", plugin = "plugins_for_tests:Gain", parameters = {{ k = -3.0 }}, plant = "p2", sense = {{ y = "q" }}, actuate = {{ u = "u" }} }},
]
connection = [{{ from = "p2.q", to = "c1.nbr", delay = 0.002, send = {{ on = "change", absolute = 0.02 }} }}]

[network.nodes.ecu]
policy = "fixed_priority"
tasks.c1 = {{ execution_time = 0.0003, priority = 1 }}
tasks.c2 = {{ execution_time = {c2_time}, priority = 2 }}
"""


@pytest.mark.parametrize("c2_time", ["0.0005", '{ model = "uniform", min = 0.0002, max = 0.0009 }'])
def test_node_and_send_trigger_inside_the_compiled_loop(tmp_path, c2_time):
    """Controllers on a node (their outputs leave when their jobs complete) and a plant link
    with an event trigger."""
    c2_time = c2_time.replace("{", "{{").replace("}", "}}")
    py, cc = both_engines(tmp_path, NODE.replace("{c2_time}", c2_time))
    assert_same(py, cc)
    assert py.run["nodes"] == cc.run["nodes"]
    trig = cc.run["links"]["p2.q->c1.nbr"]
    assert 0 < trig["sent"] < trig["sent"] + trig["suppressed"]


def test_a_failing_delay_function_fails_alike(tmp_path):
    """A delay expression that turns negative at t = 0.05 s (by rounding): the same error, the
    same rows, the same statistics of the ring links sent before the failing one."""
    text = OSC.replace("delay = {delay}", 'delay = {{ model = "function", expr = "0.01 - 0.2*t" }}')
    py, cc = both_engines(tmp_path, text, stop=0.1, law="kuramoto", params="{ K = 1.0 }",
                          topology="ring", history="zero")
    assert_same(py, cc, status="failed")
    assert "(function) delay at t = 0.05 s is -1.7" in cc.run["error"]["message"]


def test_the_tick_zero_messages_of_ring_links_are_not_delivered_twice(tmp_path):
    """A constant-delay ring link next to a carried one: the ring takes over its tick-0
    message, the network must not deliver it again (statistics equal)."""
    text = OSC.replace("delay = {delay}", "delay = 0.003") + """
[[connection]]
from = "p1.theta"
to = "c3.nbr"
delay = {{ model = "jitter", mean = 0.004, std = 0.001 }}
"""
    py, cc = both_engines(tmp_path, text, stop=0.05, law="kuramoto", params="{ K = 1.0 }",
                          topology="ring", history="hold_initial")
    assert_same(py, cc)
    links = cc.run["links"]
    assert links["p1.theta->c2.nbr"]["delivered"] == 48       # 51 sent at 0 … 50 ms, 3 in flight
    assert links["p1.theta->c3.nbr"]["delivered"] > 40


# -- scattering blocks and controller-to-controller links --------------------------------

SHIPPED = pathlib.Path(__file__).resolve().parents[1] / "scenarios"


@pytest.mark.parametrize("scenario,stop,extra", [
    ("chopra_spong/scattering_integrators.toml", 3.0, []),
    ("chopra_spong/scattering_integrators.toml", 3.0, ["agents.controller.parameters.chi=tanh"]),
    ("chopra_spong/scattering_path3.toml", 2.0, []),
    ("teleop/wave_jitter.toml", 0.5, []),      # wave variables between two controllers, jittered
    ("teleop/wave_loss.toml", 0.5, []),
])
def test_scattering_and_controller_links_give_the_python_loops_bytes(tmp_path, scenario, stop, extra):
    """The wave transforms of a scattering block step in Python from inside the compiled
    loop; the teleoperators' wave variables cross controller-to-controller links."""
    runs = [run_scenario(SHIPPED / scenario, tmp_path / engine, plots=False,
                         overrides=[f"simulation.engine={engine}", f"simulation.stop_time={stop}", *extra])
            for engine in ("python", "compiled")]
    assert_same(*runs)
    if scenario.startswith("teleop"):
        ctrls = set(runs[1].run["controllers"])
        c2c = [n for n in runs[1].run["links"] if {n.split("->")[0].split(".")[0], n.split("->")[1].split(".")[0]} <= ctrls]
        assert c2c and all(runs[1].run["links"][n]["delivered"] > 0 for n in c2c)


RUNAWAY = """
simulation = {{ stop_time = 20.0, step = 0.01, engine = "{engine}" }}
plant = [{{ name = "p1", fmu = "pendulum", start = {{ q = 1.0 }} }},
         {{ name = "runaway", fmu = "point_mass", parameters = {{ m = 1e-4 }}, start = {{ q = 1.0 }} }}]
connection = [{{ from = "runaway.q", to = "runaway.tau" }}, {{ from = "p1.q", to = "p1.u", delay = {delay} }}]
"""


@pytest.mark.parametrize("delay", ["0.02", "0.0", '{{ model = "jitter", mean = 0.02, std = 0.01 }}'])
def test_a_plant_that_overflows_after_another_sent_fails_alike(tmp_path, delay):
    """q̈ = q/m overflows at t = 4.32 s in the second plant: the Python loop has sent the
    first plant's message of that tick by then, and so must the compiled loop count it."""
    py, cc = both_engines(tmp_path, RUNAWAY.replace("{delay}", delay))
    assert_same(py, cc, status="failed")
    assert cc.run["error"]["component"] == "runaway" and cc.run["ticks_done"] == 431
    assert cc.run["links"]["p1.q->p1.u"]["sent"] == 433
