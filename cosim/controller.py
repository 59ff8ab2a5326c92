"""The controller plug-in API.

A controller is a class with declared ports and parameters and a `step` method. The very
same class runs in the orchestrator's process or in its own process over Zenoh or CAN
(`cosim controller`); it never sees which.

    from cosim.controller import Controller, Port

    class Damper(Controller):
        '''u = -c * y'''
        inputs = {"y": Port("velocity")}
        outputs = {"u": Port("force")}
        parameters = {"c": 1.0}

        def step(self, t, inputs):
            return {"u": -self.params["c"] * inputs["y"]}

Value types handed to `step`:

* a scalar port (size 1) gives a float, a vector port (size n) a numpy array of shape (n,);
* a *multi* port (`Port(multi=True)`, e.g. the neighbours of an agent) gives a
  `Neighbours`: the currently active, already delivered connections into it, with their
  values, weights and source names;
* a single port that has received nothing yet gives `None` under the initial-history
  convention "none" (otherwise the convention supplies a value).

Discovery: the entry-point group ``cosim.controllers`` (name → class) or a
``"module:Class"`` path; see `load_controller_class`.

What a law claims about a run it took part in — its Lyapunov/energy function with the
channel and in-flight terms, its conserved quantity, how its verdict reads the signal,
extra metric sections — it says through the class methods `energy`, `invariant`,
`verdict_rule` and `metrics`, which get the recorded run (`cosim.evidence.AgentsRun`)
after the run; the defaults give every law the generic evidence (Σ V_i, scattering
channels, momentum). See `cosim.evidence` for an example.
"""

from __future__ import annotations

import importlib
import inspect
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from typing import Any, ClassVar, Mapping

import numpy as np

from .errors import BadInput, did_you_mean
from .evidence import Ledger, VerdictRule

ENTRY_POINT_GROUP = "cosim.controllers"


@dataclass(frozen=True)
class Port:
    """A declared input or output of a controller."""

    description: str = ""
    size: int = 1               # 0: any size, taken from the connected signal
    multi: bool = False
    unit: str = ""


@dataclass
class Neighbours:
    """The value of a multi-port: one entry per active connection that has delivered."""

    values: np.ndarray          # shape (n,) for size-1 ports, (n, size) otherwise
    weights: np.ndarray         # shape (n,)
    sources: tuple[str, ...]    # the sending component of each entry
    meta: tuple[Mapping[str, Any], ...] = field(default_factory=tuple)

    def __len__(self) -> int:
        return len(self.sources)


@dataclass(frozen=True)
class Context:
    """What a controller may know about the run it is part of."""

    name: str
    step: float                 # the controller's own period, s
    start_time: float
    seed: int
    plant: str | None = None
    agent: int | None = None        # 1-based agent number when expanded from [agents]
    n_agents: int | None = None


class Controller:
    """Base class of every controller plug-in.

    Subclasses declare `inputs`, `outputs` (name → `Port`) and `parameters`
    (name → default). Ports that depend on parameters: override `declare_ports`.
    """

    inputs: ClassVar[dict[str, Port]] = {}
    outputs: ClassVar[dict[str, Port]] = {}
    parameters: ClassVar[dict[str, Any]] = {}

    def __init__(self, params: Mapping[str, Any] | None = None):
        self.params: dict[str, Any] = {**self.parameters, **(params or {})}
        self.context: Context | None = None

    # -- declaration ---------------------------------------------------------------------
    @classmethod
    def declare_ports(cls, params: Mapping[str, Any]) -> tuple[dict[str, Port], dict[str, Port]]:
        """(inputs, outputs) for the given parameters; default: the class attributes."""
        return dict(cls.inputs), dict(cls.outputs)

    @classmethod
    def check_parameters(cls, params: Mapping[str, Any]) -> dict[str, Any]:
        """Merge with defaults; unknown names are a user error (KeyError message)."""
        unknown = [k for k in params if k not in cls.parameters]
        if unknown:
            raise KeyError(unknown[0])
        return {**cls.parameters, **params}

    # -- life cycle ----------------------------------------------------------------------
    def setup(self, context: Context) -> None:
        """Called once before the first step."""

    def step(self, t: float, inputs: dict[str, Any]) -> dict[str, Any]:
        """Compute the outputs at time t from the inputs delivered at t."""
        raise NotImplementedError

    def teardown(self) -> None:
        """Called once after the last step, also when the run failed."""

    # -- evidence: what the run's metrics know of this law (cosim.evidence) ---------------
    coupled_output: ClassVar[str | None] = None     # the output the law synchronizes, when
                                                    # not the plants' (e.g. r = q̇ + λ q)
    storage_output: ClassVar[str | None] = None     # an output carrying the controller's own
                                                    # stored energy (a dynamic coupling's)

    @classmethod
    def energy(cls, run) -> Ledger | None:
        """The law's Lyapunov function over the recorded run. Default: Σ V_i of the plants,
        plus the channel energies (and `storage_output`) on scattering channels."""
        if run.scattering is not None:
            return run.scattering_ledger()
        S = run.storage()
        return None if S is None else Ledger("Σ V_i", {"storage": S}, run.zoh_allowance("u"))

    @classmethod
    def invariant(cls, run) -> dict | None:
        """The conserved quantity of the coupling and the value it predicts. Default: the
        scattering channels' one, for integrator agents."""
        name, y = run.coupled()
        return run.consensus_invariant(name, y, run.coupled_masses())

    @classmethod
    def verdict_rule(cls, run) -> VerdictRule:
        """How the verdict reads the coupled signal (anti-synchronization, angles)."""
        return VerdictRule()

    @classmethod
    def metrics(cls, run) -> dict:
        """Extra sections of run.json "metrics". Default: the plants' total momentum."""
        mom = run.momentum()
        return {} if mom is None else {"momentum": mom}


def load_controller_class(spec: str, where: str = "controller.plugin") -> type[Controller]:
    """Resolve an entry-point name or a ``module:Class`` path to a Controller subclass."""
    if ":" in spec:
        module_name, _, attr = spec.partition(":")
        try:
            module = importlib.import_module(module_name)
        except Exception as exc:  # noqa: BLE001 - any import failure is the user's plug-in
            raise BadInput(f"{where} = {spec!r}: cannot import module {module_name!r}: {exc}") from exc
        cls = getattr(module, attr, None)
        if cls is None:
            names = [n for n, v in vars(module).items() if inspect.isclass(v)]
            raise BadInput(f"{where} = {spec!r}: module {module_name!r} has no {attr!r}"
                           + did_you_mean(attr, names))
    else:
        eps = {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}
        if spec not in eps:
            raise BadInput(f"{where} = {spec!r}: no controller plug-in of that name"
                           + did_you_mean(spec, eps) + '; give an entry-point name or "module:Class"')
        try:
            cls = eps[spec].load()
        except Exception as exc:  # noqa: BLE001
            raise BadInput(f"{where} = {spec!r}: loading the entry point failed: {exc}") from exc
    if not (inspect.isclass(cls) and issubclass(cls, Controller)):
        raise BadInput(f"{where} = {spec!r} is not a subclass of cosim.controller.Controller")
    return cls


def available_controllers() -> dict[str, str]:
    """Entry-point name → 'module:Class' of every installed controller plug-in."""
    return {ep.name: ep.value for ep in entry_points(group=ENTRY_POINT_GROUP)}
