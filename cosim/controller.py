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

Vectorized plug-ins (the batch API). A class that sets ``batch = True`` and defines
``step_batch(self, t, inputs)`` is stepped once per tick for all in-process agents of an
``[agents]`` block that share it (same class, period, parameters and port sizes; no
scattering block), instead of once per agent. Its one instance is set up with a `Context`
whose ``agents`` lists the agent numbers in batch order (row a of every array is agent
``context.agents[a]``, its controller ``context.controllers[a]``, its plant
``context.plants[a]``). ``inputs`` maps each input port to (cosim.batch):

* a single port: `SinglePort` — ``values`` (agents × size; float64, int64 or bool by the
  signal's type) and ``present`` (agents,), False where nothing has arrived yet under the
  initial history "none" or the link is switched off (that row is 0);
* a multi port: `MultiPort`, CSR by agent — ``values`` (entries × size), ``weights``
  (entries,), ``ptr`` (agents + 1,): agent a's entries are ``ptr[a]:ptr[a+1]`` in slot
  order, the same entries and order its `Neighbours` would have; ``row`` (entries,) the
  receiving agent's row, ``source`` (entries,) the sending agent's row (−1: not an agent of
  the batch), ``edge`` (entries,) the connection's index in ``meta`` (one mapping per
  connection of the block). ``nbr_sum(terms)`` sums per agent in slot order from 0.0, like
  `controllers._common.nbr_sum`, so a batch step can equal the per-agent step bit for bit;
  ``dense()`` gives an (agents × agents) view with a mask.

It returns output port → array (agents × size; (agents,) for size 1). `batch_for(params)`
may refuse batching for some parameters (the per-agent `step` then runs); ``batch = false``
in ``[agents.controller]`` turns batching off for a scenario. Controllers in their own
process (``process = true`` over a carrier) always use the per-agent `step`.

Discovery: the entry-point group ``cosim.controllers`` (name → class) or a
``"module:Class"`` path; see `load_controller_class`. A ``module`` is looked up like a
relative FMU path: in the scenario file's folder, then the current folder, then on
sys.path — so a ``mylaws.py`` next to the scenario needs no install.

What a law claims about a run it took part in — its Lyapunov/energy function with the
channel and in-flight terms, its conserved quantity, how its verdict reads the signal,
extra metric sections — it says through the class methods `energy`, `invariant`,
`verdict_rule` and `metrics`, which get the recorded run (`cosim.evidence.AgentsRun`)
after the run; the defaults give every law the generic evidence (Σ V_i, scattering
channels, momentum). See `cosim.evidence` for an example. A class that sets
`plain_run_evidence = True` is also asked `energy` and `metrics` after a plain
[[controller]] run: the run is then an `AgentsRun` of one agent (the controller and its
`plant`, no edges).

