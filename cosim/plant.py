"""Plants: FMU instances stepped by the master.

One small class per way of stepping an FMU, all with the same face:

    plant.start(t0)                 instantiate, set parameters and start values, initialize
    plant.do_step(t, h)             advance from t to t + h
    plant.read() -> ndarray         current values of the numeric `plant.outputs` (float64)
    plant.read_text() -> list       current String/Binary outputs (`plant.text_outputs`)
    plant.write(positions, values)  set inputs `plant.inputs[positions]`
    plant.save() / plant.restore(s) FMU state, where the FMU can
    plant.stop()                    terminate and free

Variables of every FMI type are read and set through the FMU's own C functions over
preallocated buffers (cosim.fmi_io); fmpy's per-call wrappers cost more than a small
FMU's step. `doStep` and `completedIntegratorStep` always pass
noSetFMUStatePriorToCurrentPoint = false: the master may roll an FMU back (checkpoints,
algebraic loops), and the FMI standard forbids that after a `true`.

Model-Exchange-only FMUs are integrated inside the master (scipy, DOP853 with tight
tolerances) over each macro step; state events are located by root finding on the
FMU's event indicators, time events by stopping the integration at the FMU's next
event time, and each event is handled by the FMI event iteration.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .errors import BadInput, RunFailure
from .fmi_io import Readout, TextReadout, VariableIO, Writer, status_name

STATUS = ["ok", "warning", "discard", "error", "fatal", "pending"]
NO_SET_PRIOR = False     # see the module docstring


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
    """Common parts: variables, parameter and start handling, typed I/O, error wording."""

    def __init__(self, spec):
        self.spec = spec
        self.name = spec.name
        self.path = str(spec.fmu_path)
        self.md = spec.md
        self.unzipdir = spec.unzipdir
        self.parameters = spec.parameters
        self.start_values = spec.start
        self.outputs = spec.outputs
        self.inputs = spec.inputs
        self.text_outputs = spec.text_outputs
        self.elements = spec.elements
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.fmi3 = self.md.fmiVersion.startswith("3")
        self.log = LogBook()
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

    def _bind_io(self) -> None:
        """Typed get/set over the instance just made (before initialization)."""
        self.io = VariableIO(self.fmu.dll, self.fmu.component, self.fmi3,
                             lambda what: self.fail(what, self.time))

    def _assign_initial(self) -> None:
        for table in (self.parameters, self.start_values):
            for k, v in table.items():
                var = self.vars[k]
                self.io.set_value(var, self.elements[_first(self, k)].type, v)

    def _bind_signals(self) -> None:
        """Buffers of the outputs and inputs, after initialization."""
        els = self.elements
        self._readout = Readout(self.io, [els[n] for n in self.outputs])
        self._text = TextReadout(self.io, [els[n] for n in self.text_outputs])
        initial = Readout(self.io, [els[n] for n in self.inputs]).read() if self.inputs else np.zeros(0)
        self._writer = Writer(self.io, [els[n] for n in self.inputs], initial)

    def read(self) -> np.ndarray:
        return self._readout.read()

    def read_text(self) -> list:
        return self._text.read()

    def write(self, positions, values: np.ndarray) -> None:
        self._writer.write(positions, values)

    def check_outputs(self, values: np.ndarray, t: float) -> None:
        # one ufunc and one reduction, and no floating-point warning for NaN/±Inf
        if not np.isfinite(values).all():
            bad = int(np.flatnonzero(~np.isfinite(values))[0])
            raise self.fail(f"output {self.outputs[bad]!r} is {float(values[bad])}", t, self.outputs[bad])

    def _raw(self, name: str, restype, argtypes):
        f = self.fmu.dll[name]
        f.restype, f.argtypes = restype, argtypes
        return f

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

    @property
    def can_save(self) -> bool:
        caps = self.md.coSimulation if self.spec.interface == "cs" else self.md.modelExchange
        return bool(caps is not None and caps.canGetAndSetFMUstate)

    def save(self):
        if not self.can_save:
            return None
        return self.fmu.getFMUState() if self.fmi3 else self.fmu.getFMUstate()

    def restore(self, state) -> None:
        if self.fmi3:
            self.fmu.setFMUState(state)
        else:
            self.fmu.setFMUstate(state)


def _first(plant: FmuPlant, var_name: str) -> str:
    return var_name if var_name in plant.elements else f"{var_name}[0]"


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
            self._bind_io()
            self.fmu.setupExperiment(startTime=t0)
            self._assign_initial()
            self.fmu.enterInitializationMode()
            self.fmu.exitInitializationMode()
            self._bind_signals()
        except Exception as exc:  # noqa: BLE001 - fmpy raises plain Exceptions
            raise self.rejected(exc) from None
        self._do_step = self._raw("fmi2DoStep", ctypes.c_int,
                                  [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int])
        self._c = self.fmu.component

    def do_step(self, t: float, h: float) -> None:
        status = self._do_step(self._c, t, h, int(NO_SET_PRIOR))
        if status > 1:
            raise self.fail(f"fmi2DoStep returned {status_name(status)}", t)
        self.time = t + h

    # raw handles for the compiled stepping loop (cosim.kernel): Float64 scalars only
    def raw_handles(self) -> dict:
        from .fmi_types import FMI2_TYPES
        cast = lambda f: ctypes.cast(f, ctypes.c_void_p).value
        real = FMI2_TYPES["Real"]
        return {"kind": 2, "component": self._c, "do_step": cast(self._do_step),
                "get": cast(self.io.function("Get", real)), "set": cast(self.io.function("Set", real))}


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
            self._bind_io()
            self._assign_initial()
            self.fmu.enterInitializationMode(startTime=t0)
            self.fmu.exitInitializationMode()
            self._bind_signals()
        except Exception as exc:  # noqa: BLE001
            raise self.rejected(exc) from None
        b = ctypes.POINTER(ctypes.c_bool)
        self._do_step = self._raw("fmi3DoStep", ctypes.c_int,
                                  [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_bool,
                                   b, b, b, ctypes.POINTER(ctypes.c_double)])
        self._c = self.fmu.component
        self._flags = [ctypes.c_bool() for _ in range(3)]
        self._last = ctypes.c_double()

    def do_step(self, t: float, h: float) -> None:
        e, term, early = self._flags
        status = self._do_step(self._c, t, h, NO_SET_PRIOR, ctypes.byref(e), ctypes.byref(term),
                               ctypes.byref(early), ctypes.byref(self._last))
        if status > 1:
            raise self.fail(f"fmi3DoStep returned {status_name(status)}", t)
        if term.value:
            raise self.fail("the FMU asked to terminate the simulation", t)
        self.time = t + h

    def raw_handles(self) -> dict:
        from .fmi_types import FMI3_TYPES
        cast = lambda f: ctypes.cast(f, ctypes.c_void_p).value
        real = FMI3_TYPES["Float64"]
        return {"kind": 3, "component": self._c, "do_step": cast(self._do_step),
                "get": cast(self.io.function("Get", real)), "set": cast(self.io.function("Set", real))}


class ModelExchangePlant(FmuPlant):
    """A Model-Exchange FMU (FMI 2 or 3) integrated by scipy over each macro step, with
    its time and state events."""

    method = "DOP853"
    rtol = 1e-10
    atol = 1e-12
    max_events = 10_000      # per macro step: more is chattering (a Zeno model)

    def start(self, t0: float) -> None:
        self.time = t0
        try:
            if self.fmi3:
                from fmpy.fmi3 import FMU3Model
                self.fmu = FMU3Model(guid=self.md.guid, unzipDirectory=self.unzipdir,
                                     modelIdentifier=self.md.modelExchange.modelIdentifier,
                                     instanceName=self.name)

                def logger(env, status, category, message):
                    self.log.add(status, _text(category), _text(message))
                self.fmu.instantiate(loggingOn=False, logMessage=logger)
                self._bind_io()
                self._assign_initial()
                self.fmu.enterInitializationMode(startTime=t0)
                self.fmu.exitInitializationMode()
            else:
                from fmpy.fmi2 import FMU2Model
                self.fmu = FMU2Model(guid=self.md.guid, unzipDirectory=self.unzipdir,
                                     modelIdentifier=self.md.modelExchange.modelIdentifier,
                                     instanceName=self.name)
                self._callbacks = fmi2_callbacks(self.log)
                self.fmu.instantiate(callbacks=self._callbacks, loggingOn=False)
                self._bind_io()
                self.fmu.setupExperiment(startTime=t0)
                self._assign_initial()
                self.fmu.enterInitializationMode()
                self.fmu.exitInitializationMode()
            self.next_event = np.inf
            self._event_iteration()          # initialization ends in event mode
            self.fmu.enterContinuousTimeMode()
            self._bind_signals()
        except RunFailure:
            raise
        except Exception as exc:  # noqa: BLE001
            raise self.rejected(exc) from None
        self.nx = self.md.numberOfContinuousStates
        self.nz = self.md.numberOfEventIndicators or 0
        self._x = np.zeros(self.nx)
        self._dx = np.zeros(self.nx)
        self._z = np.zeros(self.nz)
        self._xp = self._x.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        self._dxp = self._dx.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        self._zp = self._z.ctypes.data_as(ctypes.POINTER(ctypes.c_double))

    def _event_iteration(self) -> None:
        """In event mode: update the discrete states until they settle."""
        update = self.fmu.updateDiscreteStates if self.fmi3 else self.fmu.newDiscreteStates
        for _ in range(1000):
            more, terminate, _nom, _vals, time_defined, next_time = update()
            if terminate:
                raise self.fail("the FMU asked to terminate the simulation", self.time)
            if not more:
                self.next_event = next_time if time_defined else np.inf
                return
        raise self.fail("the event iteration did not settle in 1000 updates", self.time)

    def _event(self, t: float) -> None:
        """Handle an event at t: event mode, iteration, back to continuous time."""
        self.fmu.enterEventMode()
        self.time = t
        self._event_iteration()
        self.fmu.enterContinuousTimeMode()

    def _states(self) -> np.ndarray:
        self.fmu.getContinuousStates(self._xp, self.nx)
        return self._x.copy()

    def _set(self, t: float, x: np.ndarray) -> None:
        self.fmu.setTime(t)
        if self.nx:
            xx = np.ascontiguousarray(x, dtype=float)
            self.fmu.setContinuousStates(xx.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), self.nx)

    def _rhs(self, t: float, x: np.ndarray) -> np.ndarray:
        self._set(t, x)
        if self.fmi3:
            self.fmu.getContinuousStateDerivatives(self._dxp, self.nx)
        else:
            self.fmu.getDerivatives(self._dxp, self.nx)
        return self._dx.copy()

    def _indicators(self, t: float, x: np.ndarray) -> np.ndarray:
        self._set(t, x)
        self.fmu.getEventIndicators(self._zp, self.nz)
        return self._z.copy()

    def do_step(self, t: float, h: float) -> None:
        try:
            self._integrate(t, t + h)
        except RunFailure:
            raise
        except Exception as exc:  # noqa: BLE001
            raise self.fail(f"stepping failed: {exc}", t) from None
        self.time = t + h

    def _integrate(self, t0: float, t1: float) -> None:
        from scipy.integrate import solve_ivp
        t = t0
        for _ in range(self.max_events):
            stop = min(t1, self.next_event)
            if self.nx and stop > t:
                ref = self._reference_signs(t) if self.nz else None
                events = [self._crossing(i, ref[i]) for i in range(self.nz)]
                sol = solve_ivp(self._rhs, (t, stop), self._states(), method=self.method,
                                rtol=self.rtol, atol=self.atol, events=events or None,
                                dense_output=bool(events))
                if sol.status < 0:
                    raise self.fail(f"the integrator failed: {sol.message}", t)
                if sol.status == 1:                          # a state event
                    te = min(ts[0] for ts in sol.t_events if len(ts))
                    te, xe = self._past_crossing(sol, te, ref, stop)
                    self._set(te, xe)
                    self._completed()
                    self._event(te)
                    t = te
                    continue
                self._set(stop, sol.y[:, -1])
            else:
                self.fmu.setTime(stop)
            step_event = self._completed()
            t = stop
            if step_event or t >= self.next_event:
                self._event(t)
            if t >= t1:
                return
        raise self.fail(f"more than {self.max_events} events within one step", t0)

    def _reference_signs(self, t: float) -> np.ndarray:
        """The side of zero each indicator is on at t. An indicator exactly on zero (just
        after an event, like a ball on the floor) takes the side it moves to, found a
        tiny explicit step ahead, so that leaving zero is not mistaken for a crossing."""
        x = self._states()
        z = self._indicators(t, x)
        if np.any(z == 0):
            dt = 1e-9 * max(1.0, abs(t))
            ahead = self._indicators(t + dt, x + dt * self._rhs(t, x))
            z = np.where(z == 0, ahead, z)
            self._set(t, x)
        return np.where(z >= 0, 1.0, -1.0)

    def _crossing(self, i: int, sign: float):
        def g(t, x):
            return self._indicators(t, x)[i] * sign
        g.terminal = True
        g.direction = -1        # only leaving the reference side is an event
        return g

    def _past_crossing(self, sol, te: float, ref: np.ndarray, stop: float):
        """The root finder's time may sit just before the sign change; the FMU must see
        its indicator changed (as after CVODE's root return), so move to the first time
        at or after te where an indicator has left its side."""
        for k in range(60):
            x = sol.sol(te)
            if np.any(self._indicators(te, x) * ref <= 0) or te >= stop:
                return te, x
            te = min(stop, te + max(abs(te), 1.0) * 2.0 ** (k - 52))
        return te, sol.sol(te)

    def save(self):
        # the next time event lives here, not in the FMU: it is part of the state
        s = super().save()
        return None if s is None else (s, self.next_event)

    def restore(self, state) -> None:
        s, self.next_event = state
        super().restore(s)

    def _completed(self) -> bool:
        enter, terminate = self.fmu.completedIntegratorStep(NO_SET_PRIOR)
        if terminate:
            raise self.fail("the FMU asked to terminate the simulation", self.time)
        return bool(enter)


def make_plant(spec) -> FmuPlant:
    """A plant object for a resolved plant spec (cosim.resolve.PlantPlan)."""
    cls: Callable[..., FmuPlant]
    if spec.interface == "me":
        cls = ModelExchangePlant
    elif spec.fmi_version == 3:
        cls = Fmi3CoSimPlant
    else:
        cls = Fmi2CoSimPlant
    return cls(spec)


def start_plants(specs, t0: float, started: list) -> None:
    """Make and start a plant for each resolved spec, appending it to `started` before it
    starts (a failure leaves what started for the caller to stop). The garbage collector
    is paused meanwhile: every FMU instance adds ~500 objects (fmpy's FMI wrappers), and
    while a thousand start, the collector's full passes over the growing heap cost more
    than the FMUs themselves; starting plants makes no garbage cycles worth collecting."""
    import gc
    was_on = gc.isenabled()
    gc.disable()
    try:
        for spec in specs:
            plant = make_plant(spec)
            started.append(plant)
            plant.start(t0)
    finally:
        if was_on:
            gc.enable()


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
