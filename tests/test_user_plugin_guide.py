"""The user guide's own plug-in, written only from the guide: it loads from its folder with
the plain `cosim` command, gets its own energy ledger, and a failure in it is reported
with its traceback."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from test_docs_examples import blocks

COSIM = str(Path(sys.executable).with_name("cosim"))     # the console script a user runs


def guide_files() -> dict[str, str]:
    """The guide's files (blocks marked `<!-- docs-test: file NAME -->`)."""
    return dict(blocks("file"))


@pytest.fixture
def lab(tmp_path) -> Path:
    folder = tmp_path / "lab"
    folder.mkdir()
    files = guide_files()
    assert {"springs.py", "springs.toml"} <= set(files)
    for name, body in files.items():
        (folder / name).write_text(body)
    return folder


def orchestrate(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([COSIM, "orchestrate", *args, "--quiet"], cwd=cwd, capture_output=True,
                          text=True, timeout=300)


def test_guide_plugin_runs_with_its_own_energy_ledger(lab, tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    p = orchestrate(elsewhere, str(lab / "springs.toml"), "--out", str(tmp_path / "out"))
    assert p.returncode == 0, p.stderr
    assert "verdict: synchronized" in p.stdout
    m = json.loads((tmp_path / "out" / "run.json").read_text())["metrics"]
    ly = m["lyapunov"]
    assert ly["function"] == "Σ ½ m v² + Σ_e ¼ K w (q_i − q_j)²" and ly["monotone"] is True
    # L(0) by hand: ½·1·0.5² kinetic + ½ K [(0 − 1)² + (1 + 2)²] of the two springs
    assert ly["initial"] == pytest.approx(0.125 + 0.5 * 2.0 * (1.0 + 9.0), rel=1e-14)
    assert m["spread"]["final"] < 1e-6 and "momentum" not in m     # metrics() replaced it
    e = pq.read_table(tmp_path / "out" / "energy.parquet")
    cols = {c: e.column(c).to_numpy() for c in e.column_names}
    assert list(cols) == ["time", "L", "kinetic", "springs"]
    assert np.array_equal(cols["L"], cols["kinetic"] + cols["springs"])
    assert np.all(np.diff(cols["L"]) <= 1e-12 * cols["L"].max())


def test_guide_plugin_failure_reports_its_traceback(lab, tmp_path):
    """A bad gain makes the guide's `setup` raise: one line on the terminal, the plug-in's
    own file and line in run.json's traceback, rows kept."""
    p = orchestrate(tmp_path, str(lab / "springs.toml"), "--out", str(tmp_path / "out"),
                    "--set", 'agents.controller.parameters.K="stiff"')
    assert p.returncode == 1
    assert "Traceback" not in p.stderr and "ValueError" in p.stderr
    err = json.loads((tmp_path / "out" / "run.json").read_text())["error"]
    assert f'File "{lab / "springs.py"}", line ' in err["traceback"]
    assert "self.K, self.B = float(self.params" in err["traceback"]
