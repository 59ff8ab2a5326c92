"""Resolve a validated scenario into a run plan.

Expands `[agents]` into plants, controllers and links; finds every FMU (building built-in
models on first use) and reads its model description; loads controller plug-ins and
checks their parameters and ports; checks every connection end; converts all durations
to ticks. Everything a user can get wrong is reported here, before anything runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .controller import Controller, Port, load_controller_class
from .errors import BadInput, did_you_mean
from .graph import graph_edges
from .runtime import Slot, resolved_ports
from .scenario import ControllerSpec, PlantSpec, Scenario
from .link import is_zero_delay
from .ticks import Clock
from . import limits as L


@dataclass
class PlantPlan:
    name: str
    fmu_path: Path
    md: Any
    fmi_version: int
    interface: str               # "cs" | "me"
    parameters: dict
    start: dict
    period: int                  # ticks between steps
    outputs: list[str]           # every numeric output element, in model order
    inputs: list[str]            # every numeric input element
    unzipdir: str = ""
    builtin: str | None = None
    text_outputs: list[str] = field(default_factory=list)   # String / Binary outputs
    elements: dict = field(default_factory=dict)            # element name → fmi_types.Element


def check_plant_notes(cls: type[Controller], params: dict, plant: PlantPlan | None, where: str,
                      plugin: str, plant_name: str | None) -> list[str]:
    """The plug-in's `check_notes` for its parameters and its plant's scenario values (what
    `cosim check` prints); a ValueError there is bad input, for every command."""
    values = None if plant is None else {"parameters": dict(plant.parameters), "start": dict(plant.start)}
    try:
        return [str(line) for line in cls.check_notes(params, values)]
    except (ValueError, TypeError) as exc:
        raise BadInput(f"{where}: plug-in {plugin!r} rejects them for plant {plant_name!r}: {exc}") from None
    except Exception as exc:  # noqa: BLE001 - the plug-in's own check failed
        raise BadInput(f"{where}: plug-in {plugin!r}: check_notes failed: {type(exc).__name__}: {exc}") from None


@dataclass
class ControllerPlan:
    name: str
    plugin: str
    cls: type[Controller]
    params: dict
    process: bool | str             # True: a process of its own; a name: that process group
    period: int
    plant: str | None
    in_ports: dict[str, Port]
    out_ports: dict[str, Port]
    sizes: dict[str, int]
    slots: list[Slot] = field(default_factory=list)
    agent: int | None = None
    transforms: list[Any] = field(default_factory=list)   # SlotTransforms (scattering blocks)
    extra_ports: tuple[dict, dict] = ({}, {})              # ports the transforms add


@dataclass
class End:
    """One end of a link: a plant's variables or a controller's port."""

    kind: str                 # "plant" | "controller"
    component: str
    names: list[str]          # plant variables, or [port]
    slot: int | None = None   # controller input slot index


@dataclass
class LinkPlan:
    index: int
    name: str
    src: End
    dst: End
    size: int
    delay: Any
    loss: Any
    weight: float
    initial_history: str
    windows: list[tuple[int, int]] | None = None
    period: int | None = None
    local: bool = False
    meta: dict = field(default_factory=dict)
    send: Any = None                   # send trigger (cosim.trigger), None: every value


@dataclass
class Plan:
    scenario: Scenario
    source: str
    clock: Clock
    step: int
    stop: int
    start_time: float
    plants: list[PlantPlan]
    controllers: list[ControllerPlan]
    links: list[LinkPlan]
    order: list[str]
    record: list[str]
    agents: dict | None = None
    plugin_path: list[str] = field(default_factory=list)   # folders searched for module:Class
    loops: list = field(default_factory=list)               # algebraic loops (cosim.algebraic)


@dataclass
class _Conn:
    """A connection before resolution (user-written, local sense/actuate, or a graph edge)."""

    src: list[str]
    dst: list[str]
    where: str
    delay: Any = None
    loss: Any = None
    weight: float = 1.0
    initial_history: str | None = None
    active: list[list[float]] | None = None
    period: float | None = None
    local: bool = False
    meta: dict = field(default_factory=dict)
    send: Any = None


def _as_list(x) -> list[str]:
    return [x] if isinstance(x, str) else list(x)


# -- agents ------------------------------------------------------------------------------

def _per_agent(value: Any, i: int, n: int, where: str) -> Any:
    """A list of length n in [agents] is one value per agent; anything else is shared."""
    if isinstance(value, list):
        if len(value) != n:
            raise BadInput(f"{where} = {value!r}: a list here is one value per agent and needs "
                           f"{n} entries (agents.n = {n}), not {len(value)}")
        return value[i]
    return value


def _validated(model, where: str, **fields):
    """A scenario section built by the expansion, with the schema's one-line errors."""
    from pydantic import ValidationError
    from .scenario import explain
    try:
        return model(**fields)
    except ValidationError as exc:
        raise BadInput(f"{where}.{explain(exc)}") from None


