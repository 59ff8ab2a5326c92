"""Process groups: several controllers in one `cosim controller` process (`process =
"group-name"`, `[agents.controller] processes = K`), one TICK and one OUTPUT per group and
step, over Zenoh and CAN.

* the results are byte-identical to the in-process run (a delayed, coupled scenario; groups
  of 1, 2 and all; groups mixed with single processes and in-process controllers),
* a group's messages carry its controllers' values bit for bit, with absent and inactive
  slots (library level; a hand-started group with a key file),
* faults still name the controller: one raising inside a group, one failing in setup, a
  killed group process (named with all its controllers) — rows computed before are kept,
* bad input at `cosim check`: exit 2 and one line naming the controller.

The default run has one scenario per carrier and grouping kind; the full matrix (both
carriers × groups of 1, 2 and all, and a scattering scenario) is `-m slow`.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest

import cosim.run as run_mod
from carrier_tools import bit_identical, deliveries, mixer_case
from cosim.cli import main
from cosim.controller import Context
from cosim.errors import RunFailure
from cosim.host import InProcessHost
from cosim.protocol import Timeouts
from cosim.remote_host import RemoteControllers
from cosim.runtime import ControllerRuntime, Slot
from cosim.controller import load_controller_class
from plugins_for_tests import TESTS
from scenario_tools import write

ROOT = Path(__file__).resolve().parents[1]
CS = ROOT / "scenarios" / "chopra_spong"
TIMEOUTS = Timeouts(step=10.0, connect=30.0, setup=30.0, idle=10.0, heartbeat=0.5, stop=5.0)


def _run(scenario: Path, out: Path, carrier: str, extra=()):
    return run_mod.run_scenario(scenario, out, overrides=list(extra), carrier=carrier)


def _table(res):
    assert res.status == "complete", res.run["error"]
    return pq.read_table(res.results)


# -- results identical to in-process -------------------------------------------------------

def _same_as_inproc(tmp_path, scenario, stop, carrier, processes, groups):
    extra = [f"simulation.stop_time={stop}"]
    ref = _table(_run(scenario, tmp_path / "inproc", "inproc", extra))
    res = _run(scenario, tmp_path / f"{carrier}-{processes}", carrier,
               [*extra, f"agents.controller.processes={processes}"])
    assert _table(res).equals(ref)
    placed = res.run["controllers"]
    assert {c: p.get("process_group") for c, p in placed.items()} == groups
    stats = res.run["host_stats"]
    pids = {stats[c]["pid"] for c in stats}
    assert len(pids) == processes and all(s["exit"] == 0 and s["carrier"] == carrier
                                          for s in stats.values())


GROUPS = {1: {c: "agents-1" for c in ("c1", "c2", "c3", "c4")},
          2: {"c1": "agents-1", "c2": "agents-1", "c3": "agents-2", "c4": "agents-2"},
          4: {f"c{i}": f"agents-{i}" for i in range(1, 5)}}


@pytest.mark.parametrize("carrier,processes", [("zenoh", 2), ("can", 1)])
def test_groups_give_the_in_process_bytes(tmp_path, carrier, processes):
    """Ex. 3 (delays 0.1 … 1.5 s on a directed ring, hold-initial history): 1 s, 100 steps."""
    _same_as_inproc(tmp_path, CS / "ex3_delayed_tracking.toml", 1.0, carrier, processes,
                    GROUPS[processes])


@pytest.mark.slow
@pytest.mark.parametrize("carrier", ["zenoh", "can"])
@pytest.mark.parametrize("processes", [1, 2, 4])
@pytest.mark.parametrize("scenario,stop", [("ex3_delayed_tracking.toml", 3.0),
                                           ("scattering_path3.toml", 2.0)])
def test_every_grouping_gives_the_in_process_bytes(tmp_path, carrier, processes, scenario, stop):
    n = 3 if scenario.startswith("scattering_path3") else 4
    if processes > n:
        pytest.skip("more processes than agents")
    names = [f"c{i}" for i in range(1, n + 1)]
    size, extra = divmod(n, processes)
    groups, k = {}, 0
    for g in range(processes):
        for _ in range(size + (g < extra)):
            groups[names[k]] = f"agents-{g + 1}"
            k += 1
    _same_as_inproc(tmp_path, CS / scenario, stop, carrier, processes, groups)


MIXED = """
[simulation]
stop_time = 0.4
step = 0.01
seed = 1

