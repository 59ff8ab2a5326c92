"""Plants: FMU instances stepped by the master.

One small class per way of stepping an FMU, all with the same face:

    plant.start(t0)                 instantiate, set parameters and start values, initialize
    plant.do_step(t, h)             advance from t to t + h
    plant.read() -> ndarray         current values of `plant.outputs` (a fresh array)
    plant.write(index, values)      set inputs `plant.inputs[index]`
    plant.save() / plant.restore(s) FMU state, where the FMU can
    plant.stop()                    terminate and free

Co-Simulation FMUs (FMI 2 and 3) are stepped through the raw FMI functions over
preallocated buffers: the per-call wrappers of fmpy cost more than a small FMU's step.
Model-Exchange-only FMUs are integrated inside the master (scipy, DOP853 with tight
tolerances) over each macro step; state events are not located, only checked at the
step end (documented limitation).
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from .errors import BadInput, RunFailure

STATUS = ["ok", "warning", "discard", "error", "fatal", "pending"]


@dataclass
class LogBook:
    """Collects an FMU's log messages so errors can quote them."""

    messages: list[str] = field(default_factory=list)

    def add(self, status: int, category: str, message: str) -> None:
        self.messages.append(f"[{STATUS[status] if 0 <= status < 6 else status}] {message}")
        del self.messages[:-20]

    def last(self) -> str:
        return self.messages[-1] if self.messages else ""


def _text(b) -> str:
    if b is None:
        return ""
    return b.decode("utf-8", "replace") if isinstance(b, bytes) else str(b)


def fmi2_callbacks(log: LogBook):
    """FMI 2 callbacks whose logger writes into `log` (kept alive by the caller)."""
    from fmpy import calloc, free
    from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                           fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

    def logger(env, instance, status, category, message):
        log.add(status, _text(category), _text(message))

    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(logger)
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    return cb


class FmuPlant:
    """Common parts: variables, parameter and start handling, error wording."""

    def __init__(self, name: str, path: str, md, unzipdir: str, parameters: dict, start: dict,
                 outputs: list[str], inputs: list[str]):
        self.name = name
        self.path = path
        self.md = md
        self.unzipdir = unzipdir
        self.parameters = parameters
        self.start_values = start
        self.outputs = outputs
        self.inputs = inputs
        self.vars = {v.name: v for v in md.modelVariables}
        self.log = LogBook()
        self.out_vr = [self.vars[n].valueReference for n in outputs]
        self.in_vr = [self.vars[n].valueReference for n in inputs]
        self.time = 0.0

    def fail(self, what: str, t: float | None = None, variable: str | None = None) -> RunFailure:
        msg = f"plant {self.name!r} ({self.path}): {what}"
        if t is not None:
            msg += f" at t = {t:g} s"
        if self.log.messages:
            msg += f"; the FMU logged: {self.log.last()}"
        return RunFailure(msg, component=self.name, variable=variable, time=t)

    def rejected(self, exc: Exception) -> BadInput:
        """Initialization failed: the FMU refused the scenario's parameters or start values
        (or cannot be instantiated) — the user's input, so exit code 2."""
        msg = f"plant[{self.name}] ({self.path}): the FMU rejected its setup: {exc}"
        if self.log.messages:
            msg += f"; the FMU logged: {self.log.last()}"
        if self.parameters or self.start_values:
            msg += f" (parameters {self.parameters}, start {self.start_values})"
        return BadInput(msg)

    def _initial_assignments(self) -> list[tuple[Any, Any]]:
        out = []
        for table in (self.parameters, self.start_values):
            for k, v in table.items():
                out.append((self.vars[k], v))
        return out

    def _input_buffer(self, vrs: list[int]):
        """Value-reference array and value buffer per input set, made once (hot path)."""
        key = tuple(vrs)
        cache = self.__dict__.setdefault("_inputs", {})
        entry = cache.get(key)
        if entry is None:
            buf = np.zeros(len(vrs))
            entry = ((ctypes.c_uint * len(vrs))(*vrs), len(vrs), buf,
                     buf.ctypes.data_as(ctypes.POINTER(ctypes.c_double)))
            cache[key] = entry
        return entry

    def check_outputs(self, values: np.ndarray, t: float) -> None:
        # one ufunc and one reduction, and no floating-point warning for NaN/±Inf
        if not np.isfinite(values).all():
            bad = int(np.flatnonzero(~np.isfinite(values))[0])
            raise self.fail(f"output {self.outputs[bad]!r} is {float(values[bad])}", t, self.outputs[bad])