def expand_agents(sc: Scenario) -> tuple[list[PlantSpec], list[ControllerSpec], list[_Conn], dict]:
    a = sc.agents
    n = a.n
    pn = a.plant_names or [f"p{i}" for i in range(1, n + 1)]
    cn = a.controller_names or [f"c{i}" for i in range(1, n + 1)]
    for key, names in (("plant_names", pn), ("controller_names", cn)):
        if len(names) != n:
            raise BadInput(f"agents.{key} = {names!r}: needs one name per agent ({n}, agents.n), "
                           f"not {len(names)}")
    outs, ins = _as_list(a.output), _as_list(a.input)
    process = _agent_processes(a.controller, n)
    plants, ctrls, conns = [], [], []
    for i in range(n):
        pp = {k: _per_agent(v, i, n, f"agents.plant.parameters.{k}") for k, v in a.plant.parameters.items()}
        ps = {k: _per_agent(v, i, n, f"agents.plant.start.{k}") for k, v in a.plant.start.items()}
        shared = a.plant.model_dump(exclude={"parameters", "start"})
        plants.append(_validated(PlantSpec, f"agents.plant (agent {i + 1})", name=pn[i],
                                 parameters=pp, start=ps, **shared))
        cp = {k: _per_agent(v, i, n, f"agents.controller.parameters.{k}")
              for k, v in a.controller.parameters.items()}
        shared = a.controller.model_dump(exclude={"parameters", "process", "processes", "batch"})
        ctrls.append(_validated(ControllerSpec, f"agents.controller (agent {i + 1})", name=cn[i],
                                plant=pn[i], parameters=cp, process=process[i], **shared))
        conns.append(_Conn([f"{pn[i]}.{v}" for v in outs], [f"{cn[i]}.y"],
                           f"agents (sense of agent {i + 1})", local=True))
        conns.append(_Conn([f"{cn[i]}.u"], [f"{pn[i]}.{v}" for v in ins],
                           f"agents (actuation of agent {i + 1})", local=True))
    g = a.graph
    default_delay = g.delay if g.delay is not None else sc.network.delay
    loss = g.loss if g.loss is not None else sc.network.loss
    schedule = _schedule(g, n, sc)
    edges = schedule.union() if schedule is not None else graph_edges(g, n)
    windows = schedule.link_windows() if schedule is not None else {}
    edge_meta: list[dict] = []
    nbrs = None
    if g.scattering is not None:
        # wave variables travel controller → controller; only they cross the network
        from .scattering import wave_links
        if schedule is not None:
            raise BadInput("agents.graph.scattering: scattering channels need a fixed graph; "
                           "remove schedule / schedule_function")
        links, nbrs = wave_links(edges, cn, g.scattering.b, default_delay, g.weight)
        for w in links:
            conns.append(_Conn([w.src], [w.dst], f"agents.graph scattering {w.edge[0]}->{w.edge[1]}",
                               delay=w.delay, loss=loss, weight=w.weight,
                               initial_history=w.initial_history, meta=w.meta))
            edge_meta.append({"src": w.edge[0], "dst": w.edge[1], "delay": w.meta["delay"],
                              "weight": w.weight, "active": None})
    else:
        for e in edges:
            delay = e.delay if e.delay is not None else default_delay
            active, period = windows.get((e.src, e.dst), (None, None))
            meta = {"edge": (e.src, e.dst), "delay": delay if isinstance(delay, (int, float)) else None,
                    "undirected": e.undirected}
            conns.append(_Conn([f"{pn[e.src - 1]}.{v}" for v in outs], [f"{cn[e.dst - 1]}.nbr"],
                               f"agents.graph edge {e.src}->{e.dst}", delay=delay, loss=loss,
                               weight=e.weight * g.weight, active=active, period=period, meta=meta,
                               send=g.send))
            edge_meta.append({"src": e.src, "dst": e.dst, "delay": meta["delay"],
                              "weight": e.weight * g.weight, "active": active})
    info = {"n": n, "plants": pn, "controllers": cn, "output": outs, "input": ins,
            "edges": edge_meta, "directed": g.directed,
            "schedule_period": schedule.period if schedule is not None else None,
            "scattering": g.scattering.b if g.scattering else None,
            "scattering_neighbours": nbrs}
    return plants, ctrls, conns, info


def _agent_processes(spec, n: int) -> list:
    """`process` of each agent's controller: `processes = K` splits the agents into K
    contiguous groups "agents-1" … "agents-K" (sizes differing by at most one, the larger
    first), one `cosim controller` process each; otherwise `process` as given."""
    k = spec.processes
    if k is None:
        return [spec.process] * n
    if isinstance(spec.process, str):
        raise BadInput(f"agents.controller: process = {spec.process!r} and processes = {k}: give "
                       "one (a group name puts all agents in one process, processes = K in K)")
    if k > n:
        raise BadInput(f"agents.controller.processes = {k}: at most one process per agent "
                       f"(agents.n = {n})")
    size, extra = divmod(n, k)
    out = []
    for g in range(k):
        out += [f"agents-{g + 1}"] * (size + (g < extra))
    return out


def _check_groups(controllers: list["ControllerPlan"], clock: Clock) -> None:
    """A process group (`process = "name"`) steps its controllers together in one process:
    they share one period, and its name is no other controller's (`cosim controller --name`
    serves a controller or a group by name)."""
    groups: dict[str, list[ControllerPlan]] = {}
    for c in controllers:
        if isinstance(c.process, str):
            groups.setdefault(c.process, []).append(c)
    names = {c.name for c in controllers}
    for g, members in groups.items():
        if g in names and all(m.name != g for m in members):
            raise BadInput(f"controller[{members[0].name}].process = {g!r}: that is the name of "
                           f"controller {g!r}, which is not in the group; name the group otherwise")
        first = members[0]
        for m in members[1:]:
            if m.period != first.period:
                raise BadInput(f"controller[{m.name}].process = {g!r}: its period "
                               f"({m.period * clock.tick:g} s) differs from that of "
                               f"controller {first.name!r} ({first.period * clock.tick:g} s) in "
                               "the same process group, which steps its controllers together; "
                               "give them one period or separate groups")


