"""The compiled stepping loop: plants, constant-delay links and the shipped coupling laws
without Python in the loop; the rest of a networked run called from it.

A Python loop over FMI calls and plug-in steps costs microseconds per call; the stepping
itself of a small FMU, or one Kuramoto term, costs less. For runs with Jacobi stepping and
Co-Simulation plants at the base step, the master hands the whole run after tick 0 to
`_kernel.c` (compiled with the system C compiler on first use, cached by source,
compiler, flags and machine), which calls the FMUs' own function pointers over
preallocated buffers, moves constant whole-step delays through ring buffers and runs the
laws `cosim.kernel_laws` knows in C. Links with loss or a random or time-varying delay
move in C too, by schedules `cosim.kernel_links` draws per chunk (LINK_SCHED). From
inside it, Python does what stays Python: every other controller (a user's plug-in, a
batch, a shipped law with a χ C cannot reproduce, a scattering block, a controller in
its own process) at its ticks through one callback per tick (`py_step`), reading what
the C links hold — a batch (cosim.batch) writes each output port of all its agents with
one assignment; and, in a run with triggers, media or nodes, every link that is not a
constant whole-step delay through the Python network itself, twice per tick (`py_net`,
LINK_NET). It reproduces the Python master's order of operations and floating-point
operations exactly; tests/test_compiled_network.py, tests/test_compiled_links.py and
tests/test_compiled_carried_links.py check the bytes. Anything else runs in the Python
loop, and `eligible` says why.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import subprocess
from pathlib import Path

import numpy as np

from .errors import BadInput, RunFailure
from .fmi_io import status_name
from .kernel_links import KSched, ScheduledLinks, ring_hand_back, scheduled
from .link import ConstantDelay, is_zero_delay

_SRC = Path(__file__).with_name("_kernel.c")
# no FMA contraction: numpy rounds a*b and then +c, so must C
CFLAGS = ("-O2", "-ffp-contract=off", "-shared", "-fPIC")
_lib = None

P_int, P_uint, P_dbl = (ctypes.POINTER(t) for t in (ctypes.c_int, ctypes.c_uint, ctypes.c_double))


class KPlant(ctypes.Structure):
    _fields_ = [("kind", ctypes.c_int), ("component", ctypes.c_void_p),
                ("do_step", ctypes.c_void_p), ("get", ctypes.c_void_p), ("set", ctypes.c_void_p),
                ("n_out", ctypes.c_int), ("out_vr", P_uint), ("out", P_dbl),
                ("period", ctypes.c_longlong)]


class KLink(ctypes.Structure):
    _fields_ = [("src_kind", ctypes.c_int), ("src", ctypes.c_int), ("dst_kind", ctypes.c_int),
                ("dst", ctypes.c_int), ("n", ctypes.c_int), ("src_pos", P_int), ("dst_vr", P_uint),
                ("delay", ctypes.c_longlong), ("ring", P_dbl), ("full", P_int),
                ("slots", ctypes.c_longlong), ("held", P_dbl), ("has_held", ctypes.c_int),
                ("mode", ctypes.c_int), ("act", ctypes.POINTER(ctypes.c_byte)), ("act0", ctypes.c_longlong),
                ("sent", ctypes.c_longlong), ("delivered", ctypes.c_longlong),
                ("sched", ctypes.POINTER(KSched))]      # LINK_SCHED (cosim.kernel_links)


class KCtrl(ctypes.Structure):
    _fields_ = [("law", ctypes.c_int), ("period", ctypes.c_longlong), ("d", ctypes.c_int),
                ("y_link", ctypes.c_int), ("n_nbr", ctypes.c_int), ("nbr_link", P_int),
                ("nbr_w", P_dbl), ("n_out", ctypes.c_int), ("out", P_dbl), ("n_ports", ctypes.c_int),
                ("port_at", P_int), ("K", ctypes.c_double), ("sigma", ctypes.c_double),
                ("a", ctypes.c_double), ("limit", ctypes.c_double), ("B", ctypes.c_double),
                ("N", ctypes.c_int), ("chi", ctypes.c_int), ("n_gain", ctypes.c_int),
                ("gain_t", P_dbl), ("gain_v", P_dbl), ("h", ctypes.c_double), ("z", P_dbl),
                ("seen", P_int), ("order", P_int), ("n_seen", ctypes.c_int), ("lam", ctypes.c_double),
                ("mass", ctypes.c_double), ("exact", ctypes.c_int), ("gain_linear", ctypes.c_int)]


class KResult(ctypes.Structure):
    _fields_ = [("code", ctypes.c_int), ("plant", ctypes.c_int), ("index", ctypes.c_int),
                ("tick", ctypes.c_longlong), ("status", ctypes.c_int)]


class KModel(ctypes.Structure):
    _fields_ = [("P", ctypes.POINTER(KPlant)), ("np", ctypes.c_int),
                ("L", ctypes.POINTER(KLink)), ("nl", ctypes.c_int),
                ("C", ctypes.POINTER(KCtrl)), ("nc", ctypes.c_int),
                ("step", ctypes.c_longlong), ("t0", ctypes.c_double), ("tick_s", ctypes.c_double),
                ("record_every", ctypes.c_longlong), ("ncol", ctypes.c_int),
                ("col_kind", P_int), ("col_src", P_int), ("col_pos", P_int),
                ("rec", P_dbl), ("rec_cap", ctypes.c_longlong), ("py_step", ctypes.c_void_p),
                ("py_net", ctypes.c_void_p)]


PY_STEP = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_longlong)
PY_NET = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_longlong, ctypes.c_int)
LAW_PYTHON = 99
LINK_RING, LINK_SCHED, LINK_NET = 0, 1, 2


class _HeldLink:
    """What a link of the compiled loop holds, seen like a network link by a batch: the
    value (a view of the C buffer, overwritten in place), or None before the first arrival;
    its switching schedule is the network link's."""
    __slots__ = ("view", "flags", "index", "windows", "active")

    def __init__(self, view, flags, index, net_link):
        self.view, self.flags, self.index = view, flags, index
        self.windows, self.active = net_link.windows, net_link.active

    @property
    def held(self):
        return self.view if self.flags[self.index] else None


