"""Controller plug-ins used by the tests, as ``"plugins_for_tests:Name"``.

In-process runs find this module on sys.path (pytest puts tests/ there); controller
processes are given this folder explicitly: `RemoteControllers(..., plugin_path=[TESTS])`
or a scenario resolved with tests/ as its folder or working directory.
"""

import math
import os
import signal
import time
from pathlib import Path

import numpy as np

from cosim.controller import Controller, Port

TESTS = Path(__file__).resolve().parent       # the plug-in search path of these plug-ins


class Gain(Controller):
    """u = k * y"""
    inputs = {"y": Port("input")}
    outputs = {"u": Port("output")}
    parameters = {"k": 1.0}

    def step(self, t, inputs):
        return {"u": self.params["k"] * inputs["y"]}


class RaiseAt(Controller):
    """Passes y through, raises at t >= t_fail."""
    inputs = {"y": Port()}
    outputs = {"u": Port()}
    parameters = {"t_fail": 0.5}

    def step(self, t, inputs):
        if t >= self.params["t_fail"]:
            raise ZeroDivisionError("deliberate failure")
        return {"u": 0.0}


class NanAt(Controller):
    inputs = {"y": Port()}
    outputs = {"u": Port()}
    parameters = {"t_fail": 0.5}

    def step(self, t, inputs):
        return {"u": math.nan if t >= self.params["t_fail"] else 0.0}


class Echo(Controller):
    """Outputs the input it was given (None → -1), to observe initial-history conventions."""
    inputs = {"y": Port()}
    outputs = {"u": Port()}

    def step(self, t, inputs):
        y = inputs["y"]
        return {"u": -1.0 if y is None else y}


class BadOutput(Controller):
    """Returns a string where a number is due."""
    inputs = {"y": Port()}
    outputs = {"u": Port()}

    def step(self, t, inputs):
        return {"u": "abc"}


class Exits(Controller):
    """Calls sys.exit inside step."""
    inputs = {"y": Port()}
    outputs = {"u": Port()}

    def step(self, t, inputs):
        raise SystemExit(3)


class BadInit(Controller):
    inputs = {"y": Port()}
    outputs = {"u": Port()}

    def __init__(self, params=None):
        raise RuntimeError("boom in init")


def not_a_schedule(t):
    return 42


class Integrator(Controller):
    """u = ∫ y dt (its state can be checkpointed)."""
    inputs = {"y": Port()}
    outputs = {"u": Port()}

    def setup(self, context):
        self.z = 0.0

    def step(self, t, inputs):
        self.z += self.context.step * inputs["y"]
        return {"u": -self.z}

    def get_state(self):
        return self.z

    def set_state(self, state):
        self.z = state


# -- plug-ins for carrier and fault tests (also run as controller processes) ----------

class Passthrough(Controller):
    """y = x (scalar): the cheapest possible step, for carrier tests and the benchmark."""

    inputs = {"x": Port("input")}
    outputs = {"y": Port("output")}

    def step(self, t, inputs):
        x = inputs["x"]
        return {"y": 0.0 if x is None else x}


class Mixer(Controller):
    """A deterministic, non-trivial law exercising every value type the runtime hands over.

    u = -k * x + sum_j w_j * (n_j - x)  (vector x of size n, multi-port n), plus a state z
    integrating t, so the outputs depend on the history, the weights, the active flags and
    on None (nothing delivered yet)."""

    inputs = {"x": Port("own state", size=0), "n": Port("neighbours", size=0, multi=True),
              "s": Port("scalar")}
    outputs = {"u": Port("command", size=0), "z": Port("integral"), "count": Port("neighbours seen")}
    parameters = {"k": 1.5, "dt": 0.01, "size": 1}

    def setup(self, context):
        self.z = 0.0

    def step(self, t, inputs):
        x = inputs["x"]
        x = np.zeros(self.params["size"]) if x is None else np.atleast_1d(np.asarray(x, dtype=float))
        u = -self.params["k"] * x
        nb = inputs["n"]
        for v, w in zip(nb.values, nb.weights):
            u = u + w * (np.atleast_1d(v) - x)
        s = inputs["s"]
        self.z += self.params["dt"] * (np.sin(t) + (0.0 if s is None else s))
        return {"u": u, "z": self.z, "count": float(len(nb))}


class Raises(Controller):
    """Raises in step once t >= `at`."""

    inputs = {"x": Port("input")}
    outputs = {"y": Port("output")}
    parameters = {"at": 0.0}

    def step(self, t, inputs):
        if t >= self.params["at"]:
            raise ValueError(f"deliberate failure at t = {t:g}")
        return {"y": 1.0}


class RaisesInSetup(Controller):
    inputs = {"x": Port("input")}
    outputs = {"y": Port("output")}

    def setup(self, context):
        raise RuntimeError("deliberate failure in setup")

    def step(self, t, inputs):
        return {"y": 0.0}


class Hang(Controller):
    """Sleeps for ever once t >= `at`."""

    inputs = {"x": Port("input")}
    outputs = {"y": Port("output")}
    parameters = {"at": 0.0}

    def step(self, t, inputs):
        if t >= self.params["at"]:
            while True:
                time.sleep(3600)
        return {"y": 1.0}


class Dies(Controller):
    """Kills its own process (SIGKILL) once t >= `at`: a controller process killed mid-run."""

    inputs = {"x": Port("input")}
    outputs = {"y": Port("output")}
    parameters = {"at": 0.0}

    def step(self, t, inputs):
        if t >= self.params["at"]:
            os.kill(os.getpid(), signal.SIGKILL)
        return {"y": 1.0}


class WrongSize(Controller):
    """Returns a vector where its port declares a scalar (a runtime check must catch it)."""

    inputs = {"x": Port("input")}
    outputs = {"y": Port("output")}

    def step(self, t, inputs):
        return {"y": [1.0, 2.0]}


class FaultySync(Controller):
    """u = K Σ_j (y_j − y): output_sync's ports, with a fault at t >= `at` — `mode` "kill"
    (SIGKILL of its own process), "hang", "raise" or "none"."""

    inputs = {"y": Port("own output", size=0), "nbr": Port("neighbours", size=0, multi=True)}
    outputs = {"u": Port("coupling", size=0)}
    parameters = {"K": 1.0, "at": 0.0, "mode": "none"}

    def step(self, t, inputs):
        if t >= self.params["at"]:
            mode = self.params["mode"]
            if mode == "kill":
                os.kill(os.getpid(), signal.SIGKILL)
            elif mode == "hang":
                while True:
                    time.sleep(3600)
            elif mode == "raise":
                raise RuntimeError(f"deliberate failure at t = {t:g}")
        y = np.atleast_1d(np.asarray(inputs["y"], dtype=float))
        u = np.zeros_like(y)
        for v in inputs["nbr"].values:
            u = u + self.params["K"] * (np.atleast_1d(v) - y)
        return {"u": u}