def _schedule(g, n: int, sc: Scenario):
    """The switching schedule of a graph: phases with dwell times (periodic), or a function
    of t sampled on the step grid over the run (the last phase held after it), or None."""
    from .graph import load_function, schedule_from_function, schedule_from_spec
    if g.schedule and g.schedule_function:
        raise BadInput("agents.graph: give schedule or schedule_function, not both")
    if g.schedule_function:
        fn = load_function(g.schedule_function, "agents.graph.schedule_function")
        try:
            # schedules are functions of the time since the start of the run
            return schedule_from_function(fn, n, g.directed, sc.simulation.step,
                                          sc.simulation.stop_time - sc.simulation.start_time,
                                          "agents.graph.schedule_function")
        except BadInput:
            raise
        except Exception as exc:  # noqa: BLE001 - the user's function
            raise BadInput(f"agents.graph.schedule_function = {g.schedule_function!r}: it must return "
                           f"an edge list [[i, j], ...] for every t; it gave {type(exc).__name__}: {exc}") from None
    return schedule_from_spec(g, n)


# -- FMUs --------------------------------------------------------------------------------

def fmu_path(spec: PlantSpec, base: Path, where: str) -> tuple[Path, str | None]:
    """The FMU file of a plant (a built-in model is built on first use), and the built-in's name."""
    fmu = spec.fmu
    if fmu.endswith(".fmu") or "/" in fmu or "\\" in fmu:
        path = (base / fmu).resolve() if not Path(fmu).is_absolute() else Path(fmu)
        if not path.exists():
            raise BadInput(f"{where}.fmu = {fmu!r}: no such file ({path})")
        return path, None
    from .build import BUILTIN_MODELS
    from .fmu_cache import builtin_fmu
    name, _, variant = fmu.partition("@")
    if name not in BUILTIN_MODELS:
        raise BadInput(f"{where}.fmu = {fmu!r}: not a built-in model" +
                       did_you_mean(name, BUILTIN_MODELS) + " and not a path to a .fmu file")
    return Path(builtin_fmu(fmu, spec.fmi_version or 2)), fmu


def model_description(path: Path, fmu: str, where: str):
    from .fmu_cache import model_description
    try:
        return model_description(path)
    except Exception as exc:  # noqa: BLE001 - fmpy raises many kinds for a broken FMU
        raise BadInput(f"{where}.fmu = {fmu!r}: cannot read the model description of {path}: {exc}") from None


def apply_default_experiment(sc: Scenario, base: Path) -> None:
    """simulation.start_time / stop_time / step left out: a one-plant scenario takes them
    from its FMU's DefaultExperiment (start 0 when that has none); otherwise they are
    required."""
    sim = sc.simulation
    missing = [k for k in ("stop_time", "step") if getattr(sim, k) is None]
    if not missing and sim.start_time is not None:
        return
    exp = None
    if len(sc.plant) == 1 and sc.agents is None:
        spec = sc.plant[0]
        where = f"plant[{spec.name}]"
        path, _ = fmu_path(spec, base, where)
        exp = model_description(path, spec.fmu, where).defaultExperiment
    elif missing:
        raise BadInput(f"simulation.{missing[0]}: required (only a scenario with a single [[plant]] "
                       "takes its FMU's default experiment)")
    fields = {"start_time": "startTime", "stop_time": "stopTime", "step": "stepSize"}
    for key, attr in fields.items():
        if getattr(sim, key) is not None:
            continue
        value = getattr(exp, attr, None) if exp is not None else None
        if value is None and key == "start_time":
            value = 0.0
        if value is None:
            raise BadInput(f"simulation.{key}: not given, and the FMU of plant {sc.plant[0].name!r} has no "
                           f"DefaultExperiment {attr}; set simulation.{key}")
        setattr(sim, key, float(value))
    start = sim.start_time
    if not sim.stop_time > start:
        raise BadInput(f"simulation.stop_time = {sim.stop_time!r}: not after start_time = {start!r} "
                       "(from the FMU's default experiment)")
    if sim.step > sim.stop_time - start:
        raise BadInput(f"simulation.step = {sim.step!r}: longer than the run from {start!r} to "
                       f"{sim.stop_time!r} s")


