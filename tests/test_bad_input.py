"""Every user mistake: exit 2 and one line naming the file, the key, the value and a fix."""

import json

import pytest

from cosim.cli import main
from scenario_tools import write

BASE = """
[simulation]
stop_time = 0.1
step = 0.001

[[plant]]
name = "p1"
fmu = "pendulum"
start = { q = 1.0 }

[[controller]]
name = "c1"
plugin = "plugins_for_tests:Gain"
plant = "p1"
sense = { y = "dq" }
actuate = { u = "u" }
"""


def check(tmp_path, capsys, text, *needles, command="check", extra=()):
    path = write(tmp_path, text)
    code = main([command, str(path), *extra])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1, err
    for n in needles:
        assert n in err, err
    assert "Traceback" not in err
    assert str(path) in err          # the message names the file
    return err


def test_valid_base(tmp_path, capsys):
    assert main(["check", str(write(tmp_path, BASE))]) == 0
    out = capsys.readouterr().out
    assert "p1.dq->c1.y" in out and "c1.u->p1.u" in out


@pytest.mark.parametrize("old,new,needles", [
    ('step = 0.001', 'step = 0.001\nstop_tme = 1', ["simulation.stop_tme", 'did you mean "stop_time"']),
    ('step = 0.001', 'step = "fast"', ["simulation.step", "'fast'"]),
    ('fmu = "pendulum"', 'fmu = "pendulm"', ["plant[p1].fmu", 'did you mean "pendulum"']),
    ('fmu = "pendulum"', 'fmu = "missing/model.fmu"', ["plant[p1].fmu", "no such file"]),
    ('start = { q = 1.0 }', 'start = { qq = 1.0 }', ["plant[p1].start.qq", 'did you mean "q"']),
    ('sense = { y = "dq" }', 'sense = { y = "dqq" }', ["p1", "'dqq'", 'did you mean "dq"']),
    ('plugin = "plugins_for_tests:Gain"', 'plugin = "plugins_for_tests:Gian"',
     ["controller[c1].plugin", 'did you mean "Gain"']),
    ('plugin = "plugins_for_tests:Gain"', 'plugin = "output_snyc"', ["controller[c1].plugin", "output_snyc"]),
    ('plant = "p1"\n', 'plant = "p2"\n', ["controller[c1].plant", "'p2'"]),
    ('sense = { y = "dq" }', 'sense = { yy = "dq" }', ["c1", "'yy'", 'did you mean "y"']),
    ('sense = { y = "dq" }\n', '', ["input port 'y'", "not connected"]),
    ('step = 0.001', 'step = 0.001\n[network]\ndelay = 0.0004', []),
])
def test_scenario_mistakes(tmp_path, capsys, old, new, needles):
    text = BASE.replace(old, new)
    if not needles:   # the network default delay only applies to [[connection]] entries
        assert main(["check", str(write(tmp_path, text))]) == 0
        return
    check(tmp_path, capsys, text, *needles)


def test_connection_to_nothing(tmp_path, capsys):
    text = BASE + '\n[[connection]]\nfrom = "p1.q"\nto = "c9.y"\n'
    check(tmp_path, capsys, text, "connection[0].to", "'c9'", 'did you mean "c1"')


def test_delay_not_whole_ticks_and_negative(tmp_path, capsys):
    text = BASE.replace('sense = { y = "dq" }\n', '') + \
        '\n[[connection]]\nfrom = "p1.dq"\nto = "c1.y"\ndelay = 0.0005\n'
    check(tmp_path, capsys, text, "connection[0].delay", "0.0005", "whole number of ticks")
    text = text.replace("delay = 0.0005", "delay = -0.1")
    check(tmp_path, capsys, text, "connection[0].delay", "-0.1", ">= 0")


def test_set_override_is_validated(tmp_path, capsys):
    check(tmp_path, capsys, BASE, "plant[p1].parameters.Lx", 'did you mean "L"',
          extra=["--set", "plant.p1.parameters.Lx=2"])
    check(tmp_path, capsys, BASE, "--set plant.p9", extra=["--set", "plant.p9.fmu=x"])
    assert main(["check", str(write(tmp_path, BASE)), "--set", "plant.p1.parameters.L=2"]) == 0


def test_missing_file_and_bad_toml(tmp_path, capsys):
    assert main(["check", str(tmp_path / "nope.toml")]) == 2
    assert "no such scenario file" in capsys.readouterr().err
    check(tmp_path, capsys, "[simulation\nstop_time = 1", "not valid TOML")


