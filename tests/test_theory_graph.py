"""Graphs as data and the A1–A5 checker (cosim.graph, cosim.hypotheses)."""

from __future__ import annotations

from pathlib import Path

import pytest

from cosim import graph as G
from cosim.errors import BadInput
from cosim.graph import Schedule, graph_edges, parse_edge_list
from cosim.hypotheses import check_hypotheses
from cosim.scenario import GraphSpec

SCEN = Path(__file__).resolve().parents[1] / "scenarios" / "chopra_spong"


def pairs(edges):
    return sorted((e.src, e.dst) for e in edges)


# -- topologies --------------------------------------------------------------------------

def test_named_topologies():
    assert pairs(graph_edges(GraphSpec(topology="ring", directed=True), 4)) == [(1, 4), (2, 1), (3, 2), (4, 3)]
    assert pairs(graph_edges(GraphSpec(topology="ring"), 3)) == [(1, 2), (1, 3), (2, 1), (2, 3), (3, 1), (3, 2)]
    assert pairs(graph_edges(GraphSpec(topology="line"), 3)) == [(1, 2), (2, 1), (2, 3), (3, 2)]
    assert pairs(graph_edges(GraphSpec(topology="star"), 3)) == [(1, 2), (1, 3), (2, 1), (3, 1)]
    assert len(graph_edges(GraphSpec(topology="complete"), 5)) == 20
    a = graph_edges(GraphSpec(topology="random", p=0.5, seed=4), 8)
    b = graph_edges(GraphSpec(topology="random", p=0.5, seed=4), 8)
    c = graph_edges(GraphSpec(topology="random", p=0.5, seed=5), 8)
    assert pairs(a) == pairs(b) != pairs(c)
    assert G.is_undirected(a)


def test_edge_lists_with_delays_and_weights():
    es = parse_edge_list([[1, 2, 0.3, 0.7], [2, 3, {"delay": 0.5, "weight": 2.0}]], 3, False, "x")
    d = {(e.src, e.dst): (e.delay, e.weight) for e in es}
    assert d == {(1, 2): (0.3, 1.0), (2, 1): (0.7, 1.0), (2, 3): (0.5, 2.0), (3, 2): (0.5, 2.0)}
    with pytest.raises(BadInput):
        parse_edge_list([[1, 4]], 3, False, "x")


def test_schedule_windows_and_phase_lookup():
    ga = parse_edge_list([[1, 2], [3, 4]], 4, False, "a")
    gb = parse_edge_list([[2, 3], [4, 1]], 4, False, "b")
    s = Schedule([(ga, 1.0), (gb, 0.5)])
    assert s.period == 1.5
    assert s.phase_at(0.2) == 0 and s.phase_at(1.2) == 1 and s.phase_at(1.6) == 0
    w = s.link_windows()
    assert w[(1, 2)] == ([[0.0, 1.0]], 1.5) and w[(2, 3)] == ([[1.0, 1.5]], 1.5)
    assert len(s.union()) == 8


def test_schedule_as_a_function_of_time():
    fn = lambda t: [[1, 2]] if int(t) % 2 == 0 else [[2, 3]]
    s = G.schedule_from_function(fn, 3, False, 0.1, 4.0)
    assert [round(p.dwell, 9) for p in s.phases] == [1.0, 1.0, 1.0, 1.0]
    assert not s.periodic
    assert pairs(s.edges_at(1.5)) == [(2, 3), (3, 2)]
    r = check_hypotheses(s, 3)
    assert not r.holds("A1") and r.holds("A2")


def test_unique_paths():
    ring = graph_edges(GraphSpec(topology="ring", directed=True), 5)
    assert G.has_unique_paths(ring, 5)
    assert not G.has_unique_paths(graph_edges(GraphSpec(topology="ring"), 4), 4)
    assert G.has_unique_paths(graph_edges(GraphSpec(topology="star"), 5), 5)
    assert not G.has_unique_paths(graph_edges(GraphSpec(topology="complete", directed=True), 3), 3)
    # two directed cycles sharing node 1 (a figure eight): still one path between any pair
    eight = parse_edge_list([[1, 2], [2, 3], [3, 1], [1, 4], [4, 5], [5, 1]], 5, True, "x")
    assert G.is_balanced(eight, 5) and G.has_unique_paths(eight, 5)


# -- hypotheses (the acceptance cases of issue 4) ----------------------------------------

def test_directed_ring_with_delays():
    ring = graph_edges(GraphSpec(topology="ring", directed=True), 4)
    r = check_hypotheses(ring, 4, law="output_sync", default_delay=0.5)
    assert [r.holds(a) for a in ("A1", "A2", "A3", "A4", "A5")] == [True, True, True, False, False]
    assert r.theorem("5").applies and r.theorem("5").relevant
    assert not r.theorem("2").applies
    assert "delays" in r.theorem("2").reasons[0]
    assert "A4" in r.theorem("6").reasons[0]
    text = r.format()
    assert "Theorem 5: applies" in text and "A3  yes" in text


