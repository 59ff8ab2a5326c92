"""What an [agents] block resolves once per process instead of once per agent (installed
controller plug-ins, built-in FMU paths, model descriptions, unpacked folders) is seen
again when it changes: a newly installed plug-in, an edited model source, a rewritten FMU."""

from __future__ import annotations

import os
import shutil
import sys
import time

from cosim import build, controller, fmu_cache
from cosim.build import builtin_fmu

ROOT = build.sources_dir()


def _install(site, dist: str, name: str, target: str) -> None:
    """A distribution's metadata as pip leaves it: a .dist-info folder with entry points."""
    info = site / f"{dist}-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(f"[cosim.controllers]\n{name} = {target}\n")


def test_a_newly_installed_controller_plugin_is_found(tmp_path, monkeypatch):
    site = tmp_path / "site"
    site.mkdir()
    monkeypatch.setattr(sys, "path", [*sys.path, str(site)])
    before = controller.installed_controllers()
    assert "kuramoto" in before and "late_law" not in before
    assert controller.installed_controllers() is before             # unchanged: not scanned again
    _install(site, "late_pkg", "late_law", "controllers.kuramoto:Kuramoto")
    os.utime(site, ns=(time.time_ns(), time.time_ns() + 10**9))     # a coarse clock still moves
    assert controller.load_controller_class("late_law").__name__ == "Kuramoto"
    assert controller.available_controllers()["late_law"] == "controllers.kuramoto:Kuramoto"


def test_an_edited_model_source_is_looked_up_again(tmp_path, monkeypatch):
    src = tmp_path / "fmus"
    for part in ("glue", "phase_oscillator"):
        shutil.copytree(ROOT / part, src / part)
    monkeypatch.setenv(build.ENV_SOURCES, str(src))
    calls = []
    real = build.builtin_fmu

    def counted(ref, version=2, params=None):
        calls.append(ref)
        return real(ref, version, params)
    monkeypatch.setattr(build, "builtin_fmu", counted)
    first = fmu_cache.builtin_fmu("phase_oscillator", 2)
    assert fmu_cache.builtin_fmu("phase_oscillator", 2) == first and len(calls) == 1
    for edited in (src / "phase_oscillator" / "model.c", src / "glue" / "cosim_core.c"):
        st = edited.stat()                  # touched (same bytes: the same, cached FMU)
        os.utime(edited, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
        assert fmu_cache.builtin_fmu("phase_oscillator", 2) == first
    assert len(calls) == 3
    monkeypatch.setenv(build.ENV_PREBUILT, str(tmp_path))               # another setting
    fmu_cache.builtin_fmu("phase_oscillator", 2)
    assert len(calls) == 4


def test_a_rewritten_fmu_is_read_again(tmp_path):
    fmu = tmp_path / "plant.fmu"
    shutil.copy(builtin_fmu("pendulum", 2), fmu)
    a = fmu_cache.model_description(fmu)
    b = fmu_cache.model_description(fmu)
    assert a.modelName == "pendulum" and a.modelVariables is b.modelVariables     # parsed once
    b.coSimulation.canGetAndSetFMUstate = False           # one plant's flags are its own
    assert a.coSimulation.canGetAndSetFMUstate
    assert fmu_cache.model_description(fmu).coSimulation.canGetAndSetFMUstate
    folder = fmu_cache.unpacked(fmu, "plant[p].fmu")
    shutil.copy(builtin_fmu("point_mass", 2), fmu)        # same path, new content
    assert fmu_cache.model_description(fmu).modelName == "point_mass"
    again = fmu_cache.unpacked(fmu, "plant[p].fmu")
    assert again != folder and "point_mass" in (again / "modelDescription.xml").read_text()
