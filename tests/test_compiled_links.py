"""Lossy, random, time-varying and switching links inside the compiled loop: the same
result bytes, link statistics and errors as the Python loop, across chunk boundaries;
and the vectorized draws of the link models are the scalar ones."""

from __future__ import annotations

import copy

import numpy as np
import pyarrow.parquet as pq
import pytest

from cosim import kernel
from cosim.link import (BernoulliLoss, FunctionOfTimeDelay, GilbertElliottLoss, JitterDelay,
                        ceil_ticks)
from cosim.ticks import NEVER, Clock
from test_compiled_network import EXPLICIT as EXPLICIT_BASE
from test_compiled_network import OSC, assert_same, both_engines

# several chunks per run: the compiled loop runs flush_rows steps per chunk
CHUNKED = OSC.replace("stop_time = {stop}", "stop_time = {stop}\nflush_rows = {flush}\nseed = 7")

DELAYS = {
    "jitter_preserve": '{ model = "jitter", mean = 0.004, std = 0.002, order = "preserve" }',
    "jitter_reorder": '{ model = "jitter", mean = 0.004, std = 0.003, max = 0.009, order = "reorder" }',
    # d' = -2 until t = 0.015: later messages overtake earlier ones; fractions of a step
    "function_shrinking": '{ model = "function", expr = "max(0.0, 0.0305 - 2 * t) + 0.0004" }',
    "table": '{ model = "table", t = [0.0, 0.02, 0.05], delay = [0.0105, 0.0012, 0.006] }',
    "constant": "0.003",
}
LOSSES = {
    "none": None,
    "bernoulli": '{ model = "bernoulli", p = 0.3 }',
    "gilbert_elliott": '{ model = "gilbert_elliott", p_gb = 0.2, p_bg = 0.4, loss_good = 0.05, loss_bad = 0.9 }',
}
CASES = [  # (delay, loss, history, law)
    ("jitter_preserve", "none", "hold_initial", "kuramoto"),
    ("jitter_reorder", "none", "none", "kuramoto"),
    ("jitter_reorder", "none", "zero", "output_sync"),
    ("function_shrinking", "none", "none", "output_sync"),
    ("function_shrinking", "none", "hold_initial", "kuramoto"),
    ("table", "none", "zero", "kuramoto"),
    ("constant", "bernoulli", "none", "kuramoto"),
    ("constant", "gilbert_elliott", "hold_initial", "output_sync"),
    ("jitter_preserve", "bernoulli", "zero", "output_sync"),
    ("jitter_reorder", "gilbert_elliott", "none", "kuramoto"),
    ("function_shrinking", "bernoulli", "hold_initial", "nonlinear_sync"),
]
PARAMS = {"kuramoto": "{ K = 2.5 }", "output_sync": "{ K = 1.5 }",
          "nonlinear_sync": '{ chi = "sin", K = 2.0, a = 1.7 }',
          "plugins_for_tests:FaultySync": "{ K = 1.0 }"}


def graph(text: str, loss: str | None) -> str:
    if loss is None:
        return text
    loss = loss.replace("{", "{{").replace("}", "}}")          # the text is formatted after
    return text.replace("[agents.graph]", f"[agents.graph]\nloss = {loss}")


def run_both(tmp_path, delay, loss=None, history="hold_initial", law="kuramoto", stop=0.08, flush=7,
             topology="complete", text=CHUNKED):
    return both_engines(tmp_path, graph(text, loss), stop=stop, flush=flush, law=law, params=PARAMS[law],
                        topology=topology, history=history, delay=delay)


@pytest.mark.parametrize("case", CASES, ids=lambda c: "-".join(c))
def test_scheduled_links_same_bytes_and_statistics_as_python_loop(tmp_path, case):
    delay, loss, history, law = case
    py, cc = run_both(tmp_path, DELAYS[delay], LOSSES[loss], history, law)
    assert_same(py, cc)
    assert cc.run["engine_reason"] is None
    edges = [s for k, s in cc.run["links"].items() if "nbr" in k]
    assert all(s["sent"] == 81 for s in edges)                     # ticks 0 … 80
    if loss != "none":
        assert sum(s["dropped"] for s in edges) > 0
    if delay != "constant":                                        # the delays do vary
        assert all(s["max_delivery_delay_s"] > s["mean_delivery_delay_s"] for s in edges)