SHARED = (KPlant, KLink, KSched, KCtrl, KResult, KModel)     # in the order cosim_kernel_layout lists them
END_PLANT, END_CONTROLLER = 0, 1
MAX_VALUES = 64                                       # per message (a C stack buffer)


def _cache_dir() -> Path:
    base = os.environ.get("COSIM_KERNEL_CACHE")
    if base:
        return Path(base)
    import platformdirs
    return Path(platformdirs.user_cache_dir("cosim")) / "kernel"


@functools.lru_cache(maxsize=8)
def _compiler_version(cc: str) -> str:
    try:
        proc = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30)
        return proc.stdout.splitlines()[0] if proc.stdout else ""
    except (OSError, subprocess.SubprocessError):
        return ""


def _library_path(cc: str | None) -> Path:
    """The cached library of this source built by this compiler with these flags on this
    machine; without a compiler, any such library built before for this source and machine."""
    h = hashlib.sha256(_SRC.read_bytes())
    src = h.hexdigest()[:12]
    if cc is None:
        found = sorted(_cache_dir().glob(f"cosim_kernel_{src}_*_{platform.machine()}.so"))
        return found[0] if found else _cache_dir() / f"cosim_kernel_{src}_none_{platform.machine()}.so"
    tool = hashlib.sha256("\0".join([cc, _compiler_version(cc), *CFLAGS]).encode()).hexdigest()[:12]
    return _cache_dir() / f"cosim_kernel_{src}_{tool}_{platform.machine()}.so"


def _compiler() -> str | None:
    from .build import c_compiler
    return c_compiler()


def can_load() -> bool:
    """Whether the kernel is compiled already or a C compiler is there to compile it."""
    return _lib is not None or _compiler() is not None or _library_path(None).exists()


def layout_mismatch(lib, structs=None) -> str | None:
    """Compare the C side's sizeof/offsetof of each shared structure with ctypes'."""
    want = []
    for s in structs or SHARED:
        want.append((s.__name__, "sizeof", ctypes.sizeof(s)))
        want += [(s.__name__, name, getattr(s, name).offset) for name, _ in s._fields_]
    buf = (ctypes.c_longlong * (len(want) + 64))()
    n = lib.cosim_kernel_layout(buf, len(buf))
    if n != len(want):
        return f"the C side lists {n} sizes and offsets, ctypes {len(want)}"
    for (struct, field, mine), theirs in zip(want, buf):
        if mine != theirs:
            return f"{struct}.{field} is at {theirs} in C and at {mine} in ctypes"
    return None


def load_library():
    """Compile (once per source, compiler, flags and machine), load and check the kernel."""
    global _lib
    if _lib is not None:
        return _lib
    cc = _compiler()
    out = _library_path(cc)
    if not out.exists():
        if cc is None:
            raise BadInput("the compiled master loop needs a C compiler (cc/gcc/clang, or CC); "
                           "install one or set simulation.engine = \"python\"")
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_suffix(f".{os.getpid()}.tmp")
        proc = subprocess.run([cc, *CFLAGS, "-o", str(tmp), str(_SRC), "-lm"],
                              capture_output=True, text=True)
        if proc.returncode != 0:
            raise BadInput(f"compiling the master loop {_SRC} failed: {proc.stderr.strip()[:400]}")
        os.replace(tmp, out)
    lib = ctypes.CDLL(str(out))
    lib.cosim_kernel_layout.restype = ctypes.c_longlong
    lib.cosim_kernel_layout.argtypes = [ctypes.POINTER(ctypes.c_longlong), ctypes.c_int]
    bad = layout_mismatch(lib)
    if bad:
        raise BadInput(f"the compiled master loop {out.name} does not match cosim.kernel: {bad}")
    f = lib.cosim_kernel_run
    f.restype = ctypes.c_longlong
    f.argtypes = [ctypes.POINTER(KModel), ctypes.c_longlong, ctypes.c_longlong, ctypes.POINTER(KResult)]
    _lib = lib
    return lib


