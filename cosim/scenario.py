"""Scenario files: TOML → validated `Scenario` (pydantic), with `--set` overrides.

This module checks the *form* of a file (keys, types, ranges). Whether the FMUs,
variables, plug-ins and ports exist is checked when the scenario is resolved
(`cosim.resolve`), which also expands the `[agents]` section.
"""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal, Union

from pydantic import (BaseModel, BeforeValidator, ConfigDict, Field, ValidationError,
                      field_validator, model_validator)
from pydantic_core import PydanticCustomError

from . import limits as L
from .errors import BadInput, did_you_mean

InitialHistory = Literal["hold_initial", "zero", "none"]


class _Strict(BaseModel):
    # strict: a string is not a number and true is not 1; finite: inf/nan only where a
    # field says so (an open-ended activity window)
    model_config = ConfigDict(extra="forbid", validate_assignment=False, strict=True,
                              allow_inf_nan=False)


def field_error(field: str, value: Any, text: str) -> PydanticCustomError:
    """An error about one field of a model, raised from a model validator: the message
    names `<section>.<field> = <value>` instead of the section alone."""
    return PydanticCustomError("cosim_field", "{text}", {"field": field, "value": value, "text": text})


# -- bounded numbers (cosim.limits; docs/scenario.md "Limits") ---------------------------

Seconds = Annotated[float, Field(ge=0, le=L.MAX_SECONDS)]
PositiveSeconds = Annotated[float, Field(gt=0, le=L.MAX_SECONDS)]
Resolution = Annotated[float, Field(ge=L.MIN_TICK, le=L.MAX_SECONDS)]
Timeout = Annotated[float, Field(gt=0, le=L.MAX_TIMEOUT)]
Probability = Annotated[float, Field(ge=0, le=1)]
Seed = Annotated[int, Field(ge=0, le=L.INT64_MAX)]
CanId = Annotated[int, Field(ge=0, le=L.MAX_CAN_ID)]
Bitrate = Annotated[int, Field(ge=L.MIN_BITRATE, le=L.MAX_BITRATE)]


def _scalar(v: Any):
    """A plant parameter or start value: a finite number, an int64, true/false or a string."""
    if isinstance(v, bool) or isinstance(v, str):
        return v
    if isinstance(v, int):
        if not L.INT64_MIN <= v <= L.INT64_MAX:
            raise ValueError("an integer here must fit in 64 bits (|n| < 2**63)")
        return v
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError("a number here must be finite")
        return v
    raise ValueError("expected a number, true/false or a string")


Scalar = Annotated[Union[float, int, bool, str], BeforeValidator(_scalar)]


def _plant_value(v: Any):
    """A [[plant]] parameter or start value: a scalar, or a list of them for an array
    variable (checked against the variable's shape when the FMU is read)."""
    if isinstance(v, list):
        if len(v) > L.MAX_ARRAY_VALUES:
            raise ValueError(f"an array value has at most {L.MAX_ARRAY_VALUES} entries")
        return [_scalar(x) for x in v]
    return _scalar(v)


PlantValue = Annotated[Any, BeforeValidator(_plant_value)]


def _per_agent_scalar(v: Any):
    """[agents] plant values: one scalar for all agents, or a list of one per agent."""
    if isinstance(v, list):
        if len(v) > L.MAX_AGENTS:
            raise ValueError(f"a per-agent list has at most {L.MAX_AGENTS} entries (agents.n)")
        for x in v:
            _scalar(x)
        return v
    return _scalar(v)


PerAgentScalar = Annotated[Any, BeforeValidator(_per_agent_scalar)]


def Bounded(item, n: int = L.MAX_TABLE):
    """A list of at most n entries (Limits)."""
    return Annotated[list[item], Field(max_length=n)]


# -- link models -------------------------------------------------------------------------

class ConstantDelaySpec(_Strict):
    model: Literal["constant"] = "constant"
    delay: Seconds = 0.0


class TableDelaySpec(_Strict):
    """Delay as a piecewise-linear table of send time t; held constant beyond the ends."""
    model: Literal["table"]
    t: Bounded(Seconds)
    delay: Bounded(Seconds)

    @model_validator(mode="after")
    def _shape(self):
        if len(self.t) != len(self.delay) or not self.t:
            raise field_error("delay", self.delay, "t and delay must be non-empty lists of "
                              f"the same length (t has {len(self.t)}, delay {len(self.delay)})")
        if any(b <= a for a, b in zip(self.t, self.t[1:])):
            raise field_error("t", self.t, "t must be strictly increasing")
        return self


class FunctionDelaySpec(_Strict):
    """Delay as an expression of the send time t (numpy functions as np.*, math as m.*)."""
    model: Literal["function"]
    expr: str


class JitterDelaySpec(_Strict):
    """mean + std·N(0, 1) clipped to [min, max]; order 'preserve' (FIFO) or 'reorder'."""
    model: Literal["jitter"]
    mean: Seconds
    std: Seconds
    min: Seconds = 0.0
    max: Seconds | None = None
    order: Literal["preserve", "reorder"] = "preserve"

    @model_validator(mode="after")
    def _bounds(self):
        if self.max is not None and self.max < self.min:
            raise field_error("max", self.max, f"below min = {self.min:g}; give max >= min")
        return self


