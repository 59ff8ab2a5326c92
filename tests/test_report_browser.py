"""The sweep report in a real browser: headless Chromium (Debian's package, installed by
.ci/run) renders report.html and the screenshot shows the stability map's colours — the
embedded images load without any file beside the page."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from cosim.cli import main

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
SCEN = Path(__file__).resolve().parents[1] / "scenarios" / "chopra_spong"


def _share(img: np.ndarray, rgb: tuple[int, int, int], tol: int = 12) -> float:
    """Fraction of the screenshot's pixels of colour `rgb` (0–255)."""
    px = (img[:, :, :3] * 255).round()
    return float((np.abs(px - np.array(rgb)).max(axis=2) <= tol).mean())


@pytest.mark.skipif(CHROMIUM is None, reason="no Chromium on this machine (CI installs Debian's "
                                             "chromium package; where that fails the page is not rendered)")
def test_report_renders_its_stability_map(tmp_path, capsys):
    import matplotlib.image as mpimg
    out = tmp_path / "map"
    assert main(["sweep", str(SCEN / "naive_delayed_spring.toml"), "--vary", "agents.graph.delay=0.3,1.0",
                 "--vary", "agents.controller.parameters.K=0.5,1.0", "--workers", "1", "--out", str(out)]) == 0
    page = out / "report.html"
    moved = tmp_path / "elsewhere" / "report.html"          # the page alone, without its folder
    moved.parent.mkdir()
    shutil.copy(page, moved)
    shot = tmp_path / "shot.png"
    subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                    "--disable-background-networking", "--disable-component-update", "--disable-sync",
                    f"--user-data-dir={tmp_path / 'profile'}", "--window-size=1000,1200",
                    f"--screenshot={shot}", moved.as_uri()],
                   check=True, timeout=120, capture_output=True)
    img = mpimg.imread(shot)
    assert img.shape[0] >= 1000 and img.shape[1] >= 900
    # the verdict colours of the map (diverged red, converged/bounded blue or yellow) are on screen
    assert _share(img, (214, 39, 40)) > 1e-4
    assert _share(img, (31, 119, 180)) + _share(img, (224, 176, 0)) > 1e-4