@pytest.mark.parametrize("flush", [1, 3, 10000])
def test_chunk_boundaries_do_not_change_the_bytes(tmp_path, flush):
    py, cc = run_both(tmp_path, DELAYS["jitter_reorder"], LOSSES["gilbert_elliott"], "none", flush=flush)
    assert_same(py, cc)


def test_off_by_one_in_the_due_step_changes_the_bytes(tmp_path, monkeypatch):
    """The byte test can fail: arrivals a step late in the compiled loop differ."""
    from cosim import kernel_links
    real = kernel_links._Scheduled.plan

    def late(self, tick0, n, stop_step):
        fail = real(self, tick0, n, stop_step)
        ev = self.chunk["ev"]
        ev[:, 0] += 2                       # every arrival one step later
        return fail
    monkeypatch.setattr(kernel_links._Scheduled, "plan", late)
    py, cc = run_both(tmp_path, DELAYS["jitter_preserve"], stop=0.03, flush=10000)
    assert cc.run["engine"] == "compiled"
    assert (py.out_dir / "results.parquet").read_bytes() != (cc.out_dir / "results.parquet").read_bytes()


# explicit connections (test_compiled_network's, other link models): a controller period
# of 3 steps, a lossy jittered link out of a controller into a plant (arrivals right
# after the send), delays of fractions of a step
EXPLICIT = EXPLICIT_BASE.replace("step = 0.001\n", "step = 0.001\ntick = 0.0005\nflush_rows = 9\nseed = 3\n")
for old, new in [("delay = 0.004\n", 'delay = 0.0025\nloss = {{ model = "bernoulli", p = 0.2 }}\n'),
                 ("delay = 0.007\n", 'delay = {{ model = "jitter", mean = 0.002, std = 0.002, order = "reorder" }}\n'
                                     'loss = {{ model = "bernoulli", p = 0.25 }}\n'),
                 ("delay = 0.01\n", 'delay = {{ model = "table", t = [0.0, 0.1], delay = [0.004, 0.0005] }}\n'),
                 ("delay = 0.001\n", 'delay = {{ model = "function", expr = "0.0005 * (t > 0.05)" }}\n')]:
    assert EXPLICIT.count(old) == 1, old
    EXPLICIT = EXPLICIT.replace(old, new)


def test_controller_links_with_periods_and_fractional_delays(tmp_path):
    py, cc = both_engines(tmp_path, EXPLICIT)
    assert_same(py, cc)
    links = cc.run["links"]
    assert links["ka.u->a.u"]["sent"] == 67                      # ticks 0, 3, …, 198 steps
    assert links["ka.u->a.u"]["dropped"] > 0 and links["b.theta->ka.nbr"]["dropped"] > 0
    assert links["kb.u->b.u"]["max_delivery_delay_s"] == pytest.approx(0.001)     # a step


# a delay that fails at t = 0.041 s: a function of t that turns NaN, or negative
FAILING = {
    "nan": ('{ model = "function", expr = "0.002 + 0 * np.sqrt(0.0405 - t)" }', "is nan"),
    "negative": ('{ model = "function", expr = "0.002 - 0.5 * (t > 0.0405)" }', "is -0.498"),
}


@pytest.mark.parametrize("kind", list(FAILING))
@pytest.mark.parametrize("law", ["kuramoto", "plugins_for_tests:FaultySync"])
def test_a_failing_delay_fails_the_same_way_with_the_rows_kept(tmp_path, kind, law):
    delay, text = FAILING[kind]
    py, cc = run_both(tmp_path, delay, LOSSES["bernoulli"], "zero", law, stop=0.08, flush=6)
    assert_same(py, cc, status="failed")
    err = cc.run["error"]
    assert "delay at t = 0.041 s" in err["message"] and text in err["message"], err
    assert err["time"] == pytest.approx(0.041)
    assert pq.read_table(cc.out_dir / "results.parquet").num_rows == 41   # t = 0 … 0.04


def test_a_raising_delay_at_the_first_step_of_a_chunk(tmp_path):
    delay = '{ model = "function", expr = "0.001 if t < 0.0245 else np.asarray(None) + 1" }'
    py, cc = run_both(tmp_path, delay, None, "none", stop=0.05, flush=6)   # chunks end at 0.024
    assert_same(py, cc, status="failed")
    assert "delay failed at t = 0.025 s" in cc.run["error"]["message"]


SWITCHING = CHUNKED.replace('topology = "{topology}"\n', """schedule = [
  {{ edges = [[1, 2], [3, 4]], dwell = 0.007 }},
  {{ edges = [[2, 3], [4, 1], [1, 3]], dwell = 0.011 }},
]
""")