class CanDelaySpec(_Strict):
    """Delay from CAN bus timing (bit rate, frame length, arbitration); see cosim.can_timing."""
    model: Literal["can"]
    bus: str = "can0"
    id: CanId | None = None


class EthernetDelaySpec(_Strict):
    """Delay through a switched Ethernet of [network.buses.<bus>]; see cosim.net_ethernet."""
    model: Literal["ethernet"]
    bus: str = "eth0"


class TdmaDelaySpec(_Strict):
    """Delay of a TDMA network's slot schedule; see cosim.net_tdma."""
    model: Literal["tdma"]
    bus: str = "tdma0"


class WirelessDelaySpec(_Strict):
    """Delay and loss of a CSMA/CA radio channel; see cosim.net_wireless."""
    model: Literal["wireless"]
    bus: str = "wlan0"


# link delay models that put the link on a shared medium of [network.buses]
MEDIUM_DELAYS = {"can": CanDelaySpec, "ethernet": EthernetDelaySpec, "tdma": TdmaDelaySpec,
                 "wireless": WirelessDelaySpec}
_DELAY_MODELS = {"constant": ConstantDelaySpec, "table": TableDelaySpec,
                 "function": FunctionDelaySpec, "jitter": JitterDelaySpec, **MEDIUM_DELAYS}


def _pick_model(v: Any, models: dict, what: str):
    """Dispatch a {model = "..."} table to its class; an error names the key inside it."""
    if isinstance(v, BaseModel) or not isinstance(v, dict):
        return v
    name = v.get("model", "constant" if "constant" in models else None)
    if not isinstance(name, str) or name not in models:
        raise field_error("model", name, f"unknown {what} model {name!r}"
                          + did_you_mean(str(name), models))
    return _nested(models[name], v, f" ({what} model {name!r})")


def _delay(v: Any):
    if isinstance(v, bool) or not isinstance(v, (int, float, dict, BaseModel)):
        raise ValueError("a delay is a number of seconds or a {model = ...} table")
    if isinstance(v, (int, float)):
        if not math.isfinite(v) or v < 0:
            raise ValueError("a delay must be a finite number of seconds >= 0")
        if v > L.MAX_SECONDS:
            raise ValueError(f"a delay is at most {L.MAX_SECONDS:g} s{_LIMITS}")
        return float(v)
    return _pick_model(v, _DELAY_MODELS, "delay")


DelaySpec = Annotated[Any, BeforeValidator(_delay)]


def delay_value(v: Any, where: str):
    """A delay written where the schema does not reach (an edge-list entry), validated as a
    `delay = …` key is: seconds as a float, or a *DelaySpec."""
    try:
        return _delay(v)
    except PydanticCustomError as exc:
        ctx = exc.context or {}
        key = ".".join(str(x) for x in _as_loc(ctx.get("field", ())))
        raise BadInput(f"{where}.{key} = {show(ctx.get('value'))}: {ctx.get('text', exc)}") from None
    except ValueError as exc:
        raise BadInput(f"{where} = {show(v)}: {exc}") from None


class BernoulliLossSpec(_Strict):
    model: Literal["bernoulli"]
    p: Probability


class GilbertElliottLossSpec(_Strict):
    """Two-state burst loss: good→bad with p_gb, bad→good with p_bg per message."""
    model: Literal["gilbert_elliott"]
    p_gb: Probability
    p_bg: Probability
    loss_good: Probability = 0.0
    loss_bad: Probability = 1.0


_LOSS_MODELS = {"bernoulli": BernoulliLossSpec, "gilbert_elliott": GilbertElliottLossSpec}


def _loss(v: Any):
    if not isinstance(v, (dict, BaseModel)):
        raise ValueError("a loss is a table {model = \"bernoulli\", p = ...} or "
                         "{model = \"gilbert_elliott\", ...}")
    if isinstance(v, dict) and "model" not in v:
        raise ValueError("a loss table needs model = \"bernoulli\" or \"gilbert_elliott\"")
    return _pick_model(v, _LOSS_MODELS, "loss")


LossSpec = Annotated[Any, BeforeValidator(_loss)]


class ChangeSendSpec(_Strict):
    """Event-triggered sending: on a change beyond absolute + relative·|last sent|."""
    on: Literal["change"]
    absolute: float = Field(0.0, ge=0)
    relative: float = Field(0.0, ge=0)
    max_interval: PositiveSeconds | None = None


class PeriodSendSpec(_Strict):
    """The link sends at its own rate, at most once every `every` seconds."""
    on: Literal["period"]
    every: PositiveSeconds


def _send(v: Any):
    if isinstance(v, dict) and "on" not in v:
        raise ValueError("a send table needs on = \"change\" or on = \"period\"")
    if isinstance(v, dict):
        name = v["on"]
        models = {"change": ChangeSendSpec, "period": PeriodSendSpec}
        if name not in models:
            raise field_error("on", name, f"unknown send trigger {name!r}; on = \"change\" or \"period\"")
        return _nested(models[name], v, f" (send on {name!r})")
    if not isinstance(v, BaseModel):
        raise ValueError("a send trigger is a table {on = \"change\", absolute = ...} or "
                         "{on = \"period\", every = ...}")
    return v