class Fmi2CoSimPlant(FmuPlant):
    """FMI 2.0 Co-Simulation FMU."""

    def start(self, t0: float) -> None:
        from fmpy.fmi2 import FMU2Slave
        self.time = t0
        self._callbacks = fmi2_callbacks(self.log)
        try:
            self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzipdir,
                                 modelIdentifier=self.md.coSimulation.modelIdentifier,
                                 instanceName=self.name)
            self.fmu.instantiate(callbacks=self._callbacks, loggingOn=False)
            self.fmu.setupExperiment(startTime=t0)
            self._assign(self._initial_assignments())
            self.fmu.enterInitializationMode()
            self.fmu.exitInitializationMode()
        except Exception as exc:  # noqa: BLE001 - fmpy raises plain Exceptions
            raise self.rejected(exc) from None
        f = self.fmu._functions
        self._do_step = f["fmi2DoStep"]
        self._get = f["fmi2GetReal"]
        self._set = f["fmi2SetReal"]
        self._c = self.fmu.component
        self._out_vr = (ctypes.c_uint * len(self.out_vr))(*self.out_vr)
        self._out_buf = np.zeros(len(self.out_vr))
        self._out_ptr = self._out_buf.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        self._n_out = len(self.out_vr)

    def _assign(self, pairs) -> None:
        for var, value in pairs:
            vr = [var.valueReference]
            t = var.type
            if t == "Real":
                self.fmu.setReal(vr, [float(value)])
            elif t in ("Integer", "Enumeration"):
                self.fmu.setInteger(vr, [int(value)])
            elif t == "Boolean":
                self.fmu.setBoolean(vr, [bool(value)])
            elif t == "String":
                self.fmu.setString(vr, [str(value)])

    def do_step(self, t: float, h: float) -> None:
        status = self._do_step(self._c, t, h, 1)
        if status > 1:
            raise self.fail(f"fmi2DoStep returned {STATUS[status] if status < 6 else status}", t)
        self.time = t + h

    def read(self) -> np.ndarray:
        status = self._get(self._c, self._out_vr, self._n_out, self._out_ptr)
        if status > 1:
            raise self.fail(f"fmi2GetReal returned {STATUS[status]}", self.time)
        return self._out_buf.copy()

    def write(self, vrs: list[int], values: np.ndarray) -> None:
        arr, n, buf, ptr = self._input_buffer(vrs)
        buf[:] = values
        status = self._set(self._c, arr, n, ptr)
        if status > 1:
            raise self.fail(f"fmi2SetReal returned {STATUS[status]}", self.time)

    def save(self):
        return self.fmu.getFMUstate() if self.md.coSimulation.canGetAndSetFMUstate else None

    def restore(self, state) -> None:
        self.fmu.setFMUstate(state)

    def stop(self) -> None:
        fmu = getattr(self, "fmu", None)
        if fmu is None:
            return
        try:
            fmu.terminate()
        except Exception:  # noqa: BLE001 - best effort at shutdown
            pass
        try:
            fmu.freeInstance()
        except Exception:  # noqa: BLE001
            pass
        self.fmu = None

    # raw handles for the compiled stepping loop (cosim.kernel)
    def raw_handles(self) -> dict:
        cast = lambda f: ctypes.cast(f, ctypes.c_void_p).value
        return {"kind": 2, "component": self._c,
                "do_step": cast(self._do_step), "get": cast(self._get), "set": cast(self._set)}


