"""Plug-ins a user writes: a `module:Class` file next to the scenario is found (in-process
and by a controller process over Zenoh) with the plain CLI run from another folder; a
missing module names the folders searched and the fixes; a plug-in's exception keeps its
one-line message and adds the full traceback (file and line) to run.json's error, shown
on the terminal with --debug."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from cosim.cli import main
from cosim.controller import load_controller_class
from cosim.errors import BadInput

SCENARIO = """
[simulation]
stop_time = 0.2
step = 0.01

[[plant]]
name = "p1"
fmu = "pendulum"
start = {{ q = 1.0 }}

[[controller]]
name = "c1"
plugin = "{plugin}"
plant = "p1"
process = {process}
parameters = {params}
sense = {{ y = "dq" }}
actuate = {{ u = "u" }}
"""

LAW = '''
from cosim.controller import Controller, Port
from {helper} import gain


class Damp(Controller):
    """u = -c y"""
    inputs = {{"y": Port()}}
    outputs = {{"u": Port()}}
    parameters = {{"c": 0.5}}

    def step(self, t, inputs):
        return {{"u": -gain(self.params["c"]) * inputs["y"]}}


class Fails(Controller):
    """Raises in its constructor, setup or step (at t >= 0.05), as `where` says."""
    inputs = {{"y": Port()}}
    outputs = {{"u": Port()}}
    parameters = {{"where": "step"}}

    def __init__(self, params=None):
        super().__init__(params)
        if self.params["where"] == "init":
            broken("init")

    def setup(self, context):
        if self.params["where"] == "setup":
            broken("setup")

    def step(self, t, inputs):
        if t >= 0.05:
            broken("step")
        return {{"u": 0.0}}


def broken(where):
    raise ValueError(f"broken in {{where}}")   # RAISE
'''


def make_case(tmp_path: Path, module: str, cls: str, process: bool = False, params: str = "{}"):
    """A scenario folder with `<module>.py` (and the helper it imports) next to the scenario,
    and another folder to run from. Returns (scenario, plug-in file, line of the raise, cwd)."""
    folder = tmp_path / "scenario"
    folder.mkdir()
    helper = f"{module}_helper"
    (folder / f"{helper}.py").write_text("def gain(c):\n    return c\n")
    plugin = folder / f"{module}.py"
    plugin.write_text(LAW.format(helper=helper))
    line = next(i for i, text in enumerate(plugin.read_text().splitlines(), 1) if "# RAISE" in text)
    scenario = folder / "s.toml"
    scenario.write_text(textwrap.dedent(SCENARIO.format(plugin=f"{module}:{cls}", params=params,
                                                        process=str(process).lower())))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    return scenario, plugin, line, elsewhere


def cosim_cli(args, cwd: Path, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """`python -m cosim.cli ARGS` as a user runs it: a fresh process, no tests/ on sys.path."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("carrier,process", [("inproc", False), ("zenoh", True)])
def test_plugin_next_to_the_scenario_runs_with_the_plain_cli(tmp_path, carrier, process):
    scenario, _, _, elsewhere = make_case(tmp_path, "mylaw", "Damp", process=process)
    out = tmp_path / "out"
    r = cosim_cli(["orchestrate", str(scenario), "--out", str(out), "--carrier", carrier, "--quiet"],
                  elsewhere)
    assert r.returncode == 0, r.stderr
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "complete" and run["rows"] == 21
    if process:                          # it really ran in its own process
        assert run["host_stats"]["c1"]["exit"] == 0 and run["host_stats"]["c1"]["carrier"] == "zenoh"


def test_a_missing_module_names_the_folders_searched_and_the_fixes(tmp_path, capsys, monkeypatch):
    scenario, _, _, elsewhere = make_case(tmp_path, "present", "Damp")
    scenario.write_text(scenario.read_text().replace("present:Damp", "absent_law:Damp"))
    monkeypatch.chdir(elsewhere)
    assert main(["check", str(scenario)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    for needle in ["controller[c1].plugin", "'absent_law'", str(scenario.parent.resolve()),
                   str(elsewhere.resolve()), "sys.path", "next to the scenario", "PYTHONPATH"]:
        assert needle in err, (needle, err)


def test_a_module_is_loaded_once_and_sys_path_stays_as_it_was(tmp_path):
    _, plugin, _, _ = make_case(tmp_path, "once_law", "Damp")
    path = list(sys.path)
    a = load_controller_class("once_law:Damp", search=[plugin.parent])
    b = load_controller_class("once_law:Damp", search=[tmp_path])       # already imported
    assert a is b and sys.modules["once_law"].__file__ == str(plugin.resolve())
    assert sys.path == path
    with pytest.raises(BadInput, match="not found in"):
        load_controller_class("never_written_law:Damp", search=[tmp_path])


def _traceback_checks(err: dict, plugin: Path, line: int, message: str):
    assert message in err["message"] and "\n" not in err["message"]      # the one line as before
    tb = err["traceback"]
    assert tb.startswith("Traceback") and f'File "{plugin.resolve()}", line {line}' in tb
    assert tb.rstrip().endswith(f"ValueError: {message}")


@pytest.mark.parametrize("carrier,process", [("inproc", False), ("zenoh", True)])
@pytest.mark.parametrize("where", ["step", "setup", "init"])
def test_a_plugin_exception_keeps_its_traceback(tmp_path, capsys, monkeypatch, carrier, process, where):
    module = f"fails_{carrier}_{where}"
    scenario, plugin, line, elsewhere = make_case(tmp_path, module, "Fails", process=process,
                                                  params=f'{{ where = "{where}" }}')
    monkeypatch.chdir(elsewhere)
    out = tmp_path / "out"
    code = main(["orchestrate", str(scenario), "--out", str(out), "--carrier", carrier, "--quiet"])
    err = capsys.readouterr().err
    assert code == 1
    assert f"broken in {where}" in err and "Traceback" not in err        # one line on the terminal
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "failed" and run["error"]["component"] == "c1"
    _traceback_checks(run["error"], plugin, line, f"broken in {where}")
    if where == "step":
        assert run["error"]["time"] == pytest.approx(0.05)

    # --debug: the same run also prints the plug-in's traceback
    code = main(["orchestrate", str(scenario), "--out", str(tmp_path / "out2"), "--carrier", carrier,
                 "--quiet", "--debug"])
    err = capsys.readouterr().err
    assert code == 1 and f'File "{plugin.resolve()}", line {line}' in err and "Traceback" in err