SendSpec = Annotated[Any, BeforeValidator(_send)]


# -- sections ----------------------------------------------------------------------------

class Plot(_Strict):
    name: str = Field(pattern=r"^[A-Za-z0-9_.-]+$")
    signals: list[str]
    title: str | None = None


class Simulation(_Strict):
    # stop_time, step and start_time may be left out of a one-plant scenario: the FMU's
    # DefaultExperiment fills them in (cosim.resolve.apply_default_experiment)
    stop_time: PositiveSeconds | None = None
    step: Resolution | None = None
    tick: Resolution | None = None
    start_time: float | None = Field(None, ge=-L.MAX_SECONDS, le=L.MAX_SECONDS)
    seed: Seed = 0
    algorithm: Literal["jacobi", "gauss-seidel"] = "jacobi"
    order: list[str] | None = None
    record_every: int = Field(1, ge=1, le=L.MAX_STEPS)
    record: list[str] | None = None
    plots: list[Plot] = Field(default_factory=list)
    engine: Literal["auto", "python", "compiled"] = "auto"
    flush_rows: int = Field(10000, ge=1, le=L.MAX_FLUSH_ROWS)
    loop_tolerance: float = Field(1e-10, gt=0, lt=1)       # algebraic loops (cosim.algebraic)
    loop_iterations: int = Field(100, ge=1, le=10_000)

    @model_validator(mode="after")
    def _step_fits(self):
        start = self.start_time or 0.0
        if self.stop_time is not None and self.stop_time <= start:
            raise field_error("stop_time", self.stop_time, f"not after simulation.start_time = "
                              f"{start:g} s; the run goes from start_time to stop_time")
        if self.step is not None and self.stop_time is not None and self.step > self.stop_time - start:
            since = f" - start_time = {start:g} s" if start else ""
            raise field_error("step", self.step, f"longer than simulation.stop_time = "
                              f"{self.stop_time:g} s{since}; a run needs at least one step: shorten "
                              "the step or lengthen the run")
        if self.tick is not None and self.step is not None and self.tick > self.step:
            raise field_error("tick", self.tick, f"coarser than simulation.step = {self.step:g} s; "
                              "the tick is the finest time resolution (<= step)")
        return self


class _PlantFields(_Strict):
    """What a plant is: its FMU and how it is stepped ([[plant]] and [agents].plant)."""
    fmu: str
    fmi_version: Literal[2, 3] | None = None
    interface: Literal["auto", "cs", "me"] = "auto"
    period: PositiveSeconds | None = None
    solver: Literal["cvode", "rk45", "dop853", "lsoda"] = "cvode"


class PlantSpec(_PlantFields):
    name: str
    parameters: dict[str, PlantValue] = Field(default_factory=dict)
    start: dict[str, PlantValue] = Field(default_factory=dict)


class AgentPlantSpec(_PlantFields):
    """The plant of every agent: a plant spec without a name (agents are p1…pN); a list
    value of parameters/start is one value per agent."""
    parameters: dict[str, PerAgentScalar] = Field(default_factory=dict)
    start: dict[str, PerAgentScalar] = Field(default_factory=dict)


def _process_value(v: Any) -> Any:
    """`process`: true / false, or the name of a process group — controllers with the same
    name share one `cosim controller` process (a name that is also a command-line word)."""
    if isinstance(v, bool) or (isinstance(v, str) and re.fullmatch(r"[A-Za-z0-9_.\-]{1,64}", v)):
        return v
    raise PydanticCustomError("process", "expected true, false or a process group's name "
                              "(1 to 64 letters, digits, '_', '.', '-')")


class AgentControllerSpec(_Strict):
    """The controller of every agent (and the common part of a [[controller]])."""
    plugin: str
    process: Annotated[Union[bool, str], BeforeValidator(_process_value)] = False
    parameters: dict[str, Any] = Field(default_factory=dict)
    period: PositiveSeconds | None = None
    # [agents.controller] only: the agents' controllers in this many processes (contiguous)
    processes: Annotated[int, Field(ge=1, le=L.MAX_AGENTS)] | None = None


class AgentsControllerSpec(AgentControllerSpec):
    """[agents.controller]: also whether a vectorized plug-in steps all agents in one call."""
    batch: bool = True


class ControllerSpec(AgentControllerSpec):
    name: str
    plant: str | None = None
    sense: dict[str, Union[str, list[str]]] = Field(default_factory=dict)
    actuate: dict[str, Union[str, list[str]]] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _no_processes(self):
        if self.processes is not None:
            raise field_error("processes", self.processes, "processes = K splits the agents of "
                              "[agents.controller] into K processes; a [[controller]] names its "
                              "group with process = \"group-name\"")
        return self


Endpoint = Union[str, list[str]]
# [t_on, t_off] in s; t_off may be inf (active until the end)
Window = Annotated[list[Annotated[float, Field(ge=0, allow_inf_nan=True)]],
                   Field(min_length=2, max_length=2)]