@pytest.mark.parametrize("law", ["kuramoto", "output_sync", "plugins_for_tests:FaultySync"])
@pytest.mark.parametrize("delay,loss", [("0.002", None), (DELAYS["jitter_reorder"], LOSSES["bernoulli"])])
@pytest.mark.parametrize("history", ["none", "hold_initial"])
def test_switching_schedules_same_bytes_as_python_loop(tmp_path, law, delay, loss, history):
    py, cc = run_both(tmp_path, delay, loss, history, law, text=SWITCHING)
    assert SWITCHING != CHUNKED
    assert_same(py, cc)
    assert cc.run["engine_reason"] is None


def test_switching_batch_plugin_inside_the_compiled_loop(tmp_path):
    text = SWITCHING.replace("[agents.graph]", "batch = true\n\n[agents.graph]")
    py, cc = run_both(tmp_path, "0.001", LOSSES["bernoulli"], "zero", "nonlinear_sync", text=text)
    assert_same(py, cc)


def test_inactive_slots_are_skipped_in_c(tmp_path, monkeypatch):
    """The switching test can fail: C laws that ignore the schedule differ."""
    src = kernel._SRC.read_text()
    bad = src.replace("return q->has_held && (q->act == NULL || q->act[s - q->act0]);",
                      "return q->has_held;")
    assert bad != src
    (tmp_path / "_kernel.c").write_text(bad)
    monkeypatch.setattr(kernel, "_SRC", tmp_path / "_kernel.c")
    monkeypatch.setattr(kernel, "_lib", None)
    monkeypatch.setenv("COSIM_KERNEL_CACHE", str(tmp_path / "cache"))
    py, cc = run_both(tmp_path, "0.002", None, "hold_initial", "kuramoto", text=SWITCHING, stop=0.03)
    assert cc.run["engine"] == "compiled"
    assert (py.out_dir / "results.parquet").read_bytes() != (cc.out_dir / "results.parquet").read_bytes()


@pytest.mark.parametrize("change,reason", [
    ('active = [[0.0, 0.05]]\n', "switching schedule into the single port y"),
    ('loss = {{ model = "bernoulli", p = 0.2 }}\ninitial_history = "none"\n', "own output y absent"),
])
def test_what_a_c_law_cannot_read_runs_in_python(tmp_path, change, reason):
    """A C law reads its own output y as held: a y that is switched or may be absent
    (what Python hands the plug-in as None) keeps the run in the Python loop."""
    text = EXPLICIT.replace('to = "ka.y"\n', 'to = "ka.y"\n' + change)
    py, cc = both_engines(tmp_path, text.replace('engine = "{engine}"', 'engine = "auto"'))
    assert py.status == cc.status          # (output_sync fails without its y: the Python loop's way)
    assert cc.run["engine"] == "python" and reason in cc.run["engine_reason"], cc.run["engine_reason"]


# -- the vectorized draws are the scalar ones ---------------------------------------------

def test_clock_ceil_vectorized_is_the_scalar_one():
    clock = Clock(0.001)
    x = np.array([0.0, -0.0, -1.0, 1e-13, 1e-12, 0.001, 0.003, 0.0029999999999, 0.0030000001,
                  0.1 + 0.2, 7e-4, 1e12, 1e13, np.inf, -np.inf, np.nan, 5e-310])
    x = np.concatenate([x, np.random.default_rng(0).uniform(0, 0.05, 2000)])
    assert ceil_ticks(clock, x).tolist() == [clock.ceil(float(v)) for v in x]
    assert ceil_ticks(clock, np.array([np.inf]))[0] == NEVER


@pytest.mark.parametrize("order", ["preserve", "reorder"])
def test_jitter_deliveries_are_the_scalar_draws(order):
    a = JitterDelay(Clock(0.001), 0.004, 0.003, 0.0005, 0.009, order, np.random.default_rng([7, 3]))
    a.last = 12
    b = copy.deepcopy(a)
    ticks = np.arange(1, 3001, 2)
    dues, err = b.deliveries(ticks)
    assert err is None and dues.tolist() == [a.delivery(int(k)) for k in ticks]
    assert a.rng.bit_generator.state == b.rng.bit_generator.state and a.last == b.last


@pytest.mark.parametrize("model", [BernoulliLoss(0.3, np.random.default_rng(1)),
                                   GilbertElliottLoss(0.1, 0.3, 0.05, 0.8, np.random.default_rng(2))])