def test_broken_fmu_file(tmp_path, capsys):
    (tmp_path / "broken.fmu").write_bytes(b"this is not a zip")
    text = BASE.replace('fmu = "pendulum"', f'fmu = "{tmp_path / "broken.fmu"}"')
    check(tmp_path, capsys, text, "plant[p1].fmu", "broken.fmu")


def test_bad_parameter_value_is_reported_by_the_fmu(tmp_path, capsys):
    text = BASE.replace('start = { q = 1.0 }', 'parameters = { L = -1.0 }')
    path = write(tmp_path, text)
    code = main(["orchestrate", str(path), "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "p1" in err and "L" in err and len(err.splitlines()) == 1
    run = json.loads((tmp_path / "o" / "run.json").read_text())
    assert run["status"] == "failed" and "invalid parameter" in run["error"]["message"]
    # cosim check initializes each plant once, so it catches this too
    assert main(["check", str(path)]) == 2
    assert "invalid parameter" in capsys.readouterr().err


AGENTS = """
[simulation]
stop_time = 0.1
step = 0.01

[agents]
n = 3
output = "dq"
input = "tau"
plant = { fmu = "point_mass", start = { dq = [1.0, 2.0, 3.0] } }
controller = { plugin = "output_sync" }

[agents.graph]
topology = "line"
"""


@pytest.mark.parametrize("text,needles", [
    (BASE.replace("step = 0.001", 'step = 0.001\nrecord = ["p1.q", "p1.q"]'), ["listed twice"]),
    (AGENTS.replace("n = 3", "n = 4"), ["agents.plant.start.dq", "needs 4 entries"]),
    (AGENTS.replace('topology = "line"', 'topology = "edges"\nedges = [[1, 2], [2, 1]]'), ["listed twice"]),
    (AGENTS.replace('topology = "line"', 'schedule_function = "plugins_for_tests:not_a_schedule"'),
     ["schedule_function", "edge list"]),
    (BASE + '\n[[connection]]\nfrom = "p1.q"\nto = "p1.u"\n', ["p1.u", "already driven"]),
    (BASE.replace('plugin = "plugins_for_tests:Gain"', 'plugin = "plugins_for_tests:BadInit"'),
     ["controller[c1]", "boom in init"]),
    (BASE.replace('sense = { y = "dq" }\n', '') +
     '\n[[connection]]\nfrom = "p1.dq"\nto = "c1.y"\ndelay = { model = "function", expr = "0.1 - 1" }\n',
     ["connection[0].delay", ">= 0"]),
    (BASE.replace("step = 0.001", "step = 0.001\nseed = -1"), ["simulation.seed"]),
    ("[simulation]\nstop_time = 1.0\nstep = 0.1\n", ["no plants"]),
])
def test_more_mistakes_found_by_check(tmp_path, capsys, text, needles):
    check(tmp_path, capsys, text, *needles)


def test_not_utf8_and_unwritable_out(tmp_path, capsys):
    bad = tmp_path / "latin.toml"
    bad.write_bytes(b"\xff\xfe[simulation]")
    assert main(["check", str(bad)]) == 2
    assert "UTF-8" in capsys.readouterr().err
    (tmp_path / "file").write_text("x")
    path = write(tmp_path, BASE)
    assert main(["orchestrate", str(path), "--out", str(tmp_path / "file"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("cls,needle", [("BadOutput", "not a number"), ("Exits", "SystemExit")])
def test_misbehaving_plugin_fails_the_run_cleanly(tmp_path, capsys, cls, needle):
    path = write(tmp_path, BASE.replace('plugins_for_tests:Gain', f'plugins_for_tests:{cls}'))
    code = main(["orchestrate", str(path), "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1 and needle in err
    run = json.loads((tmp_path / "o" / "run.json").read_text())
    assert run["status"] == "failed" and run["error"]["component"] == "c1"


def test_verdict_needs_agents_and_known_signals(tmp_path, capsys):
    check(tmp_path, capsys, BASE + '\n[verdict]\ntol = 0.1\n', "[verdict]", "[agents]")
    check(tmp_path, capsys, AGENTS + '\n[verdict]\nsignal = "dqq"\n', "verdict.signal", 'did you mean "dq"')
    assert main(["check", str(write(tmp_path, AGENTS + '\n[verdict]\nsignal = "q"\n'))]) == 0