class Connection(_Strict):
    from_: Endpoint = Field(alias="from")
    to: Endpoint
    delay: DelaySpec | None = None
    loss: LossSpec | None = None
    weight: float = 1.0
    initial_history: InitialHistory | None = None
    active: Bounded(Window) | None = None   # [[t_on, t_off], ...]; None = always
    period: PositiveSeconds | None = None           # repeat `active` with this period
    send: SendSpec | None = None                    # event-triggered / own-rate sending

    model_config = ConfigDict(populate_by_name=True)

    @field_validator("active")
    @classmethod
    def _windows(cls, v):
        for k, (on, off) in enumerate(v or ()):
            if not math.isfinite(on) or on > L.MAX_SECONDS or off < on or \
                    (math.isfinite(off) and off > L.MAX_SECONDS) or math.isnan(off):
                raise ValueError(f"window #{k + 1} = [{on:g}, {off:g}]: a window is [t_on, t_off] "
                                 f"with 0 <= t_on <= t_off, t_on finite, t_off <= {L.MAX_SECONDS:g} "
                                 "or inf")
        return v


class CanStreamSpec(_Strict):
    """Background traffic: a periodic frame no link carries (another ECU's message), every
    `period` s, or as often as takes the share `load` of the bus (period = frame time / load)."""
    id: CanId
    period: PositiveSeconds | None = None
    load: float | None = Field(None, gt=0, le=10)
    bytes: int = Field(8, ge=0, le=64)
    offset: Seconds = 0.0

    @model_validator(mode="after")
    def _rate(self):
        if (self.period is None) == (self.load is None):
            raise field_error("period", self.period, "give either period (s) or load (share of "
                              "the bus) of a background stream")
        return self


class CanBusSpec(_Strict):
    kind: Literal["can"] = "can"
    bitrate: Bitrate = 500_000
    fd: bool = False
    data_bitrate: Bitrate | None = None
    stuffing: Literal["worst", "exact"] = "worst"
    background: Bounded(CanStreamSpec) = Field(default_factory=list)


class EthernetSpec(_Strict):
    """Switched Ethernet: one store-and-forward switch, a full-duplex port per station."""
    kind: Literal["ethernet"]
    bitrate: Annotated[int, Field(ge=L.MIN_BITRATE, le=100_000_000_000)] = 100_000_000
    switch_delay: Seconds = 0.0


class TdmaSpec(_Strict):
    """A cyclic slot schedule: slot i of every cycle belongs to station schedule[i]."""
    kind: Literal["tdma"]
    bitrate: Bitrate
    slot: Annotated[float, Field(ge=1e-9, le=L.MAX_SECONDS)]      # s; at least 1 ns
    schedule: Bounded(str) = Field(min_length=1)
    overhead: int = Field(0, ge=0, le=1500)        # bytes per frame besides the payload


class WirelessSpec(_Strict):
    """CSMA/CA radio (IEEE 802.15.4-style defaults: 250 kbit/s, 320 µs backoff slots)."""
    kind: Literal["wireless"]
    bitrate: Bitrate = 250_000
    slot_time: Annotated[float, Field(ge=1e-9, le=1.0)] = 320e-6    # s; at least 1 ns
    difs: Seconds = 128e-6
    sifs: Seconds = 192e-6
    ack_timeout: Seconds = 864e-6
    ack_bytes: int = Field(11, ge=0, le=1500)
    overhead: int = Field(17, ge=0, le=1500)       # bytes: PHY header + MAC header + FCS
    cw_min: int = Field(8, ge=1, le=1024)
    cw_max: int = Field(32, ge=1, le=65536)
    retry_limit: int = Field(3, ge=0, le=64)
    error_rate: Probability | None = None
    positions: dict[str, Annotated[list[float], Field(min_length=2, max_length=3)]] | None = None
    tx_power_dbm: float = 0.0
    reference_loss_db: float = 40.0                # path loss at 1 m
    path_loss_exponent: float = Field(3.0, gt=0, le=10)
    noise_dbm: float = -100.0
    sensitivity_dbm: float = -85.0

    @model_validator(mode="after")
    def _error_source(self):
        if self.error_rate is None and self.positions is None:
            raise field_error("kind", self.kind, "a wireless network needs its packet errors: "
                              "error_rate = p, or positions = { station = [x, y], ... } for "
                              "the path-loss model")
        if self.cw_max < self.cw_min:
            raise field_error("cw_max", self.cw_max, f"below cw_min = {self.cw_min}")
        return self


_BUS_KINDS = {"can": CanBusSpec, "ethernet": EthernetSpec, "tdma": TdmaSpec, "wireless": WirelessSpec}


def _bus(v: Any):
    if not isinstance(v, (dict, BaseModel)):
        raise ValueError("a named network is a table, e.g. { bitrate = 500000 } (CAN) or "
                         "{ kind = \"tdma\", ... }")
    if isinstance(v, dict):
        name = v.get("kind", "can")
        if name not in _BUS_KINDS:
            raise field_error("kind", name, f"unknown network kind {name!r}" + did_you_mean(str(name), _BUS_KINDS))
        return _nested(_BUS_KINDS[name], v, f" (network kind {name!r})")
    return v


