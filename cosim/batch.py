"""Batches: the agents of an [agents] block stepped by one vectorized plug-in call.

The layout of a batch is fixed before the run (`BatchLayout`): every input slot of every
member gets a *flat* number (member by member, slots in order), and each input port is a
precomputed index array into that numbering. Per tick `batch_inputs` turns one contiguous
buffer per port (n_port_slots × size, with a presence mask) into what `step_batch` sees:

    SinglePort  values (A × size)  present (A,)                       one row per agent
    MultiPort   values (E × size)  weights (E,)  ptr (A+1,)  row (E,)  source (E,)  edge (E,)

A multi port is CSR by agent: the entries of agent a are ptr[a]:ptr[a+1], in slot order,
only the delivered entries of active links (what `Neighbours` would hold). When every
entry is present the precomputed arrays are reused and `values` is the port's buffer
itself; otherwise one boolean selection per array.

Row k of a port's buffer is the port's k-th connection in `PortLayout.flat` order (agent
by agent, slots in order; a single port has one row per agent, −1 where an agent has no
connection). An array-based master (the compiled loop's Python hook) keeps every link's
held value in one block (`bind_block`): a port's buffer is then one indexing of the block
with a precomputed (n × size) index array, its presence mask the links' has-held flags.
The Python master's batch reads the links into the buffers (`port_buffers`); a batch
handed per-agent `Delivery`s flattens them first (`gather`).
"""

from __future__ import annotations

import operator
from dataclasses import dataclass
from itertools import repeat
from typing import Any, Mapping, Sequence

import numpy as np

from .errors import RunFailure, traceback_text

_I = np.int64


@dataclass
class SinglePort:
    values: np.ndarray          # (A, size); a row that is not present is 0
    present: np.ndarray         # (A,) bool


