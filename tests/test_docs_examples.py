"""The code examples of docs/user_guide.md run, so the guide cannot rot.

A fenced block directly below a marker line is tested:

    <!-- docs-test: scenario -->        a TOML scenario: it must pass `cosim check` and run
    <!-- docs-test: file NAME -->       saved as NAME in the working folder (e.g. a plug-in)
    <!-- docs-test: run ex1 -->         Python run in a folder holding runs/ex1, a short run
                                        of scenarios/chopra_spong/ex1_point_masses.toml

Every run is shortened with `--set simulation.stop_time=...`.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
import sys
from pathlib import Path

import pytest

from cosim.cli import main

ROOT = Path(__file__).resolve().parents[1]
GUIDE = ROOT / "docs" / "user_guide.md"
EX1 = ROOT / "scenarios" / "chopra_spong" / "ex1_point_masses.toml"
SHORT = "simulation.stop_time=2.0"

_BLOCK = re.compile(r"^<!-- docs-test: (?P<kind>\w+)(?: (?P<arg>\S+))? -->\n```(?P<lang>\w*)\n(?P<code>.*?)^```",
                    re.M | re.S)


def blocks(kind: str) -> list[tuple[str | None, str]]:
    """(argument, code) of every block of the guide marked `docs-test: kind`."""
    return [(m["arg"], m["code"]) for m in _BLOCK.finditer(GUIDE.read_text(encoding="utf-8"))
            if m["kind"] == kind]


def test_markers_are_well_formed():
    """Every marker sits directly above a fenced block, and the guide has each kind."""
    text = GUIDE.read_text(encoding="utf-8")
    assert text.count("<!-- docs-test:") == len(list(_BLOCK.finditer(text)))
    for kind in ("scenario", "file", "run"):
        assert blocks(kind), f"docs/user_guide.md has no '{kind}' example marked for testing"


def _orchestrate(scenario: Path, out: Path, *extra: str) -> dict:
    code = main(["orchestrate", str(scenario), "--out", str(out), "--set", SHORT, *extra])
    assert code == 0
    return json.loads((out / "run.json").read_text())


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.mark.parametrize("index", range(len(blocks("scenario"))))
def test_guide_scenario_runs(workdir, index):
    _, code = blocks("scenario")[index]
    path = workdir / "scenario.toml"
    path.write_text(code, encoding="utf-8")
    assert main(["check", str(path)]) == 0
    info = _orchestrate(path, workdir / "runs" / "guide")
    assert info["status"] == "complete"


@pytest.mark.parametrize("index", range(len(blocks("run"))))
def test_guide_python_reads_a_real_run(workdir, index):
    """The guide's results-reading code, against a short run of the shipped Example 1."""
    arg, code = blocks("run")[index]
    assert arg == "ex1", f"unknown run {arg!r}: add it to this test"
    _orchestrate(EX1, workdir / "runs" / "ex1")
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, f"{GUIDE}:docs-test run {arg}", "exec"), {"__name__": "__docs__"})
    assert out.getvalue().strip(), "the example prints what it computes"


def test_guide_controller_plugin_runs(workdir, monkeypatch):
    """The guide's plug-in file, used as `module:Class` in the shipped Example 1."""
    files = blocks("file")
    for name, code in files:
        (workdir / name).write_text(code, encoding="utf-8")
    monkeypatch.syspath_prepend(str(workdir))
    for name, _ in files:
        sys.modules.pop(Path(name).stem, None)
    plugin = "mylaws:SaturatedSync"
    assert any(name == "mylaws.py" for name, _ in files), "the guide's plug-in example is mylaws.py"
    try:
        info = _orchestrate(EX1, workdir / "runs" / "sat", "--set", f"agents.controller.plugin={plugin}")
    finally:
        sys.modules.pop("mylaws", None)
    assert info["status"] == "complete"