BusSpec = Annotated[Any, BeforeValidator(_bus)]


class ExecutionSpec(_Strict):
    """A task's execution time: constant `value`, a cyclic `table`, or a seeded draw."""
    model: Literal["constant", "table", "uniform", "normal"] = "constant"
    value: Seconds = 0.0
    table: Bounded(Seconds) | None = None
    min: Seconds = 0.0
    max: Seconds | None = None
    mean: Seconds = 0.0
    std: Seconds = 0.0

    @model_validator(mode="after")
    def _parameters(self):
        if self.model == "table" and not self.table:
            raise field_error("table", self.table, "a table execution time needs table = [s, ...]")
        if self.model in ("uniform", "normal") and self.max is None:
            raise field_error("max", self.max, f"a {self.model} execution time needs max (s), "
                              "the bound schedulability is checked with")
        if self.max is not None and self.max < self.min:
            raise field_error("max", self.max, f"below min = {self.min:g}")
        return self


def _execution(v: Any):
    if isinstance(v, bool):
        raise ValueError("an execution time is seconds or a {model = ...} table")
    if isinstance(v, (int, float)):
        return ExecutionSpec(value=float(v))
    return v


class TaskSpec(_Strict):
    execution_time: Annotated[ExecutionSpec, BeforeValidator(_execution)] = Field(default_factory=ExecutionSpec)
    priority: int | None = None                    # fixed_priority: lower = more urgent
    deadline: PositiveSeconds | None = None        # relative; default: the period


class NodeSpec(_Strict):
    """A processor shared by controllers (tasks, by controller name) under a policy."""
    policy: Literal["fixed_priority", "rate_monotonic", "deadline_monotonic", "edf"] = "rate_monotonic"
    tasks: dict[str, TaskSpec]

    @model_validator(mode="after")
    def _priorities(self):
        if self.policy == "fixed_priority":
            missing = [n for n, t in self.tasks.items() if t.priority is None]
            if missing:
                raise field_error("tasks", missing, "policy fixed_priority needs a priority for "
                                  "every task (lower = more urgent): " + ", ".join(missing))
        return self


# -- carrier option tables: [network.zenoh] and [network.can] ----------------------------

def _endpoints(v: Any):
    """One Zenoh endpoint or a list of them, each like "tcp/127.0.0.1:7447"."""
    if isinstance(v, str):
        v = [v]
    if not (isinstance(v, list) and all(isinstance(e, str) and "/" in e for e in v)):
        raise ValueError("a list of Zenoh endpoints such as \"tcp/127.0.0.1:7447\"")
    return v


Endpoints = Annotated[list[str], BeforeValidator(_endpoints)]


class _CarrierOptions(_Strict):
    """Keys both carriers take (the lock-step protocol's, cosim.protocol.Timeouts)."""
    run_id: str | None = Field(None, min_length=1)
    spawn: bool = True
    connect_timeout: Timeout = 60.0
    setup_timeout: Timeout = 60.0
    idle_timeout: Timeout | None = None      # default: max(15, step timeout + 2 heartbeats)
    heartbeat: Timeout = 1.0
    stop_timeout: Timeout = 5.0
    auth: bool | None = None                 # default: on when the controllers are spawned
    key_file: str | None = Field(None, min_length=1)


class ZenohOptionsSpec(_CarrierOptions):
    mode: Literal["peer", "client"] = "peer"
    listen: Endpoints | None = None
    connect: Endpoints = Field(default_factory=list)
    controller_connect: Endpoints | None = None    # where spawned controllers connect
    config_file: str | None = None
    config: dict[str, Any] = Field(default_factory=dict)
    multicast_scouting: bool = False

    @model_validator(mode="after")
    def _client_and_file(self):
        if self.mode == "client" and not self.connect:
            raise field_error("mode", self.mode, "a client needs connect = [\"tcp/<router>:7447\"], "
                              "the router(s) to connect to")
        if self.config_file is not None and not Path(self.config_file).is_file():
            raise field_error("config_file", self.config_file, "no such file")
        return self


class CanOptionsSpec(_CarrierOptions):
    interface: Literal["remote", "virtual", "socketcan"] = "remote"
    server: str | None = Field(None, pattern="://")
    server_impl: Literal["python-can-remote", "relay"] = "python-can-remote"
    channel: str | None = None
    segments: Literal["per_controller", "shared"] = "per_controller"
    fd: bool = False
    brs: bool = True
    encoding: Literal["float64", "float32", "scaled"] = "float64"
    bits: int = Field(16, ge=2, le=64)
    scale: float = Field(1e-3, gt=0)
    offset: float = 0.0
    dbc: str | None = None
    base_id: CanId = 0x100
    extended_ids: bool = False

    @model_validator(mode="after")
    def _channel(self):
        if self.interface == "socketcan" and not self.channel:
            raise field_error("interface", self.interface, "socketcan needs channel, e.g. \"can0\"")
        return self