`cosim check` prints, under each controller, the lines its class method `check_notes`
returns (a gain condition evaluated for the scenario's parameters, say).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import inspect
import os
import sys
import threading
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, ClassVar, Mapping, Sequence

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
    agents: tuple[int, ...] | None = None       # a batch instance: its agents' numbers, in row order
    controllers: tuple[str, ...] | None = None  # … their controller names
    plants: tuple[str, ...] | None = None       # … and their plants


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

    # -- the batch API: one call per tick for all agents of a block (see module doc) --------
    batch: ClassVar[bool] = False

    @classmethod
    def batch_for(cls, params: Mapping[str, Any]) -> bool:
        """Whether agents with these parameters are stepped by `step_batch`; default `batch`."""
        return cls.batch

    def step_batch(self, t: float, inputs: dict[str, Any]) -> dict[str, np.ndarray]:
        """All agents' outputs at time t: port → (agents × size) array (cosim.batch)."""
        raise NotImplementedError

    # -- evidence: what the run's metrics know of this law (cosim.evidence) ---------------
    coupled_output: ClassVar[str | None] = None     # the output the law synchronizes, when
                                                    # not the plants' (e.g. r = q̇ + λ q)
    storage_output: ClassVar[str | None] = None     # an output carrying the controller's own
                                                    # stored energy (a dynamic coupling's)
    plain_run_evidence: ClassVar[bool] = False      # True: `energy` and `metrics` also answer
                                                    # for a plain [[controller]] run (no
                                                    # [agents]): one agent, its own plant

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
    def theorems(cls, setting) -> tuple[tuple[str, ...], list[str]]:
        """For `cosim check`: which of Chopra & Spong's Theorems 2–9 speak about this law in
        `setting` (a `cosim.hypotheses.TheoremSetting`: scattering, delays, switching, the
        law's parameters, the plants' values), and notes to print. Default: none."""
        return (), []

    @classmethod
    def check_notes(cls, params: Mapping[str, Any], plant: Mapping[str, Any] | None = None) -> list[str]:
        """For `cosim check`: lines printed under this controller's line (e.g. a theorem's
        gain condition evaluated for `params`, the checked parameters). `plant`: the
        scenario's {"parameters": …, "start": …} of the controller's `plant` (None without
        one) — what the check may know and the controller itself does not. Also called when
        a scenario is resolved (orchestrate, sweep): raise ValueError for a combination that
        is bad input (exit 2 at every command). Default: none."""
        return []

    @classmethod
    def metrics(cls, run) -> dict:
        """Extra sections of run.json "metrics". Default: the plants' total momentum."""
        mom = run.momentum()
        return {} if mom is None else {"momentum": mom}


def load_controller_class(spec: str, where: str = "controller.plugin",
                          search: Sequence[str | Path] | None = None) -> type[Controller]:
    """Resolve an entry-point name or a ``module:Class`` path to a Controller subclass.

    `search`: folders where ``module`` is looked up before sys.path (the scenario's folder
    and the working directory, when a scenario is resolved); see `import_plugin_module`."""
    if ":" in spec:
        module_name, _, attr = spec.partition(":")
        module = import_plugin_module(module_name, search or (), f"{where} = {spec!r}")
        cls = getattr(module, attr, None)
        if cls is None:
            names = [n for n, v in vars(module).items() if inspect.isclass(v)]
            raise BadInput(f"{where} = {spec!r}: module {module_name!r} has no {attr!r}"
                           + did_you_mean(attr, names))
    else:
        eps = installed_controllers()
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


class _PluginFolders(importlib.abc.MetaPathFinder):
    """The folders plug-ins were loaded from, searched *after* sys.path: a plug-in file may
    import the modules next to it, while nothing on sys.path is ever shadowed."""

    def __init__(self) -> None:
        self.folders: list[str] = []

    def find_spec(self, name, path=None, target=None):
        if path is not None or not self.folders:       # only top-level names
            return None
        return importlib.machinery.PathFinder.find_spec(name, list(self.folders))


_FOLDERS = _PluginFolders()
_IMPORT_LOCK = threading.RLock()


def import_plugin_module(name: str, search: Sequence[str | Path] = (), where: str = "plugin"):
    """Import module `name` (dotted), looking for its top-level package in the `search`
    folders first, then on sys.path. sys.path is not changed; a module imported once stays
    in sys.modules, so later lookups (with any search list) give the same module object.
    A module that cannot be found is a BadInput naming the folders searched and the fixes."""
    top = name.partition(".")[0]
    folders = list(dict.fromkeys(str(Path(d).resolve()) for d in search))
    try:
        with _IMPORT_LOCK:
            if top not in sys.modules:
                found = importlib.machinery.PathFinder.find_spec(
                    top, [d for d in folders if Path(d).is_dir()])
                if found is not None and found.loader is not None:
                    _exec_top_level(top, found)
        return importlib.import_module(name)
    except ModuleNotFoundError as exc:
        if exc.name and (name == exc.name or name.startswith(exc.name + ".")):
            looked = ", ".join(folders + ["sys.path"])
            raise BadInput(f"{where}: cannot import module {name!r}: not found in {looked}; "
                           f"put {top}.py next to the scenario file, or install it (pip install) "
                           "or add its folder to PYTHONPATH") from None
        raise BadInput(f"{where}: cannot import module {name!r}: {exc}") from exc
    except Exception as exc:  # noqa: BLE001 - any import failure is the user's plug-in
        raise BadInput(f"{where}: cannot import module {name!r}: {type(exc).__name__}: {exc}") from exc


def _exec_top_level(name: str, spec) -> None:
    """Import a found top-level module as the import system would (registered before it
    runs, removed again if it raises), and let it import its neighbours."""
    locations = spec.submodule_search_locations
    folder = str(Path(next(iter(locations)) if locations else spec.origin).parent)
    if folder not in _FOLDERS.folders:
        _FOLDERS.folders.append(folder)
    if _FOLDERS not in sys.meta_path:
        sys.meta_path.append(_FOLDERS)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        sys.modules.pop(name, None)
        raise


def _path_signature() -> tuple:
    """sys.path with each folder's modification time: installing or removing a
    distribution adds or removes its .dist-info folder in one of them."""
    sig = []
    for entry in sys.path:
        try:
            sig.append((entry, os.stat(entry or ".").st_mtime_ns))
        except OSError:
            sig.append((entry, None))
    return tuple(sig)


_INSTALLED: list = [None, {}]        # [path signature, {name: EntryPoint}]


def installed_controllers() -> dict:
    """Entry-point name → EntryPoint of every installed controller plug-in. Scanning the
    installed distributions costs milliseconds, and an [agents] block resolves one plug-in
    per agent, so the scan is kept while sys.path and its folders are unchanged."""
    sig = _path_signature()
    if _INSTALLED[0] != sig:
        _INSTALLED[:] = [sig, {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}]
    return _INSTALLED[1]


def available_controllers() -> dict[str, str]:
    """Entry-point name → 'module:Class' of every installed controller plug-in."""
    return {name: ep.value for name, ep in installed_controllers().items()}
