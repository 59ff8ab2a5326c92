"""Event-triggered and own-rate sending: which values a link sends, by hand, and the
sent/suppressed counts of a run."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq

import cosim.run as run_mod
from cosim.link import ConstantDelay
from cosim.network import Link, Network
from cosim.trigger import ChangeTrigger, PeriodTrigger
from pathlib import Path

from scenario_tools import results

ROOT = Path(__file__).resolve().parents[1]


def fired(trigger, values):
    return [trigger.fires(k, np.atleast_1d(np.asarray(v, dtype=float))) for k, v in enumerate(values)]


def test_absolute_deadband_by_hand():
    # sent: 0 (first); 0.05 and 0.1 are within 0.1 of 0; 0.15 is not; then from 0.15: 0.2, 0.25
    # within, 0.3 (|0.3 − 0.15| = 0.15) not; −0.3 not
    got = fired(ChangeTrigger(0.1, 0.0, None), [0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, -0.3])
    assert got == [True, False, False, True, False, False, True, True]


def test_relative_deadband_and_vectors():
    t = ChangeTrigger(0.0, 0.1, None)              # 10 % of the last sent value
    assert fired(t, [[10, 1], [10.9, 1], [10.9, 1.2], [11.5, 1.2]]) == [True, False, True, False]
    # the third sends (1.2 vs 1: 20 %); the fourth: 11.5 vs 10.9 is 5.5 %, 1.2 unchanged


def test_max_interval_forces_a_send():
    t = ChangeTrigger(1.0, 0.0, 3)
    assert fired(t, [0] * 8) == [True, False, False, True, False, False, True, False]


def test_own_rate():
    t = PeriodTrigger(4)
    assert fired(t, range(10)) == [True, False, False, False, True, False, False, False, True, False]


def test_suppressed_values_never_reach_the_receiver():
    link = Link(0, "a->b", 1, ConstantDelay(0), trigger=ChangeTrigger(0.5, 0.0, None))
    net = Network([link], 1e-3)
    held = []
    for k, v in enumerate([0.0, 0.2, 0.7, 0.9, 1.3]):
        net.send(0, k, np.array([v]))
        net.deliver(k)
        held.append(float(link.held[0]))
    assert held == [0.0, 0.0, 0.7, 0.7, 1.3]
    s = net.stats()["a->b"]
    assert s["sent"] == 3 and s["suppressed"] == 2 and s["delivered"] == 3


def test_event_triggered_agents_over_can(tmp_path):
    """Example 1 over a CAN bus, each edge sending on a change of 0.05 m/s: far fewer
    frames, the same run length, and still synchronized to rest."""
    scen = ROOT / "scenarios" / "chopra_spong" / "ex1_point_masses.toml"
    common = ["simulation.stop_time=20", 'agents.graph.delay={model = "can", bus = "can0"}',
              "network.buses.can0={bitrate = 125000}"]
    every = run_mod.run_scenario(scen, tmp_path / "every", overrides=common)
    event = run_mod.run_scenario(scen, tmp_path / "event", overrides=common + [
        'agents.graph.send={on = "change", absolute = 0.05}'])
    assert every.status == event.status == "complete"
    edges = {n: s for n, s in event.run["links"].items() if "nbr" in n}
    assert len(edges) == 4
    for s in edges.values():
        assert s["sent"] + s["suppressed"] == 2001          # one value per 10 ms step, t = 0 … 20 s
        assert s["suppressed"] > s["sent"]
    assert event.run["buses"]["can0"]["messages"] == sum(s["sent"] for s in edges.values())
    assert event.run["buses"]["can0"]["load"] < every.run["buses"]["can0"]["load"] / 2
    r = results(event.out_dir)
    late = r["time"] >= 19.0
    assert max(np.abs(r[f"p{i}.dq"][late]).max() for i in range(1, 5)) < 0.1   # about the deadband
    assert not pq.read_table(event.results).equals(pq.read_table(every.results))


def test_plant_to_plant_link_with_a_trigger_runs_in_the_compiled_loop(tmp_path):
    """A link that suppresses values is carried by the Python network from inside the compiled
    loop (tests/test_compiled_carried_links.py checks the bytes)."""
    from cosim.kernel import eligible
    from cosim.resolve import resolve
    from cosim.scenario import load_scenario
    from scenario_tools import write
    text = """
simulation = { stop_time = 0.1, step = 0.001 }
plant = [{ name = "p1", fmu = "pendulum", start = { q = 1.0 } }, { name = "p2", fmu = "pendulum" }]
connection = [{ from = "p1.q", to = "p2.u", delay = 0.001 }]
"""
    path = write(tmp_path, text)
    sc, raw = load_scenario(path)
    assert eligible(resolve(sc, path, raw))[0]
    sc, raw = load_scenario(path, ['connection.0.send={on = "change", absolute = 0.1}'])
    from cosim.net_build import build_network
    plan = resolve(sc, path, raw)
    network = build_network(plan)
    assert eligible(plan, (), network)[0]
    from cosim.kernel import carried_by_network
    assert carried_by_network(network.links[0], plan.step)