def test_loss_drops_are_the_scalar_draws(model):
    other = copy.deepcopy(model)
    assert other.drops(4000).tolist() == [model.dropped() for _ in range(4000)]
    assert model.rng.bit_generator.state == other.rng.bit_generator.state
    assert getattr(model, "bad", None) == getattr(other, "bad", None)


def test_save_restore_rewinds_a_model():
    m = GilbertElliottLoss(0.1, 0.3, 0.05, 0.8, np.random.default_rng(5))
    saved = m.save()
    first = m.drops(100)
    m.restore(saved)
    assert m.drops(100).tolist() == first.tolist()


def test_function_deliveries_stop_at_the_failure():
    clock = Clock(0.001)
    d = FunctionOfTimeDelay(clock, lambda t: 0.002 - t, "f")
    dues, err = d.deliveries(np.arange(0, 5))
    assert dues.tolist() == [2, 2, 2] and err is not None and "is -0.001" in str(err)


def _networks(monkeypatch) -> list:
    """The network of every run from here on, as the master left it."""
    from cosim.master import Master
    seen, run = [], Master.run

    def keep(self):
        seen.append(self.net)
        return run(self)
    monkeypatch.setattr(Master, "run", keep)
    return seen


@pytest.mark.parametrize("at", ["0.031", "0.0245"])
def test_a_plugin_failing_mid_chunk_leaves_the_network_as_the_python_loop(tmp_path, monkeypatch, at):
    """Statistics, random streams and messages in flight when the loop stops inside a
    chunk (here at a controller's tick; a stop request ends it at the same place)."""
    nets = _networks(monkeypatch)
    PARAMS["faulty"] = f'{{ K = 1.0, at = {at}, mode = "raise" }}'
    try:
        py, cc = both_engines(tmp_path, graph(CHUNKED, LOSSES["gilbert_elliott"]), stop=0.08, flush=7,
                              law="plugins_for_tests:FaultySync", params=PARAMS["faulty"],
                              topology="complete", history="none", delay=DELAYS["jitter_preserve"])
    finally:
        del PARAMS["faulty"]
    assert_same(py, cc, status="failed")
    a, b = nets
    for la, lb in zip(a.links, b.links):
        assert la.loss.save() == lb.loss.save() and la.delay.save() == lb.delay.save(), la.name
        assert [(d, s, v.tolist()) for d, s, v in a.in_flight(la.index)] == \
            [(d, s, v.tolist()) for d, s, v in b.in_flight(lb.index)], la.name
        assert (la.held is None) == (lb.held is None) and \
            (la.held is None or la.held.tolist() == lb.held.tolist()), la.name


def test_a_failing_delay_out_of_a_controller_fails_the_same_way(tmp_path):
    """The send that fails comes after the controllers stepped at that tick: the first
    delivery of the tick and the controllers' steps are in the statistics."""
    text = EXPLICIT.replace('expr = "0.0005 * (t > 0.05)"', 'expr = "0.0005 - 0.01 * (t > 0.05)"')
    assert text != EXPLICIT
    py, cc = both_engines(tmp_path, text)
    assert_same(py, cc, status="failed")
    assert "delay at t = 0.051 s is -0.0095" in cc.run["error"]["message"]
    assert pq.read_table(cc.out_dir / "results.parquet").num_rows == 51


def test_switching_spring_damper_chi_in_c(tmp_path):
    params = '{ chi = "spring_damper", K = 2.0, B = 0.3, z0 = 0.1 }'
    py, cc = both_engines(tmp_path, graph(SWITCHING, LOSSES["bernoulli"]), stop=0.08, flush=7,
                          law="nonlinear_sync", params=params, topology="complete", history="none",
                          delay=DELAYS["jitter_preserve"])
    assert_same(py, cc)


def test_a_failing_delay_with_a_batch_in_python(tmp_path):
    """The Python loop that runs the failing tick reads the batch's slots from the network."""
    text = CHUNKED.replace("[agents.graph]", "batch = true\n\n[agents.graph]")
    py, cc = both_engines(tmp_path, text, stop=0.08, flush=6, law="nonlinear_sync",
                          params='{ chi = "tanh", K = 1.5 }', topology="ring", history="zero",
                          delay='{ model = "function", expr = "0.002 + 0 * np.sqrt(0.0405 - t)" }')
    assert_same(py, cc, status="failed")
    assert "batch" in cc.run["controllers"]["c1"] and "is nan" in cc.run["error"]["message"]