def _options_table(model):
    """Validate a carrier table with its model but keep the user's table as given (the
    carriers read the table; defaults stay theirs)."""
    def check(v: Any):
        if isinstance(v, dict):
            _nested(model, v)
        return v
    return Annotated[dict[str, Any], BeforeValidator(check)]


class NetworkSpec(_Strict):
    carrier: Literal["inproc", "zenoh", "can"] = "inproc"
    delay: DelaySpec | None = None
    loss: LossSpec | None = None
    initial_history: InitialHistory = "hold_initial"
    timeout: Timeout = 10.0
    zenoh: _options_table(ZenohOptionsSpec) = Field(default_factory=dict)
    can: _options_table(CanOptionsSpec) = Field(default_factory=dict)
    buses: dict[str, BusSpec] = Field(default_factory=dict)
    nodes: dict[str, NodeSpec] = Field(default_factory=dict)


class Scattering(_Strict):
    b: float = Field(gt=0)      # wave impedance


class SwitchPhase(_Strict):
    edges: Bounded(list[Any], L.MAX_EDGES)
    dwell: PositiveSeconds


class GraphSpec(_Strict):
    topology: Literal["ring", "line", "path", "star", "complete", "random", "edges"] = "edges"
    edges: Bounded(list[Any], L.MAX_EDGES) | None = None
    directed: bool = False
    p: Probability | None = None                   # random: edge probability
    seed: Seed | None = None
    delay: DelaySpec | None = None
    weight: float = 1.0
    schedule: Bounded(SwitchPhase) | None = None
    schedule_function: str | None = None           # "module:function" of t → edge list
    scattering: Scattering | None = None
    loss: LossSpec | None = None
    send: SendSpec | None = None                   # event-triggered / own-rate sending of every edge


class Agents(_Strict):
    """N agents (plant + controller each) coupled over a graph."""
    n: int = Field(ge=1, le=L.MAX_AGENTS)
    plant: AgentPlantSpec
    controller: AgentsControllerSpec
    output: Union[str, list[str]]
    input: Union[str, list[str]]
    graph: GraphSpec
    plant_names: Bounded(str, L.MAX_AGENTS) | None = None
    controller_names: Bounded(str, L.MAX_AGENTS) | None = None


class Verdict(_Strict):
    """Criteria of the verdict (see cosim.metrics)."""
    signal: Union[str, list[str], None] = None
    after: Seconds | None = None
    tol: float = Field(1e-3, gt=0)
    expect: Literal["synchronized", "anti-synchronized", "converged to rest", "bounded",
                    "diverged"] | None = None
    diverge_factor: float = Field(10.0, gt=1)
    diverge_rate: float | None = None         # 1/s: diverged by the window's growth rate instead
    energy_tol: float = Field(1e-6, ge=0)
    delayed: bool = False


class InputSpec(_Strict):
    """[[input]]: a CSV or Parquet table whose columns drive plant inputs (cosim.inputs)."""
    file: Annotated[str, Field(min_length=1)]
    time: str = "time"
    interpolation: Literal["linear", "hold"] = "linear"
    columns: dict[str, Endpoint] | None = None      # column → "plant.input" (or a list)


class Scenario(_Strict):
    simulation: Simulation = Field(default_factory=Simulation)
    plant: list[PlantSpec] = Field(default_factory=list)
    controller: list[ControllerSpec] = Field(default_factory=list)
    connection: list[Connection] = Field(default_factory=list)
    input: list[InputSpec] = Field(default_factory=list)
    network: NetworkSpec = Field(default_factory=NetworkSpec)
    agents: Agents | None = None
    verdict: Verdict | None = None
    description: str | None = None
    metrics: dict[str, Any] = Field(default_factory=dict)

    @field_validator("plant")
    @classmethod
    def _unique_plants(cls, v):
        _unique([p.name for p in v], "plant")
        return v

    @field_validator("controller")
    @classmethod
    def _unique_controllers(cls, v):
        _unique([c.name for c in v], "controller")
        return v


def _unique(names: list[str], section: str) -> None:
    seen = set()
    for i, n in enumerate(names):
        if n in seen:
            raise ValueError(f"[[{section}]] #{i + 1}: name {n!r} is used twice")
        seen.add(n)


# -- error messages ----------------------------------------------------------------------
# pydantic's errors become one sentence: file, key path (array entries by name), the value
# as the user wrote it, and what is expected — no pydantic type names or error codes.

_SIMPLE = {"float_type": "a number", "float_parsing": "a number", "finite_number": "a finite number",
           "int_type": "a whole number", "int_parsing": "a whole number",
           "int_from_float": "a whole number", "bool_type": "true or false",
           "bool_parsing": "true or false", "string_type": "a string",
           "list_type": "a list [...]", "dict_type": "a table {...}", "model_type": "a table {...}",
           "model_attributes_type": "a table {...}", "string_too_short": "a non-empty string"}
_PATTERNS = {"://": "a URL such as \"ws://127.0.0.1:54701\"",
             r"^[A-Za-z0-9_.-]+$": "a name of letters, digits, '_', '.' and '-'"}
