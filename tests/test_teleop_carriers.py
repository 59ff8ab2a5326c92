"""The master and slave teleoperation controllers as processes (`process = true` in the
shipped scenarios) over Zenoh and over CAN give the same results.parquet as in-process."""

from __future__ import annotations

from pathlib import Path

import pyarrow.parquet as pq
import pytest

import cosim.run as run_mod

TELE = Path(__file__).resolve().parents[1] / "scenarios" / "teleop"


@pytest.mark.parametrize("scenario", ["wave_100ms", "naive_100ms"])
def test_teleop_over_zenoh_and_can_is_identical_to_inproc(tmp_path, scenario):
    tables = {}
    for carrier in ("inproc", "zenoh", "can"):
        res = run_mod.run_scenario(TELE / f"{scenario}.toml", tmp_path / carrier,
                                   overrides=["simulation.stop_time=1.5"], carrier=carrier)
        assert res.status == "complete", res.run["error"]
        tables[carrier] = pq.read_table(res.results)
        if carrier != "inproc":
            stats = res.run["host_stats"]
            assert set(stats) == {"master_ctl", "slave_ctl"}
            assert all(s["carrier"] == carrier and s["exit"] == 0 for s in stats.values())
    assert tables["inproc"].num_rows == 1501
    assert tables["zenoh"].equals(tables["inproc"])
    assert tables["can"].equals(tables["inproc"])