def resolve_fmu(spec: PlantSpec, base: Path, where: str, step_ticks: int, clock: Clock,
                paths: dict | None = None) -> PlantPlan:
    """`paths`: the FMU files found so far in this resolution, by (fmu, fmi_version) —
    the agents of a block share one."""
    paths = {} if paths is None else paths
    key = (spec.fmu, spec.fmi_version)
    if key not in paths:
        paths[key] = fmu_path(spec, base, where)
    path, builtin = paths[key]
    fmu = spec.fmu
    md = model_description(path, fmu, where)
    version = 3 if md.fmiVersion.startswith("3") else 2 if md.fmiVersion.startswith("2") else 0
    if version == 0:
        raise BadInput(f"{where}.fmu = {fmu!r}: FMI {md.fmiVersion} is not supported (use FMI 2.0 or 3.0)")
    if spec.fmi_version and spec.fmi_version != version:
        raise BadInput(f"{where}.fmi_version = {spec.fmi_version}: {path.name} is FMI {md.fmiVersion}")
    interface = spec.interface
    if interface == "auto":
        interface = "cs" if md.coSimulation is not None else "me"
    if interface == "cs" and md.coSimulation is None:
        raise BadInput(f"{where}.interface = 'cs': {path.name} has no Co-Simulation interface; use 'me'")
    if interface == "me" and md.modelExchange is None:
        raise BadInput(f"{where}.interface = 'me': {path.name} has no Model Exchange interface; use 'cs'")
    variables = {v.name: v for v in md.modelVariables}
    _check_values(spec, md, variables, path, where)
    elements = plant_elements(md, spec.parameters, f"{where}.fmu")
    outputs, inputs, text = [], [], []
    for e in elements.values():
        if e.var.causality == "output":
            (outputs if e.type.numeric else text).append(e.name)
        elif e.var.causality == "input" and e.type.numeric:
            inputs.append(e.name)
    period = step_ticks if spec.period is None else clock.exact(spec.period, f"{where}.period", False)
    if period % step_ticks:
        raise BadInput(f"{where}.period = {spec.period!r}: must be a multiple of simulation.step")
    plan = PlantPlan(spec.name, path, md, version, interface, dict(spec.parameters),
                     dict(spec.start), period, outputs, inputs, builtin=builtin,
                     text_outputs=text, elements=elements)
    from .fmu_cache import unpacked
    plan.unzipdir = str(unpacked(path, f"{where}.fmu"))
    return plan


def plant_elements(md, parameters: dict, where: str) -> dict:
    """Every variable's scalar elements (cosim.fmi_types), by element name."""
    from .fmi_types import elements
    out = {}
    for v in md.modelVariables:
        try:
            for e in elements(md, v, parameters):
                out[e.name] = e
        except BadInput as exc:
            raise BadInput(f"{where}: {exc}") from None
    return out


def _check_values(spec: PlantSpec, md, variables: dict, path: Path, where: str) -> None:
    """Parameters and start values: known, settable, of the variable's type and shape."""
    from .fmi_types import fmi_type, shape
    for table, label in ((spec.parameters, "parameters"), (spec.start, "start")):
        for k, val in table.items():
            if k not in variables:
                raise BadInput(f"{where}.{label}.{k}: {path.name} has no variable {k!r}"
                               + did_you_mean(k, [v for v in variables if not v.startswith("_")]))
            v = variables[k]
            if v.variability == "constant" or v.causality in ("calculatedParameter", "independent"):
                raise BadInput(f"{where}.{label}.{k}: {k!r} is {v.variability or v.causality} "
                               "and cannot be set")
            t = fmi_type(md, v)
            if t is None:
                raise BadInput(f"{where}.{label}.{k}: {k!r} is a {v.type} and cannot be set")
            from .fmi_types import check_value
            table[k] = check_value(t, val, f"{where}.{label}.{k}")
            dims = shape(md, v, spec.parameters)
            n = math.prod(dims) if dims else None
            given = len(table[k]) if isinstance(table[k], list) else None
            if n != given:
                raise BadInput(f"{where}.{label}.{k} = {val!r}: {k!r} is "
                               + (f"an array of {n} values {list(dims)}; give a list of {n}" if n
                                  else f"a scalar {t.name}; give one value"))


# -- resolution --------------------------------------------------------------------------

def resolve(sc: Scenario, source: str | Path = "<scenario>", raw: dict | None = None) -> Plan:
    """The run plan of a scenario; every BadInput names the scenario file first."""
    try:
        return _resolve(sc, source)
    except BadInput as exc:
        msg = str(exc)
        if not msg.startswith(str(source)):
            raise BadInput(f"{source}: {msg}") from None
        raise