_LIMITS = " (a limit: docs/scenario.md, Limits)"


def _is_tag(item) -> bool:
    """pydantic puts union members and validators into error locations ('float',
    'list[str]', 'function-after[...]', 'ConstantDelaySpec'); they are not keys."""
    return isinstance(item, str) and (item in ("float", "int", "bool", "str", "none")
                                      or "[" in item or item[:1].isupper())


def _num(x) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def show(value: Any, width: int = 60) -> str:
    """A value in a message: numbers as numbers (never np.float64(…)), short."""
    if hasattr(value, "item") and hasattr(value, "dtype") and getattr(value, "ndim", 1) == 0:
        value = value.item()          # numpy scalar → int/float/bool
    text = repr(value)
    return text if len(text) <= width else text[: width - 1] + "…"


def _expect(err: dict) -> str | None:
    t, ctx = err["type"], err.get("ctx") or {}
    if t in _SIMPLE:
        return _SIMPLE[t]
    if t == "literal_error":
        return "one of " + str(ctx.get("expected", ""))
    for kind, op in (("greater_than", ">"), ("greater_than_equal", ">="), ("less_than", "<"),
                     ("less_than_equal", "<=")):
        if t == kind:
            bound = next(iter(ctx.values()))
            hint = _LIMITS if (op.startswith("<") and bound > 1) or \
                bound in (L.MIN_TICK, L.MIN_BITRATE) else ""
            return f"a number {op} {_num(bound)}{hint}"
    if t == "too_long":
        return f"at most {ctx.get('max_length')} entries{_LIMITS}"
    if t == "too_short":
        return f"at least {ctx.get('min_length')} entries"
    if t == "string_pattern_mismatch":
        return _PATTERNS.get(ctx.get("pattern"), f"a string matching {ctx.get('pattern')}")
    return None


def _plain(err: dict, group: list[dict] | None = None) -> str:
    """What is wrong, in words."""
    t = err["type"]
    if t == "cosim_field":
        return err["ctx"]["text"]
    if t in ("value_error", "assertion_error"):
        return err["msg"].removeprefix("Value error, ").removeprefix("Assertion failed, ")
    expected = []
    for e in group or [err]:
        x = _expect(e)
        if x and x not in expected:
            expected.append(x)
    if expected:
        return "expected " + " or ".join(expected)
    return err["msg"]


def _first_error(errors: list[dict]) -> tuple[dict, list[dict]]:
    """The error to report, and the errors of the same key (a union's members). A
    misspelt required key is reported as the unknown key it is, not as a missing one."""
    missing = {e["loc"][:-1] for e in errors if e["type"] == "missing"}
    err = next((e for e in errors if e["type"] == "extra_forbidden" and e["loc"][:-1] in missing),
               errors[0])
    key = tuple(x for x in err["loc"] if not _is_tag(x))
    return err, [e for e in errors if tuple(x for x in e["loc"] if not _is_tag(x)) == key]


def _nested(model, v: Any, note: str = ""):
    """Validate a table against `model` inside a field validator; an error names the key
    inside the table (e.g. network.delay.mean)."""
    try:
        return model.model_validate(v)
    except ValidationError as exc:
        err, group = _first_error(exc.errors())
        loc = tuple(x for x in err["loc"] if not _is_tag(x))
        value = err.get("input")
        if err["type"] == "cosim_field":
            loc += _as_loc(err["ctx"]["field"])
            value = err["ctx"]["value"]
        if err["type"] == "missing":
            raise PydanticCustomError("cosim_field", "{text}", {
                "field": loc, "value": None, "missing": True, "text": note}) from None
        if err["type"] == "extra_forbidden":
            known = [f.alias or n for n, f in model.model_fields.items()]
            raise PydanticCustomError("cosim_field", "{text}", {
                "field": loc, "value": value, "unknown": True,
                "text": did_you_mean(str(loc[-1]), known)}) from None
        raise field_error(loc, value, _plain(err, group) + note) from None


def _as_loc(field) -> tuple:
    return tuple(field) if isinstance(field, (tuple, list)) else tuple(str(field).split("."))


def _describe_error(path: Path | str, raw: dict, exc: ValidationError) -> str:
    return f"{path}: {explain(exc, raw)}"


