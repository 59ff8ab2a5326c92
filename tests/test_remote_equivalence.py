"""End to end: a shipped, delayed and coupled multi-agent scenario gives the same
results.parquet on inproc, zenoh and can (lossless encoding) with the controllers as
separate processes; a controller process that dies fails the run, naming it, with the rows
computed before kept."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest

import cosim.run as run_mod
from plugins_for_tests import TESTS

ROOT = Path(__file__).resolve().parents[1]


def run(scenario: str, out: Path, carrier: str, extra=()):
    res = run_mod.run_scenario(ROOT / "scenarios" / "chopra_spong" / scenario, out,
                               overrides=["agents.controller.process=true", *extra], carrier=carrier)
    return res


@pytest.mark.parametrize("scenario,stop", [("ex3_delayed_tracking.toml", 4.0),
                                           ("scattering_path3.toml", 3.0)])
def test_inproc_zenoh_and_can_give_identical_results(tmp_path, scenario, stop):
    """The remote runs step in the compiled loop (their controllers called from inside it);
    the reference is the in-process run of the Python loop."""
    tables = {}
    for carrier in ("inproc", "zenoh", "can"):
        engine = "python" if carrier == "inproc" else "compiled"
        res = run(scenario, tmp_path / carrier, carrier, [f"simulation.stop_time={stop}",
                                                          f"simulation.engine={engine}"])
        assert res.status == "complete", res.run["error"]
        assert res.run["engine"] == engine
        tables[carrier] = (res.results.read_bytes(), pq.read_table(res.results))
        if carrier != "inproc":
            stats = res.run["host_stats"]
            assert stats and all(s["carrier"] == carrier and s["exit"] == 0 for s in stats.values())
    assert tables["inproc"][1].num_rows == int(round(stop / 0.01)) + 1
    assert tables["zenoh"][0] == tables["inproc"][0]
    assert tables["can"][0] == tables["inproc"][0]


@pytest.mark.parametrize("carrier", ["zenoh", "can"])
def test_a_killed_controller_process_fails_the_run_and_keeps_the_rows(tmp_path, carrier, monkeypatch):
    monkeypatch.chdir(TESTS)          # the processes find plugins_for_tests in the working folder
    res = run("ex1_point_masses.toml", tmp_path / carrier, carrier,
              ["simulation.stop_time=3", "agents.controller.plugin=plugins_for_tests:FaultySync",
               'agents.controller.parameters={K = 1.0, at = 1.0, mode = "kill"}'])
    assert res.status == "failed"
    err = res.run["error"]
    assert err["component"] in ("c1", "c2", "c3", "c4") and err["time"] == pytest.approx(1.0)
    run_json = json.loads((res.out_dir / "run.json").read_text())
    assert run_json["status"] == "failed"
    rows = pq.read_table(res.results).num_rows
    assert rows >= 90                         # record_every = 10 steps of 1 ms: t < 1 s kept