def test_undirected_path_is_a_tree():
    path = graph_edges(GraphSpec(topology="line"), 3)
    r = check_hypotheses(path, 3, law="nonlinear_sync", scattering=True, chi="spring_damper",
                         default_delay=1.0)
    assert all(r.holds(a) for a in ("A1", "A2", "A3", "A4", "A5"))
    assert r.theorem("8").applies and r.theorem("8").relevant
    assert r.theorem("9").applies
    assert not r.theorem("5").applies            # scattering edges are not Theorem 5's law
    r = check_hypotheses(path, 3, law="output_sync")
    assert r.theorem("2").applies and not r.theorem("8").applies
    assert "not scattering" in " ".join(r.theorem("8").reasons)


def test_disconnected_switching_pair():
    ga = parse_edge_list([[1, 2], [3, 4]], 4, False, "a")
    gb = parse_edge_list([[2, 3], [4, 1]], 4, False, "b")
    r = check_hypotheses([(ga, 1.0), (gb, 1.0)], 4, law="output_sync")
    assert r.switching
    assert not r.holds("A1") and r.holds("A2") and not r.holds("A4")
    assert r.theorem("4").applies and not r.theorem("3").applies
    assert "{1, 2} | {3, 4}" in r.assumptions["A1"].reason
    never = check_hypotheses([(ga, 1.0)], 4, law="output_sync")
    assert not never.holds("A2") and not never.theorem("4").applies
    assert "union" in never.assumptions["A2"].reason


def test_directed_unbalanced_graph():
    es = parse_edge_list([[1, 2], [2, 3], [1, 3]], 3, True, "x")
    r = check_hypotheses(es, 3, law="output_sync")
    assert not any(r.holds(a) for a in ("A1", "A2", "A3", "A4", "A5"))
    assert r.applicable() == []
    assert "node(s) 1, 3" in r.properties["balanced"].reason
    assert "not balanced" in r.theorem("2").reasons[0]


def test_weights_enter_balance_and_symmetry():
    es = parse_edge_list([[1, 2, {"weight": 2.0}], [2, 1]], 2, True, "x")
    r = check_hypotheses(es, 2)
    assert not r.properties["balanced"].holds and not r.properties["undirected"].holds


def test_undirected_cycle_fails_only_the_unique_path_hypotheses():
    cyc = graph_edges(GraphSpec(topology="ring"), 4)
    r = check_hypotheses(cyc, 4, scattering=True, default_delay=0.2)
    assert r.holds("A4") and not r.holds("A5") and not r.holds("A3")
    assert not r.theorem("8").applies and "not a tree" in r.theorem("8").reasons[0]


def test_non_constant_delays_and_loss():
    from cosim.scenario import JitterDelaySpec
    ring = graph_edges(GraphSpec(topology="ring", directed=True), 3)
    r = check_hypotheses(ring, 3, law="output_sync",
                         default_delay=JitterDelaySpec(model="jitter", mean=0.1, std=0.01))
    assert not r.theorem("5").applies
    assert "not constant" in " ".join(r.theorem("5").reasons)
    r = check_hypotheses(ring, 3, law="output_sync", lossy=True)
    assert r.applicable() == []


# -- `cosim check` on the shipped scenarios ----------------------------------------------

@pytest.mark.parametrize("name,law_theorems", [
    ("ex1_point_masses", {"2"}), ("ex3_delayed_tracking", {"5"}), ("switching", {"4"}),
    ("switching_never", set()), ("kuramoto_identical", {"7"}), ("scattering_path3", {"8", "9"}),
    ("scattering_vs_naive", {"8"}), ("naive_delayed_spring", set())])
def test_check_plan_on_shipped_scenarios(name, law_theorems):
    from cosim.hypotheses import check_scenario
    r = check_scenario(SCEN / f"{name}.toml")
    got = {t.theorem for t in r.theorems if t.relevant and t.applies}
    assert got == law_theorems, r.format()
    assert r.format().startswith("graph hypotheses")


def test_check_plan_kuramoto_bounds():
    from cosim.hypotheses import check_scenario
    r = check_scenario(SCEN / "kuramoto_distinct.toml")
    note = " ".join(r.notes)
    assert "K_inv = Δω/sin γ0 = 2.828" in note and "frequency sync expected" in note
    r = check_scenario(SCEN / "kuramoto_distinct.toml", ["agents.controller.parameters.K=1"])
    assert "no phase locking" in " ".join(r.notes)


def test_a_users_law_says_which_theorems_speak_about_it():
    """Relevance comes from the law's own `theorems` hook: no edit of cosim for a new law."""
    from cosim.controller import Controller

    class Static(Controller):
        @classmethod
        def theorems(cls, setting):
            return (("9",) if setting.scattering else ("7",)), [f"K = {setting.params['K']}"]

    path = graph_edges(GraphSpec(topology="line"), 3)
    r = check_hypotheses(path, 3, law=Static, params={"K": 2.0})
    assert [t.theorem for t in r.theorems if t.relevant] == ["7"] and r.theorem("7").applies
    assert "note: K = 2.0" in r.format() and "Static" in r.format()
    r = check_hypotheses(path, 3, law=Static, params={"K": 2.0}, scattering=True, default_delay=0.3)
    assert [t.theorem for t in r.theorems if t.relevant] == ["9"] and r.theorem("9").applies
    r = check_hypotheses(path, 3, law=Controller)
    assert not any(t.relevant for t in r.theorems)
    assert "no theorem of Chopra & Spong covers this law" in r.format()