def explain(exc: ValidationError, raw: Any = None) -> str:
    """One validation error as `key = value: what is expected` (keys found in `raw`, the
    data validated, name array entries by their name)."""
    err, group = _first_error(exc.errors())
    kind = err["type"]
    loc = tuple(err.get("loc", ()))
    value = err.get("input")
    if kind == "cosim_field":
        loc += _as_loc(err["ctx"]["field"])
        value = err["ctx"]["value"]
    keys: list[str] = []
    node: Any = raw if raw is not None else {}
    for i, item in enumerate(loc):
        if isinstance(item, int):
            entry = node[item] if isinstance(node, list) and item < len(node) else None
            name = entry.get("name") if isinstance(entry, dict) else None
            label = name if isinstance(name, str) and re.fullmatch(r"[\w-]+", name) else item
            if keys:
                keys[-1] += f"[{label}]"
            else:
                keys.append(f"[{label}]")
            node = entry
        elif isinstance(node, dict) and item in node:
            keys.append(item)
            node = node[item]
        elif not _is_tag(item) or (kind == "missing" and i == len(loc) - 1):
            keys.append("from" if item == "from_" else str(item))
            node = None
    where = ".".join(keys) or "(top level)"
    if kind == "extra_forbidden":
        return f"unknown key {where!r}" + did_you_mean(keys[-1], _known_keys(keys))
    if kind == "cosim_field" and err["ctx"].get("unknown"):
        return f"unknown key {where!r}" + err["ctx"]["text"]
    if kind == "missing" or kind == "cosim_field" and err["ctx"].get("missing"):
        return f"{where}: required key is missing" + (err.get("ctx") or {}).get("text", "")
    msg = _plain(err, group)
    if kind == "literal_error" and isinstance(value, str):
        expected = re.findall(r"'([^']*)'", str(err.get("ctx", {}).get("expected", "")))
        hint = did_you_mean(value, expected)
        if hint.startswith(" (did"):
            msg += hint
    return f"{where} = {show(value)}: {msg}"


def _known_keys(keys: list[str]) -> list[str]:
    """Field names of the section that held an unknown key (for 'did you mean')."""
    model: Any = Scenario
    for k in keys[:-1]:
        base = k.split("[")[0]
        fields = getattr(model, "model_fields", {})
        field = fields.get(base) or fields.get(base + "_")
        if field is None:
            return []
        for candidate in _unwrap(field.annotation):
            if hasattr(candidate, "model_fields"):
                model = candidate
                break
        else:
            return []
    fields = getattr(model, "model_fields", {})
    return [(f.alias or n) for n, f in fields.items()]


def _unwrap(ann) -> list:
    args = getattr(ann, "__args__", None)
    if not args:
        return [ann]
    out = []
    for a in args:
        out.extend(_unwrap(a))
    return out


# -- loading -----------------------------------------------------------------------------

def load_raw(path: str | Path) -> dict:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise BadInput(f"{path}: no such scenario file") from None
    except OSError as exc:
        raise BadInput(f"{path}: cannot read the scenario file: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise BadInput(f"{path}: not a UTF-8 text file (byte {exc.start}); save it as UTF-8") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise BadInput(f"{path}: not valid TOML: {exc}") from None


def parse_value(text: str) -> Any:
    """A --set value: TOML syntax (numbers, true/false, "strings", [lists], {tables}); else a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_override(raw: dict, assignment: str, source: str = "--set") -> None:
    """Apply one KEY=VALUE with a dotted path. Array sections are addressed by name:
    `plant.p1.parameters.L=2`, `controller.c1.parameters.K=3`; or by index `plant.0.fmu=...`."""
    if "=" not in assignment:
        raise BadInput(f"{source} {assignment!r}: expected KEY=VALUE, e.g. network.delay=0.5")
    key, _, value_text = assignment.partition("=")
    key = key.strip()
    parts = [p for p in key.split(".") if p]
    if not parts:
        raise BadInput(f"{source} {assignment!r}: empty key")
    node: Any = raw
    for i, part in enumerate(parts[:-1]):
        here = ".".join(parts[: i + 1])
        if isinstance(node, list):
            node = _pick(node, part, here, source)
            continue
        if not isinstance(node, dict):
            raise BadInput(f"{source} {key}: {here} is a value, not a section")
        if part not in node:
            if i == 0 and part in ("plant", "controller", "connection"):
                hint = (f"; with [agents] use agents.{part}.…" if "agents" in raw and part != "connection" else "")
                raise BadInput(f"{source} {key}: the scenario has no [[{part}]] entries{hint}")
            node[part] = {}
        node = node[part]
    last = parts[-1]
    value = parse_value(value_text.strip())
    if isinstance(node, list):
        raise BadInput(f"{source} {key}: address a field of an array entry, e.g. plant.p1.fmu=...")
    if not isinstance(node, dict):
        raise BadInput(f"{source} {key}: {'.'.join(parts[:-1])} is a value, not a section")
    node[last] = value


def _pick(entries: list, part: str, here: str, source: str):
    if part.isdigit() and int(part) < len(entries):
        return entries[int(part)]
    for entry in entries:
        if isinstance(entry, dict) and entry.get("name") == part:
            return entry
    names = [e["name"] for e in entries if isinstance(e, dict) and isinstance(e.get("name"), str)]
    raise BadInput(f"{source} {here}: no entry named {part!r}" + did_you_mean(part, names))


def validate(raw: dict, path: str | Path = "<scenario>") -> Scenario:
    try:
        return Scenario.model_validate(raw)
    except ValidationError as exc:
        raise BadInput(_describe_error(path, raw, exc)) from None


def load_scenario(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> tuple[Scenario, dict]:
    """(validated scenario, raw dict with overrides applied). The raw dict goes to run.json."""
    raw = load_raw(path)
    for assignment in overrides:
        try:
            apply_override(raw, assignment)
        except BadInput as exc:
            raise BadInput(f"{path}: {exc}") from None
    scenario = validate(raw, path)
    return scenario, raw