[network]
delay = 0.03
initial_history = "zero"
{plants}
{controllers}
{edges}
"""


def mixed_scenario(tmp_path, processes) -> Path:
    """Point masses, output_sync over a delayed ring; controller i has `process` =
    processes[i] (a group name, true or false)."""
    n = len(processes)
    plants = "".join(f'\n[[plant]]\nname = "p{i}"\nfmu = "point_mass"\nparameters = {{ m = {i}.0 }}'
                     f'\nstart = {{ dq = {(-1) ** i * i}.0 }}\n' for i in range(1, n + 1))
    ctrls = "".join(f'\n[[controller]]\nname = "c{i}"\nplugin = "output_sync"\nplant = "p{i}"'
                    f'\nsense = {{ y = "dq" }}\nactuate = {{ u = "tau" }}\nprocess = {p}\n'
                    for i, p in enumerate(processes, 1))
    edges = "".join(f'\n[[connection]]\nfrom = "p{i % n + 1}.dq"\nto = "c{i}.nbr"\n'
                    for i in range(1, n + 1))
    return write(tmp_path, MIXED.format(plants=plants, controllers=ctrls, edges=edges))


def test_groups_mixed_with_single_processes_and_in_process_controllers(tmp_path):
    """A group of 2 (not adjacent), a group of 1, a process of its own, one in-process."""
    path = mixed_scenario(tmp_path, ['"pair"', "true", '"pair"', "false", '"solo"'])
    ref = _table(_run(path, tmp_path / "inproc", "inproc"))
    res = _run(path, tmp_path / "zenoh", "zenoh")
    assert _table(res).equals(ref)
    placed = res.run["controllers"]
    assert [placed[f"c{i}"]["ran"] for i in range(1, 6)] == ["process"] * 3 + ["in-process", "process"]
    assert [placed[f"c{i}"].get("process_group") for i in range(1, 6)] == \
        ["pair", None, "pair", None, "solo"]
    stats = res.run["host_stats"]
    assert stats["c1"]["pid"] == stats["c3"]["pid"]
    assert len({stats[c]["pid"] for c in ("c1", "c2", "c5")}) == 3


# -- the group's messages, library level ------------------------------------------------------

def _members(n: int):
    plugin, params, slots, _, sizes = mixer_case()
    return [dict(name=f"m{i}", plugin=plugin, params={**params, "k": 0.25 * (i + 1)}, slots=slots,
                 context=Context(name=f"m{i}", step=0.01, start_time=0.0, seed=3 + i, plant="p1",
                                 agent=i + 1, n_agents=n), sizes=sizes)
            for i in range(n)]


def _in_process(member):
    cls = load_controller_class(member["plugin"], where="test", search=[str(TESTS)])
    return InProcessHost(ControllerRuntime(member["name"], cls, member["params"], member["slots"],
                                           member["context"], [], member["sizes"]))


def _lockstep(hosts, members, steps):
    """Step grouped and in-process hosts side by side; every output bit-identical."""
    refs = [_in_process(m) for m in members]
    for h in hosts + refs:
        h.start()
    feeds = [deliveries(m["slots"], steps, seed=i) for i, m in enumerate(members)]
    for k in range(steps):
        for h, r, feed in zip(hosts, refs, feeds):
            h.submit(k, k * 0.01, feed[k])
            r.submit(k, k * 0.01, feed[k])
        for h, r in zip(hosts, refs):
            assert bit_identical(h.collect(), r.collect()), (h.name, k)
    for h in hosts + refs:
        h.stop()


def test_a_hand_started_group_with_a_key_file_serves_all_its_controllers(tmp_path):
    """Zenoh, spawn = "none": `cosim controller --group g --key-file …` serves three Mixer
    controllers (absent values early, inactive slots, extreme floats) bit for bit."""
    key = tmp_path / "lab.key"
    key.write_text("0123456789abcdef0123456789abcdef")
    key.chmod(0o600)
    members = _members(3)
    with RemoteControllers("zenoh", "lab-groups", options={"key_file": str(key)},
                           timeouts=TIMEOUTS, plugin_path=[TESTS]) as rc:
        hosts = rc.add_group("g", members, spawn="none")
        cmd = rc.command("g")
        assert cmd[cmd.index("--group") + 1] == "g" and cmd[cmd.index("--key-file") + 1] == str(key)
        proc = subprocess.Popen([sys.executable, "-m", "cosim", *cmd[1:]])
        try:
            _lockstep(hosts, members, 12)
            assert proc.wait(10) == 0
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        stats = hosts[1].stats()
        assert stats["process_group"] == "g" and stats["ticks"] == 12
        assert sum(stats["rejected_by_controller"].values()) == 0


def test_a_group_over_can_is_one_node_with_its_controllers_signals(tmp_path):
    """CAN FD, spawned: the group's frames carry every member's values bit for bit; the
    DBC names them after the group and the member."""
    members = _members(2)
    with RemoteControllers("can", "can-groups", options={"fd": True}, timeouts=TIMEOUTS,
                           plugin_path=[TESTS]) as rc:
        hosts = rc.add_group("g", members)
        _lockstep(hosts, members, 8)
        dbc = rc.carrier.dbc_text()
    assert "g__o_m0_u_0" in dbc and "g__o_m1_u_1" in dbc and "g__down" in dbc and "m0__" not in dbc


# -- faults name the controller -------------------------------------------------------------

EX1 = CS / "ex1_point_masses.toml"


def _faulty(tmp_path, carrier, monkeypatch, mode, at, processes=2, extra=()):
    monkeypatch.chdir(TESTS)          # the processes find plugins_for_tests in the working folder
    return _run(EX1, tmp_path / carrier, carrier,
                ["simulation.stop_time=1", "agents.controller.plugin=plugins_for_tests:FaultySync",
                 f'agents.controller.parameters={{K = 1.0, at = {at}, mode = "{mode}"}}',
                 f"agents.controller.processes={processes}", *extra])


@pytest.mark.parametrize("carrier", ["zenoh", pytest.param("can", marks=pytest.mark.slow)])
def test_a_raising_controller_in_a_group_fails_the_run_naming_it(tmp_path, carrier, monkeypatch):
    res = _faulty(tmp_path, carrier, monkeypatch, "raise", "[9.0, 9.0, 9.0, 0.5]")
    assert res.status == "failed"
    err = res.run["error"]
    assert err["component"] == "c4" and err["time"] == pytest.approx(0.5)
    assert "'c4'" in err["message"] and "deliberate failure at t = 0.5" in err["message"]
    assert pq.read_table(res.results).num_rows == 50          # t = 0 … 0.49 s kept


def test_a_killed_group_process_names_the_group_and_its_controllers(tmp_path, monkeypatch):
    res = _faulty(tmp_path, "zenoh", monkeypatch, "kill", "[9.0, 0.3, 9.0, 9.0]")
    assert res.status == "failed"
    err = res.run["error"]
    assert "process group 'agents-1' (controllers 'c1', 'c2')" in err["message"], err
    assert err["time"] == pytest.approx(0.3)
    assert pq.read_table(res.results).num_rows == 30


def test_a_hanging_group_names_the_group_and_its_controllers(tmp_path, monkeypatch):
    res = _faulty(tmp_path, "zenoh", monkeypatch, "hang", "[9.0, 9.0, 0.2, 9.0]", processes=1,
                  extra=["network.timeout=1", "network.zenoh.stop_timeout=1"])
    assert res.status == "failed"
    err = res.run["error"]
    assert ("process group 'agents-1' (controllers 'c1', 'c2', 'c3', 'c4') did not answer tick 20 "
            "(t = 0.2 s) within 1 s") in err["message"], err
    assert pq.read_table(res.results).num_rows == 20


def test_a_controller_failing_in_setup_inside_a_group_is_named():
    members = _members(2)
    members[1].update(plugin="plugins_for_tests:RaisesInSetup", params={}, sizes={},
                      slots=[Slot("x", 1, "p1")])
    with RemoteControllers("zenoh", "setup-groups", timeouts=TIMEOUTS, plugin_path=[TESTS]) as rc:
        hosts = rc.add_group("g", members)
        with pytest.raises(RunFailure, match="deliberate failure in setup") as exc:
            hosts[0].start()
    assert exc.value.component == "m1" and "'m1'" in str(exc.value)


# -- bad input at check ----------------------------------------------------------------------

def test_processes_splits_the_agents_into_contiguous_groups():
    from cosim.resolve import _agent_processes
    from cosim.scenario import AgentControllerSpec
    spec = AgentControllerSpec(plugin="output_sync", processes=4)
    groups = _agent_processes(spec, 10)
    assert groups == ["agents-1"] * 3 + ["agents-2"] * 3 + ["agents-3"] * 2 + ["agents-4"] * 2
    assert _agent_processes(AgentControllerSpec(plugin="x", processes=3), 3) == \
        ["agents-1", "agents-2", "agents-3"]
    assert _agent_processes(AgentControllerSpec(plugin="x", process="g"), 2) == ["g", "g"]


def _check(tmp_path, capsys, path, *needles, extra=()):
    code = main(["check", str(path), *extra])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in err, err


@pytest.mark.parametrize("override,needles", [
    ("agents.controller.processes=0", ["agents.controller.processes", "0"]),
    ("agents.controller.processes=5", ["agents.controller.processes = 5", "agents.n = 4"]),
    ("agents.controller.processes=2.0", ["agents.controller.processes"]),
    ("agents.controller.process=1", ["agents.controller.process = 1", "process group's name"]),
    ('agents.controller.process=""', ["agents.controller.process = ''", "process group's name"]),
    ('agents.controller.process="a b"', ["agents.controller.process = 'a b'", "1 to 64 letters"]),
])
def test_bad_groupings_of_agents(tmp_path, capsys, override, needles):
    _check(tmp_path, capsys, EX1, *needles, extra=["--set", override])


def test_group_name_and_processes_together(tmp_path, capsys):
    _check(tmp_path, capsys, EX1, "process = 'g' and processes = 2",
           extra=["--set", 'agents.controller.process="g"', "--set", "agents.controller.processes=2"])


def test_a_process_of_a_wrong_type_names_the_controller(tmp_path, capsys):
    path = mixed_scenario(tmp_path, ['"g"', "1", "true", "false"])
    _check(tmp_path, capsys, path, "controller[c2].process = 1", "process group's name")


def test_a_group_named_after_another_controller(tmp_path, capsys):
    path = mixed_scenario(tmp_path, ['"c2"', "true", '"c2"', "false"])
    _check(tmp_path, capsys, path, "controller[c1].process = 'c2'", "not in the group")


def test_a_group_of_different_periods(tmp_path, capsys):
    path = mixed_scenario(tmp_path, ['"g"', '"g"', "true", "false"])
    text = path.read_text().replace('name = "c2"', 'name = "c2"\nperiod = 0.02', 1)
    path.write_text(text)
    _check(tmp_path, capsys, path, "controller[c2].process = 'g'", "period (0.02 s)",
           "controller 'c1' (0.01 s)")


def test_processes_on_a_single_controller(tmp_path, capsys):
    path = mixed_scenario(tmp_path, ['"g"', '"g"', "true", "false"])
    path.write_text(path.read_text().replace('name = "c2"', 'name = "c2"\nprocesses = 2', 1))
    _check(tmp_path, capsys, path, "processes")


def test_a_valid_grouping_checks(tmp_path, capsys):
    assert main(["check", str(EX1), "--set", "agents.controller.processes=3"]) == 0
    path = mixed_scenario(tmp_path, ['"g"', '"g"', "true", "false"])
    assert main(["check", str(path)]) == 0, capsys.readouterr().err