@dataclass
class MultiPort:
    values: np.ndarray          # (E, size)
    weights: np.ndarray         # (E,)
    ptr: np.ndarray             # (A + 1,): agent a's entries are ptr[a]:ptr[a+1]
    row: np.ndarray             # (E,) receiving agent's row
    source: np.ndarray          # (E,) sending agent's row, -1 if not an agent of the batch
    edge: np.ndarray            # (E,) index of the connection in `meta`
    meta: tuple                 # one mapping per connection of the block (edge, delay, …)
    edge_row: np.ndarray        # (C,) receiving row of each connection (C = len(meta))
    edge_weights: np.ndarray    # (C,) weight of each connection

    @property
    def counts(self) -> np.ndarray:
        """Entries per agent (A,)."""
        return np.diff(self.ptr)

    def nbr_sum(self, terms: np.ndarray) -> np.ndarray:
        """Per agent Σ_k terms[ptr[a] + k] in slot order from 0.0 (A × …): the same
        roundings as `controllers._common.nbr_sum` on each agent's entries."""
        return csr_sum(terms, self.ptr)

    def dense(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(values (A × A × size), weights (A × A), mask (A × A)): [i, j] is what agent i
        holds from agent j. Entries from outside the batch are left out; two connections
        from the same agent would overwrite each other (the CSR form keeps both)."""
        a = len(self.ptr) - 1
        ok = self.source >= 0
        r, s = self.row[ok], self.source[ok]
        vals = np.zeros((a, a) + self.values.shape[1:])
        w = np.zeros((a, a))
        mask = np.zeros((a, a), dtype=bool)
        vals[r, s] = self.values[ok]
        w[r, s] = self.weights[ok]
        mask[r, s] = True
        return vals, w, mask


def csr_sum(terms: np.ndarray, ptr: np.ndarray) -> np.ndarray:
    """Row sums of a CSR array, each sequential from 0.0 in entry order: one vectorized
    addition per entry position k, over the rows that have a k-th entry."""
    start, counts = ptr[:-1], np.diff(ptr)
    acc = np.zeros((len(start),) + terms.shape[1:])
    for k in range(int(counts.max(initial=0))):
        has = counts > k
        if has.all():
            acc += terms[start + k]
        else:
            acc[has] += terms[start[has] + k]
    return acc


@dataclass
class PortLayout:
    name: str
    multi: bool
    size: int
    dtype: Any
    flat: np.ndarray            # flat slot numbers of the port's connections (-1: none)
    edge: np.ndarray | None = None      # 0 … n-1, the connections' own numbers
    # multi ports only, per connection:
    row: np.ndarray | None = None
    source: np.ndarray | None = None
    weights: np.ndarray | None = None
    meta: tuple = ()
    ptr: np.ndarray | None = None


class BatchLayout:
    """The fixed index arrays of one batch: members' slots, in flat numbering, by port."""

    def __init__(self, runtimes: Sequence, plants: Sequence[str | None]):
        self.n = len(runtimes)
        first = runtimes[0]
        offsets = np.cumsum([0] + [len(rt.slots) for rt in runtimes])
        self.n_slots = int(offsets[-1])
        row_of_plant = {p: a for a, p in enumerate(plants) if p is not None}
        self.ports: list[PortLayout] = []
        self.flat_lists: list[list[int]] = []     # the same as Python ints, for gathering
        for name, port in first.in_ports.items():
            per_agent = [[offsets[a] + i for i, s in enumerate(rt.slots) if s.port == name]
                         for a, rt in enumerate(runtimes)]
            slots = [rt.slots[i - offsets[a]] for a, rt in enumerate(runtimes) for i in per_agent[a]]
            kind = slots[0].kind if slots else "real"
            dtype = {"integer": np.int64, "boolean": bool}.get(kind, float)
            if not port.multi:
                flat = np.array([idx[0] if idx else -1 for idx in per_agent], dtype=_I)
                self.ports.append(PortLayout(name, False, port.size, dtype, flat))
                self.flat_lists.append(flat.tolist())
                continue
            flat = np.array([i for idx in per_agent for i in idx], dtype=_I)
            row = np.array([a for a, idx in enumerate(per_agent) for _ in idx], dtype=_I)
            counts = np.array([len(idx) for idx in per_agent], dtype=_I)
            self.ports.append(PortLayout(
                name, True, port.size, float, flat, row=row,
                source=np.array([row_of_plant.get(s.source, -1) for s in slots], dtype=_I),
                weights=np.array([s.weight for s in slots], dtype=float),
                meta=tuple(s.meta for s in slots),
                ptr=np.concatenate([[0], np.cumsum(counts)]).astype(_I),
                edge=np.arange(len(flat), dtype=_I)))
            self.flat_lists.append(flat.tolist())


def gather(layout: BatchLayout, values: Sequence[np.ndarray | None],
           active: Sequence[bool] | None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """`port_buffers` from the flat per-slot values of the members (None: nothing
    delivered yet) and their links' activity (None: all active)."""
    values = [*values, None]                # flat number -1 (no connection): nothing
    active = None if active is None else [*active, False]
    return port_buffers(layout, [[values[i] for i in flat] for flat in layout.flat_lists],
                        None if active is None else [[active[i] for i in flat] for flat in layout.flat_lists])


def port_buffers(layout: BatchLayout, values: Sequence[list], active: Sequence[list] | None
                 ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per port, (buffer (n × size), present (n,)) from its connections' values (None:
    nothing delivered yet) and activity (None: all active), one list per port."""
    bufs = {}
    for k, (p, vals) in enumerate(zip(layout.ports, values)):
        if active is None:
            ok = list(map(operator.is_not, vals, repeat(None)))
        else:
            ok = [v is not None and a for v, a in zip(vals, active[k])]
        if all(ok):
            buf = (np.concatenate(vals) if vals else np.zeros(0)).reshape(len(vals), p.size)
            present = np.ones(len(vals), dtype=bool)
        else:
            zero = np.zeros(p.size)
            buf = np.array([v if o else zero for v, o in zip(vals, ok)],
                           dtype=float).reshape(len(vals), p.size)
            present = np.array(ok, dtype=bool)
        bufs[p.name] = (buf, present)
    return bufs


def batch_inputs(layout: BatchLayout, bufs: Mapping[str, tuple[np.ndarray, np.ndarray]]) -> dict[str, Any]:
    """What `step_batch` sees, from one (buffer, present) pair per port (module doc)."""
    inputs: dict[str, Any] = {}
    for p in layout.ports:
        buf, present = bufs[p.name]
        if not p.multi:
            vals = buf if p.dtype is float else buf.astype(p.dtype)
            inputs[p.name] = SinglePort(vals, present)
            continue
        edge = p.edge
        if present.all():
            inputs[p.name] = MultiPort(buf, p.weights, p.ptr, p.row, p.source, edge, p.meta,
                                       p.row, p.weights)
            continue
        row = p.row[present]
        ptr = np.concatenate([[0], np.cumsum(np.bincount(row, minlength=layout.n))]).astype(_I)
        inputs[p.name] = MultiPort(buf[present], p.weights[present], ptr, row,
                                   p.source[present], edge[present], p.meta, p.row, p.weights)
    return inputs


class _BlockPort:
    """Where one input port's connections are in a block of held values: `index` (n × size)
    into the block, `link` (n,) whose has-held flag says present, `unconnected` (n,) the rows
    with no link (None when every row has one)."""
    __slots__ = ("name", "index", "link", "unconnected")

    def __init__(self, port: PortLayout, links: np.ndarray, at: np.ndarray):
        none = links < 0                # flat number -1 picked the trailing -1
        self.name = port.name
        self.link = np.where(none, 0, links)
        self.unconnected = none if none.any() else None
        self.index = at[self.link][:, None] + np.arange(port.size, dtype=_I)
        self.index[none] = 0            # no link: any element (zeroed), inside the block


class _NoLink:
    """Where an agent has no connection into a single port: never delivers."""
    held = None

    @staticmethod
    def active(tick: int) -> bool:
        return False


_NO_LINK = _NoLink()


class BatchGroup:
    """One plug-in instance stepping the runtimes of several agents (same class, period,
    parameters and ports). The members' hosts hand in their deliveries; the first
    `collect` after all submitted steps the whole batch."""

    def __init__(self, runtimes: Sequence, context):
        self.runtimes = list(runtimes)
        self.names = [rt.name for rt in self.runtimes]
        self.label = context.name
        self.cls = self.runtimes[0].cls
        self.context = context
        self.layout = BatchLayout(self.runtimes, context.plants or [None] * len(self.names))
        self.out_ports = self.runtimes[0].out_ports
        self.controller = None
        self._deliveries: list = [None] * len(self.runtimes)
        self._results: list | None = None
        self._t = 0.0
        self._started = self._stopped = False
        self.links = None
        self._block = None

    def bind(self, links: Sequence, slot_links: Sequence[Sequence[int]]) -> None:
        """Read the members' slots straight from the network's links (index per member
        slot), instead of from a `Delivery` per agent built by the master."""
        flat_links = [li for member in slot_links for li in member]
        self.links = [[links[flat_links[i]] if i >= 0 else _NO_LINK for i in flat]
                      for flat in self.layout.flat_lists]       # per port, its links in order
        self._windowed = any(links[li].windows is not None for li in flat_links)
        self._block = None

    def bind_block(self, block: np.ndarray, flags: np.ndarray, at: np.ndarray,
                   slot_links: Sequence[Sequence[int]]) -> None:
        """For an array-based master (the compiled loop): link i holds block[at[i]:at[i+1]]
        (in place, overwritten as values arrive), present where flags[i] != 0. Each port is
        then gathered with one indexing of the block per tick (`_read_block`)."""
        flat_links = np.array([li for member in slot_links for li in member] + [-1], dtype=_I)
        self._block = (block, flags, [_BlockPort(p, flat_links[p.flat], at) for p in self.layout.ports])

    def describe(self) -> str:
        return f"controllers {self.label} (batch of {self.cls.__name__}, {len(self.names)} agents)"

    def start(self) -> None:
        if self._started:
            return
        self._started = True
        try:
            self.controller = self.cls(self.runtimes[0].params)
            self.controller.context = self.context
            self.controller.setup(self.context)
        except (Exception, SystemExit) as exc:  # noqa: BLE001 - the plug-in's fault
            raise RunFailure(f"{self.describe()} raised in setup: {type(exc).__name__}: {exc}",
                             component=self.names[0], traceback=traceback_text(exc)) from exc

    def stop(self) -> None:
        if self._stopped or self.controller is None:
            return
        self._stopped = True
        try:
            self.controller.teardown()
        except Exception:  # noqa: BLE001 - teardown must not mask the run's own status
            pass

    def submit(self, member: int, tick: int, t: float, delivery) -> None:
        self._deliveries[member] = delivery if self.links is None else tick
        self._t = t
        self._results = None

    def collect(self, member: int) -> dict[str, np.ndarray]:
        if self._results is None:
            self._results = self._step(self._t)
        return self._results[member]

    def _step(self, t: float) -> list[dict[str, np.ndarray]]:
        ds = self._deliveries
        if None in ds:
            missing = [n for n, d in zip(self.names, ds) if d is None]
            raise RunFailure(f"{self.describe()}: controllers {missing} are not due at t = {t:g} s "
                             "with the rest of their batch", component=missing[0], time=t)
        if self.links is None:
            bufs = gather(self.layout, [v for d in ds for v in d.values], [a for d in ds for a in d.active])
        else:       # read at the first collect: before any output of this tick is sent
            bufs = self._read_links(ds[0])
        self._deliveries = [None] * len(ds)
        rows = {name: list(arr) for name, arr in self._compute(t, bufs).items()}
        if len(rows) == 1:                  # the common case, cheaply
            (name, vecs), = rows.items()
            return [{name: v} for v in vecs]
        if not rows:
            return [{} for _ in self.names]
        return [dict(zip(rows, per_agent)) for per_agent in zip(*rows.values())]

    def step_arrays(self, t: float, tick: int) -> dict[str, np.ndarray]:
        """For an array-based master (the compiled loop): the whole batch at one tick from
        the bound links, outputs as checked (agents × size) arrays per port."""
        return self._compute(t, self._read_links(tick) if self._block is None else self._read_block())

    def _read_block(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """`port_buffers` from the bound block: a port's rows are block[index], present
        where its link has delivered (rows not present are 0, as `port_buffers` makes them)."""
        block, flags, ports = self._block
        bufs = {}
        for p in ports:
            buf = block[p.index]
            present = flags[p.link] != 0
            if p.unconnected is not None:
                present &= ~p.unconnected
            if not present.all():
                buf[~present] = 0.0
            bufs[p.name] = (buf, present)
        return bufs

    def _read_links(self, tick: int):
        return port_buffers(self.layout, [[l.held for l in port] for port in self.links],
                            [[l.active(tick) for l in port] for port in self.links]
                            if self._windowed else None)

    def _compute(self, t: float, bufs) -> dict[str, np.ndarray]:
        inputs = batch_inputs(self.layout, bufs)
        try:
            # overflow to ±inf or NaN is caught by the output check, named; no numpy warning
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                raw = self.controller.step_batch(t, inputs)
        except RunFailure:
            raise
        except (Exception, SystemExit) as exc:  # noqa: BLE001 - the plug-in's fault
            raise RunFailure(f"{self.describe()} raised at t = {t:g} s: {type(exc).__name__}: {exc}",
                             component=self.names[0], time=t, traceback=traceback_text(exc)) from exc
        return self._check(t, raw)

    def _check(self, t: float, raw: Any) -> dict[str, np.ndarray]:
        """Output port → (agents × size) float64 array, after checking shape and finiteness;
        a fault names the agent's controller and the port where it can."""
        n = len(self.names)
        if not isinstance(raw, Mapping):
            raise RunFailure(f"{self.describe()}: step_batch returned {type(raw).__name__} at "
                             f"t = {t:g} s; it must return a dict of output ports",
                             component=self.names[0], time=t)
        rows = {}
        for name, port in self.out_ports.items():
            if name not in raw:
                raise RunFailure(f"controller {self.names[0]!r} ({self.describe()}): step_batch did "
                                 f"not return output {name!r} at t = {t:g} s",
                                 component=self.names[0], variable=name, time=t)
            try:
                arr = np.array(raw[name], dtype=float)      # a copy: the plug-in may reuse its arrays
            except (TypeError, ValueError, OverflowError) as exc:
                raise RunFailure(f"{self.describe()}: output {name!r} is not an array of numbers "
                                 f"at t = {t:g} s ({exc})", component=self.names[0],
                                 variable=name, time=t) from None
            if arr.shape == (n,) and port.size == 1:
                arr = arr.reshape(n, 1)
            if arr.shape != (n, port.size):
                raise RunFailure(f"{self.describe()}: output {name!r} has shape {arr.shape} at "
                                 f"t = {t:g} s; the batch needs ({n}, {port.size}) (agents × "
                                 "port size)", component=self.names[0], variable=name, time=t)
            bad = ~np.isfinite(arr).all(axis=1)
            if bad.any():
                a = int(np.argmax(bad))
                raise RunFailure(f"controller {self.names[a]!r} output {name!r} is {arr[a].tolist()} "
                                 f"(not finite) at t = {t:g} s ({self.describe()})",
                                 component=self.names[a], variable=name, time=t)
            rows[name] = arr
        return rows


def batch_key(rt) -> tuple | None:
    """Runtimes with equal keys may share a batch; None: this one steps alone."""
    if rt.context.agent is None or rt.transforms or not rt.cls.batch_for(rt.params):
        return None
    ports = tuple((n, p.size, p.multi) for n, p in {**rt.in_ports, **rt.out_ports}.items())
    return (rt.cls, rt.context.step, repr(sorted(rt.params.items())), ports)


def bind_to_network(groups: Sequence[BatchGroup], plan, network) -> None:
    """Let each batch read its members' slots from the network's links (cosim.master
    then hands its members no `Delivery`)."""
    link_of = {(l.dst.component, l.dst.slot): l.index for l in plan.links if l.dst.kind == "controller"}
    for g in groups:
        g.bind(network.links, [[link_of[(rt.name, s)] for s in range(len(rt.slots))]
                               for rt in g.runtimes])


def batch_context(runtimes: Sequence):
    """The Context of a batch instance: the block's, with every member's agent number."""
    from dataclasses import replace
    ctxs = [rt.context for rt in runtimes]
    names = tuple(rt.name for rt in runtimes)
    label = names[0] if len(names) == 1 else f"{names[0]}…{names[-1]}"
    return replace(ctxs[0], name=label, plant=None, agent=None,
                   agents=tuple(c.agent for c in ctxs), controllers=names,
                   plants=tuple(c.plant for c in ctxs))


def batch_hosts(hosts: list, enabled: bool = True) -> tuple[list, list[BatchGroup]]:
    """Replace the in-process hosts of agents that can share a batch (`batch_key`) by the
    members of one `BatchGroup` each; other hosts (remote ones, plain controllers, plug-ins
    without the batch API) stay as they are. Returns (hosts, groups)."""
    from .host import BatchMemberHost, InProcessHost
    if not enabled:
        return hosts, []
    by_key: dict[tuple, list[int]] = {}
    for j, h in enumerate(hosts):
        key = batch_key(h.runtime) if type(h) is InProcessHost else None
        if key is not None:
            by_key.setdefault(key, []).append(j)
    out, groups = list(hosts), []
    for members in by_key.values():
        runtimes = [hosts[j].runtime for j in members]
        group = BatchGroup(runtimes, batch_context(runtimes))
        groups.append(group)
        for k, j in enumerate(members):
            out[j] = BatchMemberHost(group, k)
    return out, groups