def _resolve(sc: Scenario, source: str | Path) -> Plan:
    base = Path(source).parent if source != "<scenario>" else Path.cwd()
    # plug-ins are found like relative FMU paths: next to the scenario, then here
    plugin_path = list(dict.fromkeys([str(base.resolve()), str(Path.cwd().resolve())]))
    sim = sc.simulation
    apply_default_experiment(sc, base)
    clock = Clock(sim.tick if sim.tick is not None else sim.step,
                  "simulation.tick" if sim.tick is not None else "simulation.step")
    step = clock.exact(sim.step, "simulation.step", allow_zero=False)
    # ticks count from start_time: the run's length is stop_time - start_time
    stop = clock.exact(sim.stop_time - sim.start_time, "simulation.stop_time" +
                       (" - start_time" if sim.start_time else ""), allow_zero=False)
    if stop % step:
        raise BadInput(f"simulation.stop_time = {sim.stop_time!r}: the run from start_time = "
                       f"{sim.start_time!r} s must be a multiple of simulation.step = {sim.step!r}")
    _check_run_length(sim, stop // step)

    plants_spec = list(sc.plant)
    ctrl_spec = list(sc.controller)
    conns: list[_Conn] = []
    agents = None
    if sc.agents is not None:
        ap, ac, aconn, agents = expand_agents(sc)
        plants_spec += ap
        ctrl_spec += ac
        conns += aconn
    names = [p.name for p in plants_spec] + [c.name for c in ctrl_spec]
    seen: set[str] = set()
    for nm in names:
        if nm in seen:
            raise BadInput(f"{source}: component name {nm!r} is used twice (plants and controllers "
                           "share one name space; [agents] uses p1…pN and c1…cN)")
        if "." in nm or not nm:
            raise BadInput(f"{source}: component name {nm!r} must be non-empty and contain no '.'")
        seen.add(nm)

    if not plants_spec:
        raise BadInput("the scenario has no plants: add a [[plant]] or an [agents] section")
    paths: dict = {}
    plants = [resolve_fmu(p, base, f"plant[{p.name}]", step, clock, paths) for p in plants_spec]
    by_plant = {p.name: p for p in plants}
    controllers: list[ControllerPlan] = []
    agent_of = {name: a for a, name in enumerate(agents["controllers"], 1)} if agents else {}
    for c in ctrl_spec:
        where = f"controller[{c.name}]"
        cls = load_controller_class(c.plugin, f"{where}.plugin", search=plugin_path)
        try:
            params = cls.check_parameters(c.parameters)
        except KeyError as exc:
            key = exc.args[0]
            raise BadInput(f"{where}.parameters.{key}: plug-in {c.plugin!r} has no parameter {key!r}"
                           + did_you_mean(key, cls.parameters)) from None
        except (ValueError, TypeError) as exc:      # TypeError: a table where a number goes
            raise BadInput(f"{where}.parameters: plug-in {c.plugin!r} rejects them: {exc}") from None
        if c.plant is not None and c.plant not in by_plant:
            raise BadInput(f"{where}.plant = {c.plant!r}: no such plant" + did_you_mean(c.plant, by_plant))
        check_plant_notes(cls, params, by_plant.get(c.plant), f"{where}.parameters", c.plugin, c.plant)
        period = step if c.period is None else clock.exact(c.period, f"{where}.period", False)
        if period % step:
            raise BadInput(f"{where}.period = {c.period!r}: must be a multiple of simulation.step")
        try:
            ins, outs = cls.declare_ports(params)
        except Exception as exc:  # noqa: BLE001 - the plug-in rejects its parameters
            raise BadInput(f"{where}.parameters: plug-in {c.plugin!r} cannot declare its ports "
                           f"with them: {type(exc).__name__}: {exc}") from None
        agent = agent_of.get(c.name)
        plan_c = ControllerPlan(c.name, c.plugin, cls, params, c.process, period, c.plant, ins, outs,
                                {}, agent=agent)
        if agent is not None and agents.get("scattering_neighbours"):
            _attach_scattering(plan_c, agents, where)
        controllers.append(plan_c)
        for port, var in c.sense.items():
            if c.plant is None:
                raise BadInput(f"{where}.sense: needs controller.plant to name the plant it senses")
            conns.append(_Conn([f"{c.plant}.{v}" for v in _as_list(var)], [f"{c.name}.{port}"],
                               f"{where}.sense.{port}", local=True))
        for port, var in c.actuate.items():
            if c.plant is None:
                raise BadInput(f"{where}.actuate: needs controller.plant to name the plant it drives")
            conns.append(_Conn([f"{c.name}.{port}"], [f"{c.plant}.{v}" for v in _as_list(var)],
                               f"{where}.actuate.{port}", local=True))
    _check_groups(controllers, clock)
    by_ctrl = {c.name: c for c in controllers}
    for k, c in enumerate(sc.connection):
        conns.append(_Conn(_as_list(c.from_), _as_list(c.to), f"connection[{k}]",
                           delay=c.delay if c.delay is not None else sc.network.delay,
                           loss=c.loss if c.loss is not None else sc.network.loss,
                           weight=c.weight, initial_history=c.initial_history,
                           active=c.active, period=c.period, send=c.send))

    links = [_resolve_link(i, cn, by_plant, by_ctrl, sc, clock, step) for i, cn in enumerate(conns)]
    _check_plant_inputs(links, conns)
    _check_link_models(links, sc, clock, conns)
    _check_unconnected(controllers, links)
    for c in controllers:
        c.in_ports, c.out_ports = resolved_ports(c.cls, c.params, c.sizes)
        c.in_ports.update(c.extra_ports[0])
        c.out_ports.update(c.extra_ports[1])

    if sc.network.carrier != "inproc" or sc.network.zenoh or sc.network.can:
        from .remote_host import check_options   # the carrier tables, without opening anything
        check_options(sc.network)
    order = _plant_order(sc, plants, links)
    record = _record_list(sc, plants, controllers)
    _check_verdict(sc, agents, record)
    plan = Plan(sc, str(source), clock, step, stop, sim.start_time, plants, controllers, links,
                order, record, agents, plugin_path)
    from .net_build import check_network
    check_network(plan)
    if sim.algorithm == "gauss-seidel":
        from .algebraic import check_loops, find_loops
        plan.loops = find_loops(plants, links, order)
        check_loops(plan)
    return plan


def _check_run_length(sim, steps: int) -> None:
    """The steps of a run are bounded (cosim.limits); each costs time, not memory: rows
    go to disk in blocks of flush_rows."""
    if steps > L.MAX_STEPS:
        raise BadInput(f"simulation.stop_time = {sim.stop_time!r}: {steps} steps of {sim.step!r} s "
                       f"is more than the limit of {L.MAX_STEPS:.0e} steps per run; use a longer "
                       "step or a shorter run")


def _attach_scattering(c: ControllerPlan, agents: dict, where: str) -> None:
    """A scattering block at each of the agent's channel ends: its ports and transform."""
    from .scattering import ScatteringTransform, scattering_ports, supports_scattering
    if not supports_scattering(c.cls):
        raise BadInput(f"{where}.plugin = {c.plugin!r}: this coupling law has no scattering form "
                       "(no reconstruct method); use output_sync, nonlinear_sync or kuramoto")
    xi, xo = scattering_ports(agents["scattering_neighbours"][c.agent], len(agents["output"]))
    c.extra_ports = (xi, xo)
    c.in_ports = {**c.in_ports, **xi}
    c.out_ports = {**c.out_ports, **xo}
    c.transforms = [ScatteringTransform(agents["scattering"])]


def _split(ref: str, where: str) -> tuple[str, str]:
    if "." not in ref:
        raise BadInput(f"{where} = {ref!r}: write component.variable, e.g. p1.q or c1.u")
    comp, _, var = ref.partition(".")
    return comp, var


def _end(refs: list[str], role: str, by_plant, by_ctrl, where: str, other: list[str] = ()) -> End:
    pairs = [_split(r, f"{where}.{role}") for r in refs]
    comps = {c for c, _ in pairs}
    if len(comps) != 1:
        raise BadInput(f"{where}.{role} = {refs!r}: a vector end must name one component")
    comp = pairs[0][0]
    names = [v for _, v in pairs]
    if comp in by_plant:
        p = by_plant[comp]
        allowed = p.outputs if role == "from" else p.inputs
        kind = "output" if role == "from" else "input"
        names = [n for v in names for n in _array_elements(p, v, allowed)]
        for v in names:
            if v not in allowed:
                e = p.elements.get(v)
                if e is not None and e.var.causality == kind and not e.type.numeric:
                    ends = (f"{comp}.{v} ({e.type.name}) → {'+'.join(other)}" if role == "from"
                            else f"{'+'.join(other)} → {comp}.{v} ({e.type.name})")
                    raise BadInput(f"{where}: {ends}: {e.type.name} variables are recorded and "
                                   "settable but do not travel on connections (docs/scenario.md, "
                                   "\"Variable types\")")
                raise BadInput(f"{where}.{role} = {comp}.{v!r}: plant {comp!r} has no {kind} "
                               f"{v!r}" + did_you_mean(v, allowed))
        return End("plant", comp, names)
    if comp in by_ctrl:
        c = by_ctrl[comp]
        ports = c.out_ports if role == "from" else c.in_ports
        if len(names) != 1:
            raise BadInput(f"{where}.{role} = {refs!r}: a controller end is one port")
        if names[0] not in ports:
            kind = "output" if role == "from" else "input"
            raise BadInput(f"{where}.{role} = {refs[0]!r}: controller {comp!r} ({c.plugin}) has no "
                           f"{kind} port {names[0]!r}" + did_you_mean(names[0], ports))
        return End("controller", comp, names)
    raise BadInput(f"{where}.{role} = {refs[0]!r}: no component named {comp!r}"
                   + did_you_mean(comp, [*by_plant, *by_ctrl]))


def _array_elements(p: PlantPlan, name: str, allowed: list[str]) -> list[str]:
    """A whole array variable in a connection stands for all its elements, in order."""
    if name in allowed or f"{name}[0]" not in p.elements:
        return [name]
    return [n for n in allowed if n.startswith(name + "[")]


def _check_types(src: End, dst: End, by_plant, by_ctrl, where: str) -> None:
    """Plant → plant connections obey the conversion rules of cosim.fmi_types; a
    controller's float output into an Integer/Boolean input is converted at set time."""
    from .fmi_types import connectable
    if src.kind != "plant" or dst.kind != "plant":
        return
    ps, pd = by_plant[src.component], by_plant[dst.component]
    for a, b in zip(src.names, dst.names):
        ta, tb = ps.elements[a].type, pd.elements[b].type
        if not connectable(ta, tb):
            raise BadInput(f"{where}: {src.component}.{a} ({ta.name}) cannot drive "
                           f"{dst.component}.{b} ({tb.name}); allowed: Boolean → Integer → Real "
                           "(widening only, docs/scenario.md \"Variable types\")")


def signal_kinds(plan_or_plants, component: str, names: list[str]) -> list[str]:
    """The kinds (real / integer / boolean) of a plant end's elements (plants: a list, or
    a dict by name)."""
    by_name = plan_or_plants if isinstance(plan_or_plants, dict) else {q.name: q for q in plan_or_plants}
    p = by_name[component]
    return [p.elements[n].type.kind for n in names]


def _resolve_link(index: int, cn: _Conn, by_plant, by_ctrl, sc: Scenario, clock: Clock,
                  plan_step: int) -> LinkPlan:
    src = _end(cn.src, "from", by_plant, by_ctrl, cn.where, cn.dst)
    dst = _end(cn.dst, "to", by_plant, by_ctrl, cn.where, cn.src)
    _check_types(src, dst, by_plant, by_ctrl, cn.where)
    size = _end_size(src, by_ctrl, "from") or _end_size(dst, by_ctrl, "to") or 1
    for end, role in ((src, "from"), (dst, "to")):
        s = _end_size(end, by_ctrl, role)
        if s and s != size:
            raise BadInput(f"{cn.where}: {'+'.join(cn.src)} carries {size} value(s) but "
                           f"{'+'.join(cn.dst)} takes {s}")
        if end.kind == "controller":
            c = by_ctrl[end.component]
            port = (c.out_ports if role == "from" else c.in_ports)[end.names[0]]
            if port.size == 0:
                old = c.sizes.setdefault(end.names[0], size)
                if old != size:
                    raise BadInput(f"{cn.where}: port {end.component}.{end.names[0]} is connected "
                                   f"with {old} and with {size} values")
    if dst.kind == "controller":
        c = by_ctrl[dst.component]
        port = c.in_ports[dst.names[0]]
        if not port.multi and any(s.port == dst.names[0] for s in c.slots):
            raise BadInput(f"{cn.where}: input port {dst.component}.{dst.names[0]} is already "
                           "connected; only multi-ports take several connections")
        dst.slot = len(c.slots)
        kind = "real"
        if src.kind == "plant":
            kinds = set(signal_kinds(by_plant, src.component, src.names))
            kind = kinds.pop() if len(kinds) == 1 else "real"
        c.slots.append(Slot(dst.names[0], size, src.component, cn.weight, dict(cn.meta), kind))
    where = f"{cn.where}.delay"
    _check_delay(cn.delay, clock, plan_step, where)
    windows = None
    period = None
    if cn.active is not None:
        windows = []
        for w in cn.active:
            if len(w) != 2 or w[1] < w[0]:
                raise BadInput(f"{cn.where}.active = {cn.active!r}: windows are [t_on, t_off]")
            windows.append((clock.ceil(w[0]), clock.ceil(w[1])))      # inf: NEVER
        if cn.period is not None:
            period = clock.exact(cn.period, f"{cn.where}.period", allow_zero=False)
    name = f"{'+'.join(cn.src)}->{'+'.join(cn.dst)}"
    return LinkPlan(index, name, src, dst, size, cn.delay if not cn.local else None,
                    cn.loss if not cn.local else None, cn.weight,
                    cn.initial_history or sc.network.initial_history, windows, period, cn.local,
                    dict(cn.meta), cn.send)


def _check_plant_inputs(links: list[LinkPlan], conns: list[_Conn]) -> None:
    """One driver per plant input; schedules only on links into controllers."""
    driven: dict[tuple[str, str], str] = {}
    for l, cn in zip(links, conns):
        if l.dst.kind != "plant":
            continue
        if l.windows is not None:
            raise BadInput(f"{cn.where}.active: activity windows apply to connections into "
                           "controllers (a plant input has no 'absent' value)")
        for v in l.dst.names:
            key = (l.dst.component, v)
            if key in driven:
                raise BadInput(f"{cn.where}.to: plant input {l.dst.component}.{v} is already driven "
                               f"by {driven[key]}; a plant input takes one connection")
            driven[key] = cn.where


def _check_link_models(links: list[LinkPlan], sc: Scenario, clock: Clock, conns: list[_Conn]) -> None:
    """Build every link's delay and loss model once, so `cosim check` finds what a run would."""
    import numpy as np
    from . import scenario as s
    from .link import make_delay, make_loss
    rng = np.random.default_rng(0)
    for l, cn in zip(links, conns):
        where = f"{cn.where}.delay"
        if isinstance(l.delay, tuple(s.MEDIUM_DELAYS.values())):
            from .net_build import check_media_link
            check_media_link(l, sc, where)
            continue
        if l.delay is not None and not isinstance(l.delay, (int, float, s.ConstantDelaySpec, s.TableDelaySpec,
                                                            s.FunctionDelaySpec, s.JitterDelaySpec)):
            raise BadInput(f"{where} = {l.delay!r}: a delay is a number of seconds or a "
                           "{model = ...} table")
        make_delay(l.delay, clock, rng, where)
        make_loss(l.loss, rng)


def delay_note(plan: Plan, link: LinkPlan) -> str:
    """What `cosim check` adds to a link's delay: the mean an order-preserving jitter link
    really has (it exceeds the requested mean), else ""."""
    from . import scenario as s
    from .link import fifo_mean_delay
    d = link.delay
    from .net_build import network_notes
    notes = network_notes(plan, link)
    if notes:
        return "\n      ".join(notes)
    if not isinstance(d, s.JitterDelaySpec) or d.order != "preserve" or d.std == 0 or link.local:
        return ""
    src = {c.name: c.period for c in plan.controllers} | {p.name: p.period for p in plan.plants}
    mean = fifo_mean_delay(plan.clock.tick, d.mean, d.std, d.min, d.max, src[link.src.component])
    return (f"order preserved: mean delay ≈ {mean:.3g} s, not {d.mean:g} s — a message waits "
            "behind an earlier one drawn later; order = \"reorder\" keeps each drawn delay")


def _check_delay(delay, clock: Clock, step: int, where: str) -> None:
    """A delay is whole ticks (a constant) and at most MAX_DELAY_STEPS steps: a message in
    flight takes one slot per step (cosim.limits)."""
    from . import scenario as s
    if delay is None:
        return
    if isinstance(delay, (int, float)):
        clock.exact(float(delay), where)
        longest = float(delay)
    elif isinstance(delay, s.ConstantDelaySpec):
        clock.exact(delay.delay, where)
        longest = delay.delay
    elif isinstance(delay, s.JitterDelaySpec):
        longest = max(delay.mean, delay.min, delay.max or 0.0)
    elif isinstance(delay, s.TableDelaySpec):
        longest = max(delay.delay)
    else:
        return                                   # functions are checked as they run
    limit = L.MAX_DELAY_STEPS * clock.time(step)
    if longest > limit:
        raise BadInput(f"{where} = {longest!r} s: longer than the limit of {L.MAX_DELAY_STEPS:.0e} "
                       f"steps ({limit:g} s at this step); a message in flight takes one slot per step")


def _end_size(end: End, by_ctrl, role: str) -> int:
    if end.kind == "plant":
        return len(end.names)
    c = by_ctrl[end.component]
    port = (c.out_ports if role == "from" else c.in_ports)[end.names[0]]
    return port.size or c.sizes.get(end.names[0], 0)


def _check_unconnected(controllers: list[ControllerPlan], links: list[LinkPlan]) -> None:
    for c in controllers:
        fed = {s.port for s in c.slots}
        for name, port in c.in_ports.items():
            if name not in fed and not port.multi:
                raise BadInput(f"controller[{c.name}]: input port {name!r} ({c.plugin}) is not "
                               "connected; add a [[connection]] to it or a sense entry")
        for name, port in c.out_ports.items():
            if port.size == 0 and name not in c.sizes:
                c.sizes[name] = 1


def _plant_order(sc: Scenario, plants: list[PlantPlan], links: list[LinkPlan]) -> list[str]:
    names = [p.name for p in plants]
    if sc.simulation.order:
        for n in sc.simulation.order:
            if n not in names:
                raise BadInput(f"simulation.order: no plant {n!r}" + did_you_mean(n, names))
        rest = [n for n in names if n not in sc.simulation.order]
        return list(sc.simulation.order) + rest
    # dependency-derived: zero-delay plant→plant links, declaration order breaks ties/cycles
    import networkx as nx
    g = nx.DiGraph()
    g.add_nodes_from(names)
    for l in links:
        if l.src.kind == l.dst.kind == "plant" and is_zero_delay(l.delay) and l.src.component != l.dst.component:
            g.add_edge(l.src.component, l.dst.component)
    try:
        return list(nx.lexicographical_topological_sort(g, key=names.index))
    except nx.NetworkXUnfeasible:
        return names


def record_types(plan: Plan) -> dict:
    """Arrow type of each recorded plant signal that is not Float64 (cosim.fmi_types)."""
    import pyarrow as pa
    by_plant = {p.name: p for p in plan.plants}
    out = {}
    for sig in plan.record:
        comp, _, var = sig.partition(".")
        p = by_plant.get(comp)
        if p is not None and var in p.elements and p.elements[var].type.arrow != pa.float64():
            out[sig] = p.elements[var].type.arrow
    return out


def _check_verdict(sc: Scenario, agents: dict | None, record: list[str]) -> None:
    """[verdict] judges the agents: it needs [agents], and its signals must be recorded
    for agent 1 (a plant output or a controller output)."""
    if sc.verdict is None:
        return
    if agents is None:
        raise BadInput("[verdict]: a verdict judges the agents of an [agents] section; "
                       "this scenario has none")
    signal = sc.verdict.signal
    if signal is None:
        return
    p1, c1 = agents["plants"][0], agents["controllers"][0]
    known = sorted({r.split(".", 1)[1].split("[")[0] for r in record if r.split(".")[0] in (p1, c1)})
    for name in [signal] if isinstance(signal, str) else signal:
        if name not in known:
            raise BadInput(f"verdict.signal = {name!r}: not a recorded output of the agents "
                           f"({p1}, {c1})" + did_you_mean(name, known))


def _record_list(sc: Scenario, plants: list[PlantPlan], ctrls: list[ControllerPlan]) -> list[str]:
    available = []
    for p in plants:
        available += [f"{p.name}.{v}" for v in p.outputs + p.text_outputs]
    for c in ctrls:
        for name, port in c.out_ports.items():
            size = port.size or c.sizes.get(name, 1)
            available += [f"{c.name}.{name}"] if size == 1 else [f"{c.name}.{name}[{i}]" for i in range(size)]
    recorded = available if sc.simulation.record is None else list(sc.simulation.record)
    for k, plot in enumerate(sc.simulation.plots):
        for sig in plot.signals:
            if sig not in recorded:
                raise BadInput(f"simulation.plots[{k}] ({plot.name}): {sig!r} is not a recorded signal"
                               + did_you_mean(sig, recorded))
    if sc.simulation.record is None:
        return available
    for k, sig in enumerate(sc.simulation.record):
        if sig in sc.simulation.record[:k]:
            raise BadInput(f"simulation.record: {sig!r} is listed twice")
        if sig not in available:
            raise BadInput(f"simulation.record: {sig!r} is not a plant output or controller output"
                           + did_you_mean(sig, available))
    return list(sc.simulation.record)