class Fmi3CoSimPlant(FmuPlant):
    """FMI 3.0 Co-Simulation FMU."""

    def start(self, t0: float) -> None:
        from fmpy.fmi3 import FMU3Slave
        self.time = t0
        def logger(env, status, category, message):
            self.log.add(status, _text(category), _text(message))

        try:
            self.fmu = FMU3Slave(guid=self.md.guid, unzipDirectory=self.unzipdir,
                                 modelIdentifier=self.md.coSimulation.modelIdentifier,
                                 instanceName=self.name)
            self.fmu.instantiate(loggingOn=False, logMessage=logger)
            self.fmu.enterInitializationMode(startTime=t0)
            self._assign(self._initial_assignments())
            self.fmu.exitInitializationMode()
        except Exception as exc:  # noqa: BLE001
            raise self.rejected(exc) from None
        f = self.fmu._functions
        self._do_step = f["fmi3DoStep"]
        self._get = f["fmi3GetFloat64"]
        self._set = f["fmi3SetFloat64"]
        self._c = self.fmu.component
        self._out_vr = (ctypes.c_uint * len(self.out_vr))(*self.out_vr)
        self._out_buf = np.zeros(len(self.out_vr))
        self._out_ptr = self._out_buf.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        self._n_out = len(self.out_vr)
        self._flags = [ctypes.c_bool() for _ in range(3)]
        self._last = ctypes.c_double()

    def _assign(self, pairs) -> None:
        for var, value in pairs:
            vr = [var.valueReference]
            t = var.type
            if t in ("Float64", "Float32"):
                getattr(self.fmu, f"set{t}")(vr, [float(value)])
            elif t.startswith("Int") or t.startswith("UInt") or t == "Enumeration":
                getattr(self.fmu, f"set{'Int64' if t == 'Enumeration' else t}")(vr, [int(value)])
            elif t == "Boolean":
                self.fmu.setBoolean(vr, [bool(value)])
            elif t == "String":
                self.fmu.setString(vr, [str(value)])

    def do_step(self, t: float, h: float) -> None:
        e, term, early = self._flags
        status = self._do_step(self._c, t, h, True, ctypes.byref(e), ctypes.byref(term),
                               ctypes.byref(early), ctypes.byref(self._last))
        if status > 1:
            raise self.fail(f"fmi3DoStep returned {STATUS[status] if status < 6 else status}", t)
        if term.value:
            raise self.fail("the FMU asked to terminate the simulation", t)
        self.time = t + h

    def read(self) -> np.ndarray:
        status = self._get(self._c, self._out_vr, self._n_out, self._out_ptr, self._n_out)
        if status > 1:
            raise self.fail(f"fmi3GetFloat64 returned {STATUS[status]}", self.time)
        return self._out_buf.copy()

    def write(self, vrs: list[int], values: np.ndarray) -> None:
        arr, n, buf, ptr = self._input_buffer(vrs)
        buf[:] = values
        status = self._set(self._c, arr, n, ptr, n)
        if status > 1:
            raise self.fail(f"fmi3SetFloat64 returned {STATUS[status]}", self.time)

    def save(self):
        return self.fmu.getFMUState() if self.md.coSimulation.canGetAndSetFMUstate else None

    def restore(self, state) -> None:
        self.fmu.setFMUState(state)

    stop = Fmi2CoSimPlant.stop

    def raw_handles(self) -> dict:
        cast = lambda f: ctypes.cast(f, ctypes.c_void_p).value
        return {"kind": 3, "component": self._c,
                "do_step": cast(self._do_step), "get": cast(self._get), "set": cast(self._set)}