def _delay_ticks(link) -> int | None:
    """Ticks of a network link's constant delay, or None (another delay model)."""
    return link.delay.ticks if isinstance(link.delay, ConstantDelay) else None


def eligible(plan, hosts=(), network=None) -> tuple[bool, str]:
    """Whether the compiled loop can run this plan (with these controller hosts and this
    network), and the first reason why not."""
    sim = plan.scenario.simulation
    if sim.engine == "python":
        return False, "simulation.engine = python"
    why = _plant_reason(plan) or _controller_reason(plan, hosts) or _link_reason(plan, network)
    if why:
        return False, why
    if not can_load():
        return False, "no C compiler (cc/gcc/clang, or CC) to compile the master loop"
    try:            # built and checked before the run: a failure is a reason, not a crash
        load_library()
    except (BadInput, OSError) as exc:
        return False, str(exc)
    return True, ""


def _plant_reason(plan) -> str | None:
    if plan.scenario.input:
        return "input tables are applied in Python"
    if plan.scenario.simulation.algorithm != "jacobi":
        return "Gauss-Seidel runs in Python"
    if plan.loops:
        return "algebraic loops are solved in Python"
    if any(p.interface != "cs" for p in plan.plants):
        return "Model-Exchange plants are integrated in Python"
    if any(p.period != plan.step for p in plan.plants):
        return "multi-rate plants run in Python"
    for p in plan.plants:
        used = p.outputs + p.inputs
        if p.text_outputs or any(p.elements[n].type.name not in ("Real", "Float64")
                                 or p.elements[n].size != 1 for n in used):
            return (f"plant {p.name} has variables that are not Float64 scalars "
                    "(typed I/O runs in Python)")
    return None


def _controller_reason(plan, hosts) -> str | None:
    """Why these controllers keep the run in the Python loop. Shipped laws the C code
    reproduces step in C; every other controller (a user's plug-in, a batch, a shipped law
    with a χ C cannot reproduce, one in its own process over a carrier) is stepped — or
    sent its tick and awaited — in Python from inside the compiled loop."""
    if plan.controllers and len(hosts) != len(plan.controllers):
        return "controllers run in Python"
    for c, host in zip(plan.controllers, hosts):
        if c.period % plan.step:
            return f"controller {c.name} has a period that is not a multiple of the step"
    return None


def host_runtime(host):
    """The in-process runtime behind a host (a batch member's own), or None (remote)."""
    from .host import BatchMemberHost, InProcessHost
    if isinstance(host, BatchMemberHost):
        return host.group.runtimes[host.member]
    return host.runtime if type(host) is InProcessHost else None


def c_law(c, host) -> dict | None:
    """The KCtrl fields of a controller whose law runs in C, or None (stepped in Python)."""
    from .host import InProcessHost
    from .kernel_laws import NotCompiled, law_params, port_reason
    if type(host) is not InProcessHost or host.runtime.controller is None or host.runtime.transforms:
        return None          # a scattering block's wave transforms are stepped in Python
    try:
        p = law_params(c.name, host.runtime.controller)
    except NotCompiled:
        return None
    return None if port_reason(c.name, host.runtime) else p


def takes_per_agent(plan, hosts, network) -> bool:
    """Whether the compiled loop would run these per-agent in-process hosts with every law
    in C — then agents are not batched, the C laws being faster than a Python batch. Only
    the shipped laws compile, and their setup has no side effects, so they are set up here
    to be asked (`InProcessHost.start` does not set them up again)."""
    from .host import InProcessHost
    from .kernel_laws import OUT_PORTS
    if plan.scenario.simulation.engine == "python" or not hosts:
        return False
    if not all(type(h) is InProcessHost and h.runtime.cls in OUT_PORTS for h in hosts):
        return False
    for h in hosts:
        h.start()
    return eligible(plan, hosts, network)[0] and \
        all(c_law(c, h) is not None for c, h in zip(plan.controllers, hosts))


def carried_by_network(net_link, step: int) -> bool:
    """Whether the Python network carries this link from inside the compiled loop
    (LINK_NET): everything but a constant whole-step delay with no loss, trigger, medium or
    node — the C ring buffers move only those."""
    return (net_link.medium is not None or net_link.node is not None or net_link.trigger is not None
            or scheduled(net_link, step))


def _link_reason(plan, network) -> str | None:
    for l in plan.links:
        nl = None if network is None else network.links[l.index]
        if l.size > MAX_VALUES and (nl is None or not carried_by_network(nl, plan.step)):
            return f"link {l.name} carries more than {MAX_VALUES} values"
        if l.dst.kind != "controller":
            continue
        # a C law reads its own output y as held: a switched or possibly absent y is Python's
        if l.windows is not None and l.dst.names != ["nbr"]:
            return f"link {l.name} has a switching schedule into the single port {l.dst.names[0]}"
        if l.dst.names == ["y"] and l.initial_history == "none" and \
                (not is_zero_delay(l.delay) or l.loss is not None or (nl is not None and not nl.direct)):
            return f"link {l.name} leaves a controller's own output y absent"
    return None


