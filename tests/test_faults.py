"""Faults during a run: status failed, the component, variable and time named, rows kept."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cosim.recorder import recover
from cosim.run import run_scenario
from scenario_tools import results, run_json, write

CTRL = """
[simulation]
stop_time = 1.0
step = 0.001
flush_rows = 100

[[plant]]
name = "p1"
fmu = "pendulum"
start = {{ q = 1.0 }}

[[controller]]
name = "bad"
plugin = "plugins_for_tests:{cls}"
plant = "p1"
parameters = {{ t_fail = 0.5 }}
sense = {{ y = "dq" }}
actuate = {{ u = "u" }}
"""


@pytest.mark.parametrize("cls,needle", [("RaiseAt", "ZeroDivisionError"), ("NanAt", "not finite")])
def test_controller_fault_stops_the_run_and_keeps_rows(tmp_path, cls, needle):
    out = run_scenario(write(tmp_path, CTRL.format(cls=cls)), tmp_path / "o")
    assert out.status == "failed"
    err = out.run["error"]
    assert err["component"] == "bad" and err["time"] == pytest.approx(0.5)
    assert needle in err["message"]
    r = results(out.out_dir)
    assert len(r["time"]) == 500 and r["time"][-1] == pytest.approx(0.499)


def test_nan_from_a_plant_names_plant_variable_and_time(tmp_path):
    # q̈ = q / m with m = 1e-4: e^{100 t} overflows to inf within ~7 s
    text = """
    [simulation]
    stop_time = 20.0
    step = 0.01

    [[plant]]
    name = "runaway"
    fmu = "point_mass"
    parameters = { m = 1e-4 }
    start = { q = 1.0 }

    [[connection]]
    from = "runaway.q"
    to = "runaway.tau"
    """
    out = run_scenario(write(tmp_path, text), tmp_path / "o")
    assert out.status == "failed"
    err = out.run["error"]
    assert err["component"] == "runaway" and err["variable"] in ("q", "dq", "p", "V")
    assert 3.0 < err["time"] < 20.0
    r = results(out.out_dir)
    assert len(r["time"]) == round(err["time"] / 0.01)
    assert np.all(np.isfinite(r["runaway.q"]))


LONG = """
[simulation]
stop_time = 100000.0
step = 0.001
flush_rows = 1000
engine = "python"

[[plant]]
name = "p1"
fmu = "pendulum"
start = { q = 1.0 }
"""


def _start(tmp_path):
    path = write(tmp_path, LONG)
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parent.parent))
    # Ctrl-C in a terminal: SIGINT at its default, also when the suite itself runs as a
    # background job (a shell starts those with SIGINT ignored, and children inherit that)
    proc = subprocess.Popen([sys.executable, "-m", "cosim", "orchestrate", str(path), "--out",
                             str(tmp_path / "o"), "--quiet"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    parts = tmp_path / "o" / "results.parquet.parts"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and len(list(parts.glob("part-*.parquet"))) < 3:
        time.sleep(0.2)
    return proc


def test_killed_run_keeps_its_rows(tmp_path):
    proc = _start(tmp_path)
    try:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert recover(tmp_path / "o")
    r = results(tmp_path / "o")
    assert len(r["time"]) >= 3000 and len(r["time"]) % 1000 == 0
    assert np.all(np.diff(r["time"]) > 0)
    assert run_json(tmp_path / "o")["status"] == "killed"


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupted_run_is_marked_and_keeps_rows(tmp_path, sig):
    proc = _start(tmp_path)
    try:
        proc.send_signal(sig)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130
    run = run_json(tmp_path / "o")
    assert run["status"] == "interrupted"
    r = results(tmp_path / "o")
    assert len(r["time"]) == run["rows"] >= 3000