class ModelExchangePlant(FmuPlant):
    """A Model-Exchange FMU (FMI 2 or 3) integrated by scipy over each macro step."""

    method = "DOP853"
    rtol = 1e-10
    atol = 1e-12

    def start(self, t0: float) -> None:
        self.time = t0
        v = self.md.fmiVersion
        self.fmi3 = v.startswith("3")
        try:
            if self.fmi3:
                from fmpy.fmi3 import FMU3Model
                self.fmu = FMU3Model(guid=self.md.guid, unzipDirectory=self.unzipdir,
                                     modelIdentifier=self.md.modelExchange.modelIdentifier,
                                     instanceName=self.name)

                def logger(env, status, category, message):
                    self.log.add(status, _text(category), _text(message))
                self.fmu.instantiate(loggingOn=False, logMessage=logger)
                self.fmu.enterInitializationMode(startTime=t0)
                self._assign3(self._initial_assignments())
                self.fmu.exitInitializationMode()
                self._event_update()
                self.fmu.enterContinuousTimeMode()
            else:
                from fmpy.fmi2 import FMU2Model
                self.fmu = FMU2Model(guid=self.md.guid, unzipDirectory=self.unzipdir,
                                     modelIdentifier=self.md.modelExchange.modelIdentifier,
                                     instanceName=self.name)
                self._callbacks = fmi2_callbacks(self.log)
                self.fmu.instantiate(callbacks=self._callbacks, loggingOn=False)
                self.fmu.setupExperiment(startTime=t0)
                Fmi2CoSimPlant._assign(self, self._initial_assignments())
                self.fmu.enterInitializationMode()
                self.fmu.exitInitializationMode()
                self._event_update()
                self.fmu.enterContinuousTimeMode()
        except RunFailure:
            raise
        except Exception as exc:  # noqa: BLE001
            raise self.rejected(exc) from None
        self.nx = self.md.numberOfContinuousStates
        self._x = np.zeros(self.nx)
        self._dx = np.zeros(self.nx)
        self._xp = self._x.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        self._dxp = self._dx.ctypes.data_as(ctypes.POINTER(ctypes.c_double))

    _assign3 = Fmi3CoSimPlant._assign

    def _event_update(self) -> None:
        # after initialization the FMU is in event mode: iterate to a fixed point
        update = self.fmu.updateDiscreteStates if self.fmi3 else self.fmu.newDiscreteStates
        for _ in range(100):
            flags = update()
            if flags[1]:
                raise self.fail("the FMU asked to terminate during initialization", self.time)
            if not flags[0]:
                break

    def _states(self) -> np.ndarray:
        self.fmu.getContinuousStates(self._xp, self.nx)
        return self._x.copy()

    def _rhs(self, t: float, x: np.ndarray) -> np.ndarray:
        self.fmu.setTime(t)
        xx = np.ascontiguousarray(x, dtype=float)
        self.fmu.setContinuousStates(xx.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), self.nx)
        if self.fmi3:
            self.fmu.getContinuousStateDerivatives(self._dxp, self.nx)
        else:
            self.fmu.getDerivatives(self._dxp, self.nx)
        return self._dx.copy()

    def do_step(self, t: float, h: float) -> None:
        from scipy.integrate import solve_ivp
        try:
            if self.nx:
                sol = solve_ivp(self._rhs, (t, t + h), self._states(), method=self.method,
                                rtol=self.rtol, atol=self.atol)
                if not sol.success:
                    raise self.fail(f"the integrator failed: {sol.message}", t)
                self._rhs(t + h, sol.y[:, -1])
            else:
                self.fmu.setTime(t + h)
            self.fmu.completedIntegratorStep()
        except RunFailure:
            raise
        except Exception as exc:  # noqa: BLE001
            raise self.fail(f"stepping failed: {exc}", t) from None
        self.time = t + h

    def read(self) -> np.ndarray:
        if self.fmi3:
            return np.array(self.fmu.getFloat64(self.out_vr), dtype=float)
        return np.array(self.fmu.getReal(self.out_vr), dtype=float)

    def write(self, vrs: list[int], values: np.ndarray) -> None:
        vals = [float(v) for v in values]
        if self.fmi3:
            self.fmu.setFloat64(vrs, vals)
        else:
            self.fmu.setReal(vrs, vals)

    def save(self):
        return None

    def restore(self, state) -> None:
        raise RuntimeError("state restore of Model-Exchange plants is not supported")

    stop = Fmi2CoSimPlant.stop


def make_plant(spec) -> FmuPlant:
    """A plant object for a resolved plant spec (cosim.resolve.PlantPlan)."""
    cls: Callable[..., FmuPlant]
    if spec.interface == "me":
        cls = ModelExchangePlant
    elif spec.fmi_version == 3:
        cls = Fmi3CoSimPlant
    else:
        cls = Fmi2CoSimPlant
    return cls(spec.name, str(spec.fmu_path), spec.md, spec.unzipdir, spec.parameters,
               spec.start, spec.outputs, spec.inputs)


def probe(plan) -> None:
    """Instantiate and initialize every plant once (then free it): the FMU itself checks
    the scenario's parameters and start values. Raises BadInput for the first refusal."""
    for spec in plan.plants:
        plant = make_plant(spec)
        try:
            plant.start(plan.start_time)
        finally:
            plant.stop()


__all__ = ["make_plant", "probe", "FmuPlant", "Fmi2CoSimPlant", "Fmi3CoSimPlant",
           "ModelExchangePlant"]
