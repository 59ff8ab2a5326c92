"""The one FMU driver of the FMU tests: one instance (CS or ME, FMI 2 or 3) of a plant FMU with
name-based get/set, state derivatives and captured log messages, driven through fmpy's low-level
FMI 2 / FMI 3 classes; plus `run_cs`, a fixed-step Co-Simulation loop with zero-order-hold inputs.

    plant = Plant(path, "CS", params={"L": 2.0}, start={"q": 0.5}).initialize()
    plant.step(0.0, 0.01); q, dq = plant.get("q", "dq"); plant.free()

`messages` holds the logged texts, `log` the same as (status, text) pairs (status 3 = fmiError)."""

from __future__ import annotations

from ctypes import c_double
from functools import lru_cache

import numpy as np
from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Model, FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
from fmpy.fmi3 import FMU3Model, FMU3Slave


@lru_cache(maxsize=None)
def _unpacked(path):
    return extract(str(path)), read_model_description(str(path))


class Plant:
    """One FMU instance (CS or ME) with name-based get/set and captured log messages."""

    def __init__(self, path, interface="CS", params=None, start=None, instance_name="plant", initialize=False):
        """params, then start values, are set before initialization; initialize=True also
        initializes (otherwise call `initialize()`, which returns the plant)."""
        unzipdir, md = _unpacked(str(path))
        self.md = md
        self.version = 2 if md.fmiVersion == "2.0" else 3
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.states = [d.variable.derivative.name for d in md.derivatives]
        self.messages: list[str] = []
        self.log: list[tuple[int, str]] = []
        self.interface = interface
        cls = {(2, "CS"): FMU2Slave, (2, "ME"): FMU2Model, (3, "CS"): FMU3Slave, (3, "ME"): FMU3Model}
        ident = (md.coSimulation if interface == "CS" else md.modelExchange).modelIdentifier
        self.fmu = cls[self.version, interface](guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=ident,
                                                instanceName=instance_name)
        if self.version == 2:
            self._callbacks = fmi2CallbackFunctions()
            self._callbacks.logger = fmi2CallbackLoggerTYPE(
                lambda env, name, status, cat, msg: self._record(status, msg))
            self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
            self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
            self.fmu.instantiate(callbacks=self._callbacks)
            self.fmu.setupExperiment(startTime=0.0)
        else:
            self.fmu.instantiate(logMessage=lambda env, status, cat, msg: self._record(status, msg))
        self.set(**(params or {}))
        self.set(**(start or {}))
        if initialize:
            self.initialize()

    def _record(self, status, message):
        text = message.decode()
        self.messages.append(text)
        self.log.append((int(status), text))

    def initialize(self):
        if self.version == 2:
            self.fmu.enterInitializationMode()
        else:
            self.fmu.enterInitializationMode(startTime=0.0)
        self.fmu.exitInitializationMode()
        if self.interface == "ME":
            if self.version == 2:
                self.fmu.newDiscreteStates()
            else:
                self.fmu.updateDiscreteStates()
            self.fmu.enterContinuousTimeMode()
        return self

    def set(self, **values):
        if values:
            refs = [self.vr[k] for k in values]
            (self.fmu.setReal if self.version == 2 else self.fmu.setFloat64)(refs, [float(v) for v in values.values()])

    def get(self, *names):
        refs = [self.vr[k] for k in names]
        return np.array((self.fmu.getReal if self.version == 2 else self.fmu.getFloat64)(refs))

    def step(self, t, h):
        self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)

    def set_states(self, x):
        nx = len(self.states)
        self.fmu.setContinuousStates((c_double * nx)(*x), nx)

    def derivatives(self, x):
        nx = len(self.states)
        self.set_states(x)
        dx = (c_double * nx)()
        if self.version == 2:
            self.fmu.getDerivatives(dx, nx)
        else:
            self.fmu.getContinuousStateDerivatives(dx, nx)
        return np.array(dx[:])

    def free(self):
        try:
            self.fmu.terminate()
        except FMICallException:
            pass
        self.fmu.freeInstance()


def run_cs(path, stop, comm_step, outputs, params=None, start=None, inputs=None):
    """Fixed communication steps with zero-order-hold inputs sampled at the start of each step.

    inputs(t) -> {name: value}. Returns (t, Y, U): Y[k] are the outputs at t[k]; U[k] the
    inputs held on [t[k], t[k+1]).
    """
    plant = Plant(path, "CS", params, start, initialize=True)
    n = int(round(stop / comm_step))
    t = np.arange(n + 1) * comm_step
    Y = np.empty((n + 1, len(outputs)))
    names = list(inputs(0.0)) if inputs else []
    U = np.zeros((n + 1, len(names)))
    try:
        Y[0] = plant.get(*outputs)
        for k in range(n):
            if inputs:
                u = inputs(t[k])
                U[k] = [u[name] for name in names]
                plant.set(**u)
            plant.step(t[k], comm_step)
            Y[k + 1] = plant.get(*outputs)
    finally:
        plant.free()
    return t, Y, U


def defaults(path):
    """Parameter name -> start value from the model description."""
    _, md = _unpacked(str(path))
    return {v.name: float(v.start) for v in md.modelVariables if v.causality == "parameter"}


def assert_rejected(path, params: dict, text: str) -> None:
    """Bad parameters: exitInitializationMode returns Error (status 3) and the FMU logs a line
    containing `text`."""
    import pytest
    plant = Plant(path, "CS", params)
    try:
        with pytest.raises(FMICallException) as info:
            plant.initialize()
        assert info.value.status == 3
        assert any(text in m for m in plant.messages), plant.messages
    finally:
        plant.free()