def _needs_network(net) -> bool:
    """A run whose network has media or nodes, or a link with a send trigger: its links of
    other than constant whole-step delays are all carried by the Python network (LINK_NET),
    which keeps the order of sends and failures in one place; otherwise they are scheduled
    (LINK_SCHED, drawn per chunk: much cheaper per message)."""
    return bool(net.media or net.nodes) or any(l.medium is not None or l.node is not None
                                                or l.trigger is not None for l in net.links)


def _rings_before(order: list[int], carried: set[int]) -> list[int]:
    """For each carried link of a sending order, how many ring links come before it."""
    out, rings = [], 0
    for li in order:
        if li in carried:
            out.append(rings)
        else:
            rings += 1
    return out


def _ints(values: list, ctype=ctypes.c_int):
    """A C array of the values (at least one element, so that it has an address)."""
    return (ctype * max(len(values), 1))(*values)


def _doubles(values: list):
    return (ctypes.c_double * max(len(values), 1))(*values)


class CompiledLoop:
    """Binds the plants, links and controllers of a master to the kernel's structures
    (ctypes arrays: thousands of links bind in milliseconds)."""

    def __init__(self, master):
        self.m = master
        self.lib = load_library()
        self._bind_plants()
        self._bind_controllers()
        self._bind_links()
        self._bind_record()
        self._bind_python()
        self._bind_net()

    def _bind_plants(self) -> None:
        """Every plant's output buffer and value references in one block each (two
        allocations for any number of plants), `outs[i]` a view of plant i's outputs."""
        m, plan = self.m, self.m.plan
        self.P = (KPlant * len(m.plants))()
        self._keep = []            # ctypes arrays the structures point into
        specs = plan.plants
        at = np.cumsum([0] + [len(spec.outputs) for spec in specs])
        self.out_block = np.zeros(max(int(at[-1]), 1))
        self.vr_block = np.zeros(max(int(at[-1]), 1), dtype=np.uint32)
        self.outs = [self.out_block[at[i]:at[i + 1]] for i in range(len(specs))]
        out0, vr0 = self.out_block.ctypes.data, self.vr_block.ctypes.data
        for i, (plant, spec) in enumerate(zip(m.plants, specs)):
            h = plant.raw_handles()
            self.vr_block[at[i]:at[i + 1]] = [spec.elements[n].var.valueReference for n in spec.outputs]
            self.P[i] = KPlant(h["kind"], h["component"], h["do_step"], h["get"], h["set"],
                               len(spec.outputs), ctypes.cast(vr0 + 4 * int(at[i]), P_uint),
                               ctypes.cast(out0 + 8 * int(at[i]), P_dbl), spec.period)

    def _bind_controllers(self) -> None:
        from .kernel_laws import LAW_SPRING_CHI, edge_state
        m, plan = self.m, self.m.plan
        self.C = (KCtrl * max(len(plan.controllers), 1))()
        self.ctrl_out = []            # per controller: {port: (offset, size)}, numpy view of out
        self.in_python = []           # controllers stepped in Python at their ticks (py_step)
        laws = [c_law(c, h) for c, h in zip(plan.controllers, m.hosts)]
        # output ports in the order the C law writes them, or as the host returned them at
        # tick 0 (a plug-in stepped in Python, in this process or in its own)
        names = [host_runtime(h).out_names if p is not None else list(m.ctrl_values[j])
                 for j, (h, p) in enumerate(zip(m.hosts, laws))]
        sizes = [sum(m.ctrl_values[j][name].size for name in names[j]) for j in range(len(laws))]
        # the Python controllers' outputs in one block, so that a batch writes each port of
        # all its agents with one numpy assignment
        self.py_block = np.zeros(max(sum(n for n, p in zip(sizes, laws) if p is None), 1))
        self.py_at = {}               # controller → where its outputs start in the block
        self._spring = []             # (controller, its arrays) of a spring-damper χ in C
        free = 0
        for j, c in enumerate(plan.controllers):
            rt = host_runtime(m.hosts[j])
            p = laws[j]
            ports, at = {}, 0
            for name in names[j]:
                ports[name] = (at, m.ctrl_values[j][name].size)
                at += ports[name][1]
            # what the tick-0 step returned
            first = [v for name in ports for v in m.ctrl_values[j][name].tolist()]
            if p is None:
                o = self.py_at[j] = free
                free += at
                self.in_python.append(j)
                view = self.py_block[o:o + at]
                view[:] = first
                self.ctrl_out.append((ports, view))
                arrays = dict(port_at=_ints([o for o, _ in ports.values()]))
                self._keep.append(arrays)
                self.C[j] = KCtrl(law=LAW_PYTHON, period=c.period, n_out=at, n_ports=len(ports),
                                  out=ctypes.cast(self.py_block.ctypes.data + 8 * o, P_dbl), **arrays)
                continue
            out = _doubles(first)
            self.ctrl_out.append((ports, np.frombuffer(out, dtype=np.float64)[:at]))
            nbr = [k for k, s in enumerate(c.slots) if s.port == "nbr"]
            y_slot = next(k for k, s in enumerate(c.slots) if s.port == "y")
            gain = p.pop("gain", None) or ([], [])
            z, seen, order = edge_state(rt) if p["law"] == LAW_SPRING_CHI else ([], [], [])
            arrays = dict(nbr_link=_ints([m.slot_links[j][k] for k in nbr]),
                          nbr_w=_doubles([c.slots[k].weight for k in nbr]), out=out,
                          port_at=_ints([o for o, _ in ports.values()]),
                          gain_t=_doubles(np.asarray(gain[0], dtype=float).tolist()),
                          gain_v=_doubles(np.asarray(gain[1], dtype=float).tolist()),
                          z=_doubles(np.asarray(z, dtype=float).tolist()),
                          seen=_ints(np.asarray(seen, dtype=int).tolist()),
                          order=_ints(list(order) + [0] * (len(nbr) - len(order))))
            self._keep.append(arrays)
            if p["law"] == LAW_SPRING_CHI:
                self._spring.append((j, arrays))
            self.C[j] = KCtrl(period=c.period, d=rt.in_ports["y"].size, y_link=m.slot_links[j][y_slot],
                              n_nbr=len(nbr), n_out=at, n_ports=len(ports), n_gain=len(gain[0]),
                              n_seen=len(order), **arrays, **p)

    def _bind_links(self) -> None:
        m, plan = self.m, self.m.plan
        self.links = plan.links
        self.L = (KLink * max(len(self.links), 1))()
        self._alloc_held()
        self._keep_ring = [None] * len(self.links)
        self.net_links = []          # LINK_NET: carried by the Python network (py_net)
        self.sched = ScheduledLinks(m, self.L)
        carry = _needs_network(m.net)
        for l in self.links:
            net = m.net.links[l.index]
            if carry:
                mode = LINK_NET if carried_by_network(net, plan.step) else LINK_RING
            else:
                mode = LINK_SCHED if scheduled(net, plan.step) else LINK_RING
            dticks = _delay_ticks(net) if mode == LINK_RING else 0
            slots = dticks // plan.step
            if l.src.kind == "plant":
                src, src_kind = m.pidx[l.src.component], END_PLANT
                pos = [plan.plants[src].outputs.index(v) for v in l.src.names]
            else:
                src, src_kind = m.cidx[l.src.component], END_CONTROLLER
                o, n = self.ctrl_out[src][0][l.src.names[0]]
                pos = list(range(o, o + n))
            if l.dst.kind == "plant":
                dst, dst_kind = m.pidx[l.dst.component], END_PLANT
                dspec = plan.plants[dst]
                vrs = [dspec.elements[dspec.inputs[k]].var.valueReference for k in m.plant_in[l.index][1]]
            else:
                dst, dst_kind, vrs = m.cidx[l.dst.component], END_CONTROLLER, []
            ring = (ctypes.c_double * (max(slots, 1) * l.size))()
            full = (ctypes.c_int * max(slots, 1))()
            if mode == LINK_RING:
                # the tick-0 messages went into the Python network; move them into the ring
                for _, sent, value in m.net.in_flight(l.index):
                    i = (sent // plan.step) % slots
                    ring[i * l.size:(i + 1) * l.size] = value.tolist()
                    full[i] = 1
                m.net.account_stretch(l.index, 0, 0, 0)      # and out of the network's queue
            elif mode == LINK_NET:
                self.net_links.append(l.index)
            held = self._held_of(l.index, net.held)
            self._keep_ring[l.index] = (ring, full)
            arrays = (_ints(pos), _ints(vrs, ctypes.c_uint), ring, full)
            self._keep.append(arrays)
            self.L[l.index] = KLink(src_kind=src_kind, src=src, dst_kind=dst_kind, dst=dst, n=l.size,
                                    src_pos=arrays[0], dst_vr=arrays[1], delay=dticks, ring=ring,
                                    full=full, slots=slots, held=held, has_held=int(net.held is not None),
                                    mode=mode)
            if mode == LINK_SCHED:    # its tick-0 messages move from the network to its store
                every = plan.step if src_kind == END_PLANT else plan.controllers[src].period
                self.sched.bind(l.index, src_kind == END_PLANT, every)
            if net.windows is not None and dst_kind == END_CONTROLLER:
                self.sched.bind_switching(l.index)
        # what each link holds, seen from Python: a view of its place in the block and its
        # has_held flag (a strided view into the KLink array)
        self.held_views = [self.held_block[self.held_at[li]:self.held_at[li + 1]]
                           for li in range(len(self.links))]
        stride = ctypes.sizeof(KLink) // 4
        self.has_held = np.frombuffer(self.L, dtype=np.int32)[KLink.has_held.offset // 4::stride]

    def _bind_net(self) -> None:
        """LINK_NET links: the master's own sends, in its order (plants by index, then
        controllers due at the tick, each by its list of links), go to the network from
        py_net, and what the network delivers is written into the C held buffers."""
        m = self.m
        self._py_net = PY_NET(self._net_step)
        self.uses_net = bool(self.net_links or m.net.media or m.net.nodes)
        carried = set(self.net_links)
        plant_order = [(i, li, pos) for i in range(len(m.plants)) for li, pos in m.plant_out[i]]
        ctrl_order = [(c.period, j, li, *self.ctrl_out[j][0][port])
                      for j, c in enumerate(m.plan.controllers) for li, port in m.ctrl_out[j]]
        self._net_sends = ([e for e in plant_order if e[1] in carried],
                           [e for e in ctrl_order if e[2] in carried])
        # the ring links in the master's order of sending, with where each net send stands
        # in it: a failing send leaves the ring links before it sent (see _count_sent_before)
        self._ring_order = ([(None, li) for _, li, _ in plant_order if li not in carried],
                            [(period, li) for period, _, li, _, _ in ctrl_order if li not in carried])
        self._ring_before = (_rings_before([li for _, li, _ in plant_order], carried),
                             _rings_before([li for _, _, li, _, _ in ctrl_order], carried))
        self._net_changed: list[int] = []

    def _net_step(self, tick: int, phase: int) -> int:
        """py_net: phase 0 after sampling the plants, phase 1 after the controllers."""
        m = self.m
        if m.stop_requested and phase == 0:      # SIGTERM: end the stretch at this tick
            return 2
        net = m.net
        at = 0
        try:
            if phase == 0:
                outs = self.outs
                for i, li, pos in self._net_sends[0]:
                    net.send(li, tick, outs[i][pos])
                    at += 1
            else:
                ctrl = self.ctrl_out
                for period, j, li, o, n in self._net_sends[1]:
                    if tick % period == 0:
                        net.send(li, tick, ctrl[j][1][o:o + n].copy())
                    at += 1
            at = None                       # every message sent: the delivery failed
            changed = net.deliver(tick)
            links, views, flags = net.links, self.held_views, self.has_held
            for li in changed:
                views[li][:] = links[li].held
                flags[li] = 1
            if phase == 0:
                self._net_changed = changed
            else:
                for li in self._net_changed + changed:
                    m._apply(li)
            return 0
        except BaseException as exc:  # noqa: BLE001 - raised again in Python by _fail
            self._count_sent_before(tick, phase, at)
            self._py_error = exc
            return 1

    def _count_sent_before(self, tick: int, phase: int, at: int | None) -> None:
        """The ring links the master would have sent at this tick before the failing send
        (at: its index among the phase's net sends; None: all of them)."""
        order = self._ring_order[phase]
        upto = len(order) if at is None else self._ring_before[phase][at]
        for period, li in order[:upto]:
            if period is None or tick % period == 0:
                k = self.L[li]
                k.sent += 1
                if k.slots == 0:          # no delay: delivered as it is sent
                    k.delivered += 1

    def _alloc_held(self) -> None:
        """Every link's held value in one block, link by link (`held_at[i]`: where link i's
        starts), so that a batch gathers a port from it with one indexing per tick."""
        sizes = np.zeros(len(self.links) + 1, dtype=np.int64)
        for l in self.links:
            sizes[l.index + 1] = l.size
        self.held_at = np.cumsum(sizes)
        self.held_block = np.zeros(max(int(self.held_at[-1]), 1))

    def _held_of(self, index: int, initial) -> P_dbl:
        """KLink.held of link `index`: its place in the block, holding `initial` (what the
        network holds after tick 0; None: nothing yet, zeros)."""
        o = int(self.held_at[index])
        if initial is not None:
            self.held_block[o:o + len(initial)] = initial
        return ctypes.cast(self.held_block.ctypes.data + 8 * o, P_dbl)

    def _bind_python(self) -> None:
        """The controllers stepped in Python read what the C links hold: a numpy view of each
        link's held value and its has_held flag (a strided view into the KLink array)."""
        self._py_error: BaseException | None = None
        self._py_step = PY_STEP(self._python_step)
        if not self.in_python:
            return
        m = self.m
        self._held = [_HeldLink(self.held_views[li], self.has_held, li, m.net.links[li])
                      for li in range(len(self.links))]
        from .host import BatchMemberHost
        single = [j for j in self.in_python if not isinstance(m.hosts[j], BatchMemberHost)]
        self._due = [(j, m.plan.controllers[j].period) for j in single]
        self._slots = {j: [self._held[li] for li in m.slot_links[j]] for j in single}
        # a switching slot's activity is asked per tick; the others are always active
        self._active = {j: [True] * len(m.slot_links[j]) for j in single}
        self._switching = {j for j in single if any(m.net.links[li].windows is not None
                                                    for li in m.slot_links[j])}
        groups = {id(m.hosts[j].group): m.hosts[j].group for j in self.in_python if j not in single}
        self._groups = []
        for g in groups.values():       # a batch gathers its members' slots from the block
            members = [m.cidx[name] for name in g.names]
            slots = [m.slot_links[j] for j in members]
            if any(self._held[li].windows is not None for member in slots for li in member):
                g.bind(self._held, slots)          # switching links: activity asked per tick
            else:
                g.bind_block(self.held_block, self.has_held, self.held_at, slots)
            # per port, where each member's values go in the block (agent-major, as step_arrays)
            where = {name: np.concatenate([self.py_at[j] + self.ctrl_out[j][0][name][0] + np.arange(n)
                                           for j in members])
                     for name, (_, n) in self.ctrl_out[members[0]][0].items()}
            self._groups.append((g, m.plan.controllers[members[0]].period, where))

    def _python_step(self, tick: int) -> int:
        """py_step: submit to every Python controller due at the tick, then collect (the
        master's order), their outputs into the C buffers. An error is kept for _fail."""
        from .runtime import Delivery
        m = self.m
        if m.stop_requested:       # SIGTERM: end the stretch here, not at the end of the chunk
            return 2
        try:
            t = m.at(tick)
            block = self.py_block
            for g, period, where in self._groups:
                if tick % period == 0:
                    for name, arr in g.step_arrays(t, tick).items():
                        block[where[name]] = arr.ravel()
            due = [j for j, period in self._due if tick % period == 0]
            for j in due:
                host = m.hosts[j]
                if host.reads_links:
                    host.submit(tick, t, None)
                else:
                    slots = self._slots[j]
                    active = [s.active(tick) for s in slots] if j in self._switching else self._active[j]
                    host.submit(tick, t, Delivery([s.held for s in slots], active))
            for j in due:
                out = m.hosts[j].collect()
                ports, buf = self.ctrl_out[j]
                for name, (o, n) in ports.items():
                    buf[o:o + n] = out[name]
            return 0
        except BaseException as exc:  # noqa: BLE001 - raised again in Python by _fail
            self._py_error = exc
            return 1

    def _bind_record(self) -> None:
        m = self.m
        cols = {col: (END_PLANT, p, q) for col, p, q in m.rec_plant}
        for col, j, port, elem in m.rec_ctrl:
            cols[col] = (END_CONTROLLER, j, self.ctrl_out[j][0][port][0] + elem)
        self.ncol = len(cols)
        order = [cols[c] for c in range(1, self.ncol + 1)]
        self.col_kind, self.col_src, self.col_pos = (_ints([o[i] for o in order]) for i in range(3))

    def run(self, tick0: int, nsteps: int, rows_cap: int, progress=None) -> tuple[int, int]:
        """Run nsteps steps from tick0 in chunks; rows go to the recorder. Returns
        (last tick reached, plant steps)."""
        m = self.m
        plan = m.plan
        buf = np.zeros((rows_cap, self.ncol + 1))
        model = KModel(self.P, len(m.plants), self.L, len(self.links), self.C, len(plan.controllers),
                       plan.step, plan.start_time, plan.clock.tick, m.record_every, self.ncol,
                       self.col_kind, self.col_src, self.col_pos, buf.ctypes.data_as(P_dbl), rows_cap,
                       ctypes.cast(self._py_step, ctypes.c_void_p) if self.in_python else None,
                       ctypes.cast(self._py_net, ctypes.c_void_p) if self.uses_net else None)
        res = KResult()
        tick = tick0
        self._handed = False
        self.ticks_done = tick0        # the last tick whose exchange completed (as the Python loop counts)
        plant_steps = 0
        # bounded chunks: Ctrl-C, SIGTERM and the progress bar are served between them
        chunk = max(1, min((rows_cap * m.record_every) // plan.step, 100_000, self.sched.chunk_steps()))
        done = 0
        handover = False        # a scheduled link's delay fails: the Python loop runs that tick
        try:
            while done < nsteps:
                if m.stop_requested:
                    break
                n = min(chunk, nsteps - done)
                if self.sched:
                    fail = self.sched.plan(tick, n)
                    if fail is not None and fail <= tick + n * plan.step:
                        n, handover = (fail - tick) // plan.step - 1, True
                res.code, res.tick = 0, tick
                rows = self.lib.cosim_kernel_run(ctypes.byref(model), tick, n, ctypes.byref(res)) if n else 0
                # a failed doStep (or a terminate) leaves the tick it started from complete;
                # any other failure or a stop, the tick before the one it happened at
                self.ticks_done = res.tick if res.code in (0, 1, 3) else res.tick - plan.step
                self.sched.end_chunk()
                if rows:
                    m.rec.append_block(buf[:rows])
                if res.code == 2:
                    self._sample_in_python(res.tick)
                if res.code:
                    self._fail(res)
                for p in plan.plants:     # steps at ticks in [tick, res.tick) that are multiples of period
                    plant_steps += -(-res.tick // p.period) - -(-tick // p.period)
                tick = res.tick
                done += n
                if progress is not None:
                    progress(tick)
                if handover:
                    break
        finally:
            if not self._handed:          # a run that ends complete leaves no one to read the rings
                self._hand_back(res.tick if res.code else tick,
                                rings=bool(res.code) or handover or done < nsteps)
        if handover and not res.code and not m.stop_requested:
            return self._python_from(tick, plant_steps)
        return tick, plant_steps

    def _python_from(self, tick: int, plant_steps: int) -> tuple[int, int]:
        """Go on in the master's Python loop from tick (the network and the plants are
        handed back): the spring states of C laws into their plug-ins, batches read the
        network's links again."""
        from .kernel_laws import edge_key
        m = self.m
        for j, arrays in self._spring:
            rt = host_runtime(m.hosts[j])
            nbr = [s for s in rt.slots if s.port == "nbr"]
            keys = [edge_key(s.source, s.meta) for s in nbr]
            z, c = arrays["z"], self.C[j]
            rt.controller.z = {keys[k]: np.array([z[k]]) for k in list(arrays["order"])[:c.n_seen]}
        for g, _, _ in getattr(self, "_groups", ()):
            g.bind(m.net.links, [m.slot_links[m.cidx[name]] for name in g.names])
        m.tick = m.result.ticks_done = tick
        before = m.result.plant_steps
        try:
            m.advance(m.plan.stop)
        finally:
            self.ticks_done = m.result.ticks_done
        return m.tick, plant_steps + m.result.plant_steps - before

    def _sample_in_python(self, tick: int) -> None:
        """A plant's output is not finite at tick: the Python loop has sent the messages of
        the plants before it by then. Hand everything back and let the master sample the
        tick itself — it sends those and fails with its own error at the plant."""
        self._hand_back(tick)
        for i in range(len(self.m.plants)):
            self.m._sample(i, tick)

    def _hand_back(self, tick: int, rings: bool = True) -> None:
        """Outputs, controller values, link statistics and held values back to the master
        and network, and (rings) the ring and scheduled links' messages in flight, as the
        Python loop leaves its queues — for the Python loop to go on from here, or to be
        inspected after a failure; at the end of a complete run they would only be dropped."""
        self._handed = True
        m = self.m
        for i, o in enumerate(self.outs):
            m.outputs[i] = o.copy()
        self._plant_times(tick)
        for j, (ports, out) in enumerate(self.ctrl_out):
            m.ctrl_values[j] = {name: out[o:o + n].copy() for name, (o, n) in ports.items()}
        self.sched.hand_back(in_flight=rings)
        for l in self.links:
            k = self.L[l.index]
            if k.mode == LINK_NET:        # a LINK_NET link's state is the network's own
                continue
            net = m.net.links[l.index]
            net.held = self.held_views[l.index].copy() if k.has_held else None
            if k.mode == LINK_RING:
                m.net.account_stretch(l.index, k.sent, k.delivered, k.delay)
                k.sent = k.delivered = 0
                if not rings:
                    continue
                ring, full = self._keep_ring[l.index]
                ring_hand_back(m.net, l.index, k, np.frombuffer(ring, dtype=np.float64),
                               np.frombuffer(full, dtype=np.int32), tick, m.plan.step)

    def _plant_times(self, tick: int) -> None:
        """The plants' own clocks as their do_step leaves them: t_k + h of the last step."""
        m = self.m
        for plant, spec in zip(m.plants, m.plan.plants):
            if tick >= spec.period:
                plant.time = m.at(tick - spec.period) + m.plan.clock.time(spec.period)

    def _fail(self, res: KResult):
        """The error the Python loop raises for the same failure, from the kernel's code."""
        m = self.m
        t = m.at(res.tick)
        if res.code == 7:          # a controller stepped in Python failed: its own error
            err, self._py_error = self._py_error, None
            if err is None:        # a stop was requested (the run ends interrupted)
                return
            raise err
        if res.code == 4:          # the runtime's own check names the controller and output
            ports, out = self.ctrl_out[res.plant]
            m.hosts[res.plant].runtime._check(t, {name: out[o:o + n].copy()
                                                  for name, (o, n) in ports.items()})
        plant = m.plants[res.plant]
        fmi = self.P[res.plant].kind
        if res.code == 2:
            var = plant.outputs[res.index]
            raise plant.fail(f"output {var!r} is {float(self.outs[res.plant][res.index])}", t, var)
        if res.code == 3:
            raise plant.fail("the FMU asked to terminate the simulation", t)
        if res.code == 1:
            raise plant.fail(f"fmi{fmi}DoStep returned {status_name(res.status)}", t)
        # a get/set after the step, at the end of the plant's step
        self._plant_times(res.tick)
        call = f"fmi{fmi}{'Get' if res.code == 5 else 'Set'}{'Real' if fmi == 2 else 'Float64'}"
        raise plant.fail(f"{call} returned {status_name(res.status)}", plant.time)


__all__ = ["CompiledLoop", "eligible", "load_library", "layout_mismatch", "RunFailure"]
