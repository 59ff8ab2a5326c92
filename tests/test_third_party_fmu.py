"""FMUs cosim did not build run too: a container FMU made by fmpy's own tooling (its
binary is fmpy's), and a Model-Exchange-only FMU, against FMPy's own simulation."""

import uuid
import zipfile
from pathlib import Path

import numpy as np
from fmpy import read_model_description, simulate_fmu

from cosim.build import builtin_fmu
from cosim.run import run_scenario
from scenario_tools import results, write


def make_container(target: Path) -> Path:
    """An FMI 3 container FMU (fmpy.container_fmu) around the pendulum, exposing u, q, dq, L."""
    from fmpy.container_fmu import Configuration
    from fmpy.container_fmu.cli import create_container_fmu
    from fmpy.container_fmu.config import Component
    from fmpy.model_description import CoSimulation, ModelDescription, ModelVariable, Unknown

    inner = Path(builtin_fmu("pendulum", 3))
    imd = read_model_description(str(inner))
    iv = {v.name: v for v in imd.modelVariables}
    md = ModelDescription()
    md.fmiVersion = "3.0"
    md.modelName = "pendulum_container"
    md.instantiationToken = str(uuid.UUID(int=7))
    md.coSimulation = CoSimulation(modelIdentifier="container_fmu")
    md.coSimulation.fixedInternalStepSize = 0.001
    comp = Component(name="pendulum", filename=inner, modelDescription=imd)
    mapping = {}

    def var(name, causality, variability, start=None):
        v = ModelVariable(name=name, valueReference=0, type="Float64", causality=causality,
                          variability=variability)
        v.start = start
        md.modelVariables.append(v)
        if name != "time":
            mapping[v] = [(comp, iv[name])]
        return v

    var("time", "independent", "continuous")
    var("u", "input", "continuous", "0")
    q, dq = var("q", "output", "continuous"), var("dq", "output", "continuous")
    var("L", "parameter", "fixed", "1.0")
    md.outputs = [Unknown(variable=q), Unknown(variable=dq)]
    unz = target.parent / "container_unzipped"
    unz.mkdir(parents=True, exist_ok=True)
    create_container_fmu(Configuration(parallelDoStep=False, modelDescription=md, components=[comp],
                                       connections=[], variableMappings=mapping), unz, target)
    return target


def test_fmpy_container_fmu_equals_fmpy_simulation(tmp_path):
    fmu = make_container(tmp_path / "container.fmu")
    text = f"""
    [simulation]
    stop_time = 2.0
    step = 0.001

    [[plant]]
    name = "box"
    fmu = "{fmu}"
    parameters = {{ L = 2.0 }}
    """
    out = run_scenario(write(tmp_path, text), tmp_path / "o")
    assert out.status == "complete", out.run["error"]
    assert out.run["versions"]["fmus"]["box"]["fmi"] == "3.0"
    ref = simulate_fmu(str(fmu), stop_time=2.0, step_size=0.001, output_interval=0.001,
                       start_values={"L": 2.0}, output=["q", "dq"])
    r = results(out.out_dir)
    # same FMU, same communication points, same inputs: the same numbers
    np.testing.assert_allclose(r["box.q"], ref["q"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(r["box.dq"], ref["dq"], rtol=0, atol=1e-12)


def me_only(target: Path) -> Path:
    """The pendulum FMU with its Co-Simulation interface removed from the description."""
    src = Path(builtin_fmu("pendulum", 2))
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(target, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                text = data.decode()
                start = text.index("<CoSimulation")
                end = text.index(">", text.index("</CoSimulation>") if "</CoSimulation>" in text
                                 else text.index("/>", start)) + 1
                data = (text[:start] + text[end:]).encode()
            zout.writestr(item, data)
    return target


def test_model_exchange_only_fmu_runs_and_matches_cvode(tmp_path):
    fmu = me_only(tmp_path / "pendulum_me.fmu")
    md = read_model_description(str(fmu))
    assert md.coSimulation is None and md.modelExchange is not None
    text = f"""
    [simulation]
    stop_time = 5.0
    step = 0.01

    [[plant]]
    name = "p"
    fmu = "{fmu}"
    start = {{ q = 1.0 }}
    """
    out = run_scenario(write(tmp_path, text), tmp_path / "o")
    assert out.status == "complete", out.run["error"]
    assert out.run["resolved"]["plants"][0]["interface"] == "me"
    ref = simulate_fmu(str(fmu), stop_time=5.0, output_interval=0.01, start_values={"q": 1.0},
                       relative_tolerance=1e-10, output=["q"])
    # both integrators run at tolerances around 1e-10; 1e-7 leaves room for CVode's error control
    np.testing.assert_allclose(results(out.out_dir)["p.q"], ref["q"], atol=1e-7)
