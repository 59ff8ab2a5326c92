"""Lockstep exchange: per-step cost with N controller processes, against the raw round trip.

Side by side in one run, for each carrier (Zenoh; CAN through python-can-remote):

  raw ping-pong     two processes, the bare library: one message there, one back
                    (Zenoh: a put and a reply on the product's loopback peer config;
                    CAN: one classic frame each way through the stock python-can-remote
                    server serving one virtual bus) — the "one raw round trip"
  raw fan-out N     the bare library with N echo processes: N messages out, N back
                    (what the machine itself costs per extra process)
  raw, same frames  CAN: the bare python-can-remote clients exchanging as many frames of
                    the same lengths per step as the lockstep does (per process, down and
                    up, commit frames included), through the same server (stock or relay),
                    with as many echo processes — the library's own floor for the traffic
  lockstep N        cosim's RemoteHost with N `cosim controller` processes hosting the
                    Echo plug-in: per step, submit to all, collect all (cosim's protocol:
                    session, sequence numbers, checks, runtime, DBC frames for CAN)

Zenoh runs peer to peer (`zenoh`) or with everyone a client of one router on loopback
(`zenoh-router`, a router process the benchmark starts), with and without authentication
(`-auth`: HMAC-SHA256 on every message); the raw round trip is measured on the same
topology twice — with Zenoh's default drop-on-congestion and with the reliable, blocking
publishers the lockstep uses — so the cost of reliability and of the MAC per step can be
read off one run.

Target (issue 5): lockstep(N) ≤ 1.5 × raw ping-pong + N × 20 µs. Each figure is the median
over `--rounds` rounds (raw and lockstep alternate, so both see the same machine load);
every round times `--steps` steps after a warm-up.

    python benchmarks/bench_lockstep.py [--carriers zenoh,zenoh-auth,zenoh-router,zenoh-router-auth,
                                                    can,can-fd,can-relay,can-relay-fd]
                                        [--n 1,4,16] [--steps 1000] [--rounds 3] [--write-docs]
                                        [--groups each,1,2] [--json F] [--cosim DIR]

`--cosim DIR` measures the cosim package of another checkout (an export of main, say) with
this script, so before and after are the same measurement.

CAN variants: classic 8-byte or FD frames, through python-can-remote's RemoteServer
(default) or the lean relay (`network.can.server_impl = "relay"`, same clients and wire
protocol). The raw round trip is always the stock server's.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Sequence

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

C_TARGET = 20e-6
LOST = {}         # (publishers, through a router) -> raw round trips that never came back
CPU = {}          # name -> list of (master cpu s/step, children cpu s/step)


def _proc_cpu(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/stat") as f:
            parts = f.read().rsplit(")", 1)[1].split()
        return (int(parts[11]) + int(parts[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


def _self_cpu() -> float:
    import resource
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rounds(once, steps: int, rounds: int, warm: int = 200, cpu: list | None = None,
            pids: Sequence[int] = ()):
    """Warm up with `warm` calls of `once`, then yield the time per call of each round; with
    `cpu`, append the CPU time per call of this process and the processes `pids` together."""
    for _ in range(warm):
        once()
    for _ in range(rounds):
        c0 = _self_cpu() + sum(_proc_cpu(p) for p in pids)
        t0 = time.perf_counter()
        for _ in range(steps):
            once()
        dt = (time.perf_counter() - t0) / steps
        if cpu is not None:
            cpu.append((_self_cpu() + sum(_proc_cpu(p) for p in pids) - c0) / steps)
        yield dt


def _child(args: list[str]) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, __file__, *args], env=env)


# ---------------------------------------------------------------------------------------
# raw Zenoh
# ---------------------------------------------------------------------------------------

def _zenoh_cfg(listen=(), connect=(), mode="peer"):
    import zenoh
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return c


def _raw_pub(s, key: str, reliable: bool):
    """A bare publisher: Zenoh's defaults, or reliable + blocking (what the lockstep uses)."""
    import zenoh
    if not reliable:
        return s.declare_publisher(key, express=True)
    return s.declare_publisher(key, express=True, reliability=zenoh.Reliability.RELIABLE,
                               congestion_control=zenoh.CongestionControl.BLOCK)


def zenoh_router(port: int) -> None:
    """A Zenoh router on tcp/127.0.0.1:port until stdin closes."""
    import zenoh
    s = zenoh.open(_zenoh_cfg(listen=[f"tcp/127.0.0.1:{port}"], mode="router"))
    try:
        print("ready", flush=True)
        sys.stdin.read()
    finally:
        s.close()


def zenoh_echo(port: int, i: int, mode: str = "peer", reliable: str = "0") -> None:
    import zenoh
    s = zenoh.open(_zenoh_cfg(connect=[f"tcp/127.0.0.1:{port}"], mode=mode))
    try:
        pub = _raw_pub(s, f"bench/pong/{i}", reliable == "1")
        done = threading.Event()

        def cb(sample):
            b = sample.payload.to_bytes()
            if b == b"quit":
                done.set()
            else:
                pub.put(b)
        s.declare_subscriber(f"bench/ping/{i}", zenoh.handlers.Callback(cb, indirect=False))
        done.wait(600)
    finally:
        s.close()


def raw_zenoh(n: int, steps: int, rounds: int, router: int | None = None, reliable: bool = False,
              cpu: list | None = None):
    """A generator: each next() times one round of `steps` fan-outs to n echo processes
    (peer to peer, or everyone a client of the router on port `router`)."""
    import zenoh
    if router is None:
        port = _free_port()
        s = zenoh.open(_zenoh_cfg(listen=[f"tcp/127.0.0.1:{port}"]))
        mode = "peer"
    else:
        port, mode = router, "client"
        s = zenoh.open(_zenoh_cfg(connect=[f"tcp/127.0.0.1:{port}"], mode=mode))
    procs = [_child(["zenoh-echo", str(port), str(i), mode, "1" if reliable else "0"])
             for i in range(n)]
    try:
        pubs = [_raw_pub(s, f"bench/ping/{i}", reliable) for i in range(n)]
        lock = threading.Lock()
        state = {"left": 0}
        ev = threading.Event()

        def cb(sample):
            with lock:
                state["left"] -= 1
                if state["left"] == 0:
                    ev.set()
        s.declare_subscriber("bench/pong/*", zenoh.handlers.Callback(cb, indirect=False))
        payload = bytes(48)

        def once():
            state["left"] = n
            ev.clear()
            for p in pubs:
                p.put(payload)
            if not ev.wait(2):                # lost on the way (drop on congestion): count it
                LOST[("reliable" if reliable else "default", router is not None)] = \
                    LOST.get(("reliable" if reliable else "default", router is not None), 0) + 1
        end = time.monotonic() + 30
        while True:                                   # until every echo answers
            try:
                state["left"] = n
                ev.clear()
                for p in pubs:
                    p.put(payload)
                if ev.wait(0.5):
                    break
            except RuntimeError:
                pass
            if time.monotonic() > end:
                raise RuntimeError("echo processes did not come up")
        yield from _rounds(once, steps, rounds, cpu=cpu, pids=[p.pid for p in procs])
        for p in pubs:
            p.put(b"quit")
    finally:
        for p in procs:
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        s.close()


# ---------------------------------------------------------------------------------------
# raw CAN (python-can-remote)
# ---------------------------------------------------------------------------------------

def can_echo(url: str, n_down: str = "1", up: str = "8", fd: str = "0") -> None:
    """Answer every `n_down` frames of ID 0x100 with frames of the lengths `up` (ID 0x200)."""
    import can
    from can_remote import RemoteBus
    bus = RemoteBus(url)
    try:
        replies = [can.Message(arbitration_id=0x200, data=bytes(int(L)), is_extended_id=False,
                               is_fd=fd == "1", bitrate_switch=fd == "1") for L in up.split(",")]
        want, got = int(n_down), 0
        while True:
            m = bus.recv(600)             # rounds of other variants may take minutes
            if m is None or m.arbitration_id == 0x7FF:
                break
            if m.arbitration_id == 0x100:
                got += 1
                if got == want:
                    got = 0
                    for r in replies:
                        bus.send(r)
    finally:
        bus.shutdown()


def raw_can(n: int, steps: int, rounds: int, cpu: list | None = None,
            frames: tuple[Sequence[int], Sequence[int]] = ((8,), (8,)), fd: bool = False,
            relay: bool = False):
    """n = 1: two clients of the server on one bus; n > 1: one bus per echo (paths). Per
    round trip the frames of lengths frames[0] to each echo, frames[1] back from each
    (default one classic frame each way through the stock server: the raw round trip)."""
    import can
    import select
    from can_remote import RemoteBus
    from cosim.carriers.can_server import CanRemoteServer
    single = "bench" if n == 1 else None
    srv = CanRemoteServer(single_channel=single, relay=relay).start()
    down, up = list(frames[0]), list(frames[1])
    urls = [f"{srv.url}/bench.{i}" for i in range(n)]
    procs = [_child(["can-echo", u, str(len(down)), ",".join(map(str, up)), "1" if fd else "0"])
             for u in urls]
    buses = [RemoteBus(u) for u in urls]
    try:
        socks = {b.socket: b for b in buses}
        msgs = [can.Message(arbitration_id=0x100, data=bytes(L), is_extended_id=False, is_fd=fd,
                            bitrate_switch=fd) for L in down]

        def exchange(timeout: float) -> bool:
            for b in buses:
                for m in msgs:
                    b.send(m)
            left = {sk: len(up) for sk in socks}
            while left:
                r, _, _ = select.select(list(left), [], [], timeout)
                if not r:
                    return False
                for sk in r:
                    if socks[sk].recv(0) is not None:
                        left[sk] -= 1
                        if not left[sk]:
                            del left[sk]
            return True

        def once():
            if not exchange(5):           # a frame lost on the way (a loaded server): count it
                LOST[("can", n)] = LOST.get(("can", n), 0) + 1
        time.sleep(1.0)
        end = time.monotonic() + 30
        while time.monotonic() < end and not exchange(0.5):     # until every echo is connected
            pass
        time.sleep(0.3)
        for b in buses:                     # drain stray answers
            while b.recv(0.05) is not None:
                pass
        yield from _rounds(once, steps, rounds, warm=100, cpu=cpu,
                           pids=[p.pid for p in procs] + [srv.proc.pid])
        for b in buses:
            b.send(can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False))
    finally:
        for p in procs:
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for b in buses:
            b.shutdown()
        srv.stop()


def lockstep_frames(n: int, processes: int | None, options: dict) -> tuple[list[int], list[int]]:
    """The lengths of the data frames one process of the lockstep exchanges per tick, down and
    up (commit frames included), from the DBC the carrier generates for the largest group."""
    from cosim import dbc as D
    size = 1 if processes is None else max(len(r) for r in split(n, processes))
    cs = D.ControllerSignals("g", 1, [1] * size, [(f"c{i}.u", 1) for i in range(size)])
    db = D.generate([cs], fd=bool(options.get("fd")))
    lengths = {True: [], False: []}
    for m in db.messages:
        if "__flags" not in m.name:
            lengths[m.name.startswith(cs.down_commit)].append(m.length)
    return lengths[True], lengths[False]


# ---------------------------------------------------------------------------------------
# cosim lockstep
# ---------------------------------------------------------------------------------------

def split(n: int, processes: int) -> list[range]:
    """n controllers in `processes` contiguous groups (as `processes = K` splits agents)."""
    size, extra = divmod(n, processes)
    out, a = [], 0
    for g in range(processes):
        b = a + size + (g < extra)
        out.append(range(a, b))
        a = b
    return out


def _stepper(hosts):
    """One lockstep step of `hosts` as the master does it: submit to all, then collect all."""
    from cosim.runtime import Delivery
    value = [np.array([1.0])]
    active = [True]
    k = 0

    def step():
        nonlocal k
        d = Delivery(value, active)
        t = k * 0.001
        for h in hosts:
            h.submit(k, t, d)
        for h in hosts:
            h.collect()
        k += 1
    return step


def in_process(n: int, steps: int, rounds: int):
    """The same N Passthrough controllers in-process: what their steps cost without a carrier."""
    from cosim.controller import Context, load_controller_class
    from cosim.host import InProcessHost
    from cosim.runtime import ControllerRuntime, Slot
    cls = load_controller_class("plugins_for_tests:Passthrough", "bench", search=[str(ROOT / "tests")])
    hosts = [InProcessHost(ControllerRuntime(f"c{i}", cls, {}, [Slot("x", 1, "p1")],
                                             Context(f"c{i}", 0.001, 0.0, 1))) for i in range(n)]
    for h in hosts:
        h.start()
    yield from _rounds(_stepper(hosts), steps, rounds)


def lockstep(carrier: str, n: int, steps: int, rounds: int, options: dict,
             processes: int | None = None):
    """N Passthrough controllers in processes of their own, or in `processes` process groups."""
    from cosim.controller import Context
    from cosim.remote_host import RemoteControllers
    from cosim.runtime import Slot
    slots = [Slot("x", 1, "p1")]
    with RemoteControllers(carrier, f"bench-{carrier}-{n}", options=options, timeout=10,
                           plugin_path=[ROOT / "tests"]) as rc:
        member = lambda i: dict(name=f"c{i}", plugin="plugins_for_tests:Passthrough",  # noqa: E731
                                params={}, slots=slots, context=Context(f"c{i}", 0.001, 0.0, 1))
        if processes is None:
            hosts = [rc.add(**member(i)) for i in range(n)]
        else:
            hosts = [h for g, idx in enumerate(split(n, processes))
                     for h in rc.add_group(f"g{g + 1}", [member(i) for i in idx])]
        for h in hosts:
            h.start()
        step = _stepper(hosts)
        for _ in range(200):
            step()
        pids = sorted({h.process.pid for h in rc.hosts})
        server = getattr(getattr(rc.carrier, "_server", None), "proc", None)   # CAN's server process
        spid = [server.pid] if server is not None else []
        cpu = CPU.setdefault(f"{carrier}{options}{n}{processes}", [])
        for _ in range(rounds):
            m0, c0, s0 = _self_cpu(), sum(_proc_cpu(p) for p in pids), sum(_proc_cpu(p) for p in spid)
            t0 = time.perf_counter()
            for _ in range(steps):
                step()
            dt = (time.perf_counter() - t0) / steps
            cpu.append(((_self_cpu() - m0) / steps, (sum(_proc_cpu(p) for p in pids) - c0) / steps,
                        (sum(_proc_cpu(p) for p in spid) - s0) / steps))
            yield dt
        stats = rc.stats()["carrier"]
        bad = {kk: v for kk, v in stats.items() if isinstance(v, int) and v}
        if bad:
            print(f"  note: {carrier} counters {bad}", file=sys.stderr)


# ---------------------------------------------------------------------------------------

def interleave(gens: dict) -> dict:
    """Advance the generators round by round (so they share the machine's load)."""
    out = {k: [] for k in gens}
    live = dict(gens)
    while live:
        for k in list(live):
            try:
                out[k].append(next(live[k]))
            except StopIteration:
                del live[k]
    return out


VARIANTS = {
    "zenoh": ("zenoh", {"auth": False}),                        # peer to peer
    "zenoh-auth": ("zenoh", {"auth": True}),
    "zenoh-router": ("zenoh", {"auth": False, "mode": "client"}),   # all clients of one router
    "zenoh-router-auth": ("zenoh", {"auth": True, "mode": "client"}),
    "can": ("can", {}),                                         # classic frames, stock server
    "can-fd": ("can", {"fd": True}),
    "can-relay": ("can", {"server_impl": "relay"}),             # the lean relay, same clients
    "can-relay-fd": ("can", {"server_impl": "relay", "fd": True}),
}


class _Router:
    """A router process for the `-router` variants (started once, stopped at the end)."""
    port: int | None = None
    proc: subprocess.Popen | None = None

    @classmethod
    def endpoint(cls) -> int:
        if cls.proc is None:
            cls.port = _free_port()
            cls.proc = subprocess.Popen([sys.executable, __file__, "zenoh-router", str(cls.port)],
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
            if cls.proc.stdout.readline().strip() != "ready":
                raise RuntimeError("the Zenoh router did not start")
        return cls.port

    @classmethod
    def stop(cls) -> None:
        if cls.proc is not None:
            cls.proc.stdin.close()
            try:
                cls.proc.wait(5)
            except subprocess.TimeoutExpired:
                cls.proc.kill()
                cls.proc.wait()
            cls.proc = None


def run(variants, ns, steps, rounds, groups: list[int] | None = None) -> list[dict]:
    """Rows per variant and N; with `groups`, per number of processes P too (N controllers
    in P process groups), each beside the raw round trip, the raw fan-out to P processes and
    the N controllers stepped in-process."""
    rows = []
    for name in variants:
        carrier, opts = VARIANTS[name]
        opts = dict(opts)
        router = None
        if opts.get("mode") == "client":
            router = _Router.endpoint()
            opts["connect"] = [f"tcp/127.0.0.1:{router}"]
        if carrier == "zenoh":
            raw_fn = lambda k, *a, **kw: raw_zenoh(k, *a, router=router, **kw)      # noqa: E731
            raw_rel = lambda k, *a: raw_zenoh(k, *a, router=router, reliable=True)  # noqa: E731
        else:
            raw_fn = raw_rel = raw_can
        for n, procs in [(n, p) for n in ns for p in (groups or [None]) if p is None or p <= n]:
            print(f"{name}: N = {n}" + (f" in {procs} processes" if procs else "") + " …",
                  file=sys.stderr, flush=True)
            raw_cpu, fan_cpu = [], []
            gens = {"raw1": raw_fn(1, steps, rounds, cpu=raw_cpu),
                    "lock": lockstep(carrier, n, steps, rounds, opts, procs)}
            if carrier == "zenoh":
                gens["raw1r"] = raw_rel(1, steps, rounds)
            fan = n if procs is None else procs           # the processes the library talks to
            if fan > 1:
                gens["rawN"] = raw_fn(fan, steps, rounds, cpu=fan_cpu)
            frames_cpu = []
            if carrier == "can":              # the bare library moving the lockstep's frames
                gens["rawF"] = raw_can(fan, steps, rounds, cpu=frames_cpu,
                                       frames=lockstep_frames(n, procs, opts),
                                       fd=bool(opts.get("fd")),
                                       relay=opts.get("server_impl") == "relay")
            if groups:
                gens["inproc"] = in_process(n, steps, rounds)
            res = interleave(gens)
            raw1 = statistics.median(res["raw1"])
            raw1r = statistics.median(res["raw1r"]) if "raw1r" in res else raw1
            lock = statistics.median(res["lock"])
            rawn = statistics.median(res["rawN"]) if "rawN" in res else raw1
            target = 1.5 * raw1 + n * C_TARGET
            cpu = CPU.get(f"{carrier}{opts}{n}{procs}", [(0.0, 0.0, 0.0)])
            m_cpu = statistics.median(c[0] for c in cpu)
            c_cpu = statistics.median(c[1] for c in cpu)
            s_cpu = statistics.median(c[2] for c in cpu)
            raw1_cpu = statistics.median(raw_cpu) if raw_cpu else 0.0
            rows.append({"carrier": name, "n": n, "processes": procs, "master_cpu": m_cpu,
                         "controller_cpu": c_cpu / n,
                         "inproc": statistics.median(res["inproc"]) if "inproc" in res else None,
                         "server_cpu": s_cpu, "raw_cpu": raw1_cpu,
                         "fanout_cpu": statistics.median(fan_cpu) if fan_cpu else raw1_cpu,
                         "raw_frames": statistics.median(res["rawF"]) if "rawF" in res else None,
                         "frames_cpu": statistics.median(frames_cpu) if frames_cpu else None,
                         "frames": [len(x) for x in lockstep_frames(n, procs, opts)]
                         if carrier == "can" else None,
                         "raw_rtt": raw1, "raw_rtt_reliable": raw1r, "raw_fanout": rawn, "lockstep": lock, "target": target,
                         "c": (lock - 1.5 * raw1) / n, "c_vs_fanout": (lock - rawn) / n,
                         "met": lock <= target, "rounds": {k: v for k, v in res.items()}})
    return rows


def table(rows) -> str:
    us = lambda x: f"{x * 1e6:.0f}"
    lines = ["| carrier | N | raw round trip | raw RTT, reliable + block | raw fan-out to N | "
             "**lockstep per step** | "
             "target 1.5·RTT + N·20 | met | c = (step − 1.5·RTT)/N | orchestrator CPU per step / N | "
             "CPU per controller process and tick |",
             "|---|---:|---:|---:|---:|---:|---:|:-:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['carrier']} | {r['n']} | {us(r['raw_rtt'])} | "
                     f"{us(r.get('raw_rtt_reliable', r['raw_rtt']))} | {us(r['raw_fanout'])} | "
                     f"**{us(r['lockstep'])}** | {us(r['target'])} | {'yes' if r['met'] else 'no'} | "
                     f"{us(r['c'])} | {us(r['master_cpu'] / r['n'])} | {us(r['controller_cpu'])} |")
    lines.append("")
    lines.append("(µs. CPU: user + system time of the orchestrator process — all its threads, "
                 "Zenoh's included — and of the controller processes, per step; the CAN server's own "
                 "process is not counted.)")
    return "\n".join(lines)


def group_table(rows) -> str:
    us = lambda x: f"{x * 1e6:.0f}"                   # noqa: E731
    lines = ["| carrier | N | processes | raw round trip | raw fan-out to the processes | "
             "raw: the same frames (down/up per process) | "
             "N steps in-process | **lockstep per step** | target 1.5·RTT + N·20 | met | "
             "CPU: raw round trip | CPU: raw fan-out | CPU: raw, the same frames | "
             "CPU: lockstep step (orchestrator + controllers + server) | CPU target 1.5·raw + N·20 | "
             "met in CPU |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|:-:|---:|---:|---:|---:|---:|:-:|"]
    for r in rows:
        lock_cpu = _lock_cpu(r)
        cpu_target = 1.5 * r["raw_cpu"] + r["n"] * C_TARGET
        lines.append(f"| {r['carrier']} | {r['n']} | {r['processes'] or 'N'} | {us(r['raw_rtt'])} | "
                     f"{us(r['raw_fanout'])} | {_frames_cell(r)} | {us(r['inproc'])} | "
                     f"**{us(r['lockstep'])}** | "
                     f"{us(r['target'])} | {'yes' if r['met'] else 'no'} | "
                     f"{us(r['raw_cpu'])} | {us(r['fanout_cpu'])} | "
                     f"{us(r['frames_cpu']) if r.get('frames_cpu') else '–'} | "
                     f"{us(lock_cpu)} = {us(r['master_cpu'])} + {us(r['controller_cpu'] * r['n'])}"
                     f"{' + ' + us(r['server_cpu']) if r['server_cpu'] else ''} | "
                     f"{us(cpu_target)} | {'yes' if lock_cpu <= cpu_target else 'no'} |")
    lines.append("")
    lines.append("(µs. Raw fan-out: the bare library exchanging one message each way with as many "
                 "echo processes as the lockstep has controller processes — 1 or 2. Raw, the same "
                 "frames (CAN): the bare python-can-remote clients exchanging, with as many echo "
                 "processes through the same server (stock or relay), as many frames of the same "
                 "lengths per step as the lockstep (down/up per process, commit frames included) — "
                 "the library's own floor for that traffic. CPU: user + "
                 "system time per step (per round trip) of every process involved — the "
                 "orchestrator or raw sender with all its threads, the controller or echo "
                 "processes, and for CAN the python-can-remote server process; read from /proc in "
                 "clock ticks of 10 ms, so ± 10 µs per step at 1000 steps a round.)")
    return "\n".join(lines)


def _frames_cell(r) -> str:
    if not r.get("raw_frames"):
        return "–"
    down, up = r["frames"]
    return f"{r['raw_frames'] * 1e6:.0f} ({down}/{up})"


def _lock_cpu(r) -> float:
    return r["master_cpu"] + r["controller_cpu"] * r["n"] + r.get("server_cpu", 0.0)


def verdict(r) -> str:
    """Target met, or the bare library's own floor for the same traffic (CAN: the same
    frames through the same server; Zenoh: the fan-out to the same processes) measured in
    the same run, or cosim's own share of the miss."""
    us = lambda x: f"{x * 1e6:.0f}"                   # noqa: E731
    if r["met"]:
        return "met"
    floor, what = (r["raw_frames"], "same frames") if r.get("raw_frames") else \
        (r["raw_fanout"], "fan-out")
    floor_cpu = r.get("frames_cpu") or r["fanout_cpu"]
    cpu_target = 1.5 * r["raw_cpu"] + r["n"] * C_TARGET
    d = r["lockstep"] - floor
    above = f"lockstep {us(abs(d))} {'above' if d > 0 else 'below'} it"
    if floor > r["target"]:
        return f"floor: bare {what} {us(floor)} > {us(r['target'])}; {above}"
    if floor_cpu > cpu_target:
        return f"floor in CPU: bare {what} {us(floor_cpu)} > {us(cpu_target)}; {above}"
    return f"miss: {above}"


def compare_table(rows, before) -> str:
    """This checkout's rows against `before` (the same variants measured on another)."""
    us = lambda x: f"{x * 1e6:.0f}"                   # noqa: E731
    old = {(r["carrier"], r["n"], r["processes"]): r for r in before}
    lines = ["| carrier | N | processes | frames down/up per process | target 1.5·RTT + N·20 | "
             "raw: the same frames (CAN) or fan-out (Zenoh), wall / CPU | "
             "lockstep before, wall / CPU | **lockstep after**, wall / CPU | verdict (after) |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        b = old.get((r["carrier"], r["n"], r["processes"]))
        frames = "/".join(map(str, r["frames"])) if r.get("frames") else "1/1"
        floor = (r.get("raw_frames"), r.get("frames_cpu")) if r.get("raw_frames") else \
            (r["raw_fanout"], r["fanout_cpu"])
        lines.append(f"| {r['carrier']} | {r['n']} | {r['processes'] or 'N'} | {frames} | "
                     f"{us(r['target'])} | {us(floor[0])} / {us(floor[1])} | "
                     + (f"{us(b['lockstep'])} / {us(_lock_cpu(b))} | " if b else "– | ")
                     + f"**{us(r['lockstep'])}** / {us(_lock_cpu(r))} | {verdict(r)} |")
    return "\n".join(lines)


def group_analysis(rows) -> str:
    """What the grouped table shows, computed from its rows."""
    us = lambda x: f"{x * 1e6:.0f}"                   # noqa: E731
    label = lambda r: f"{r['carrier']} N = {r['n']} in {_procs(r)}"   # noqa: E731
    met = [label(r) for r in rows if r["met"]]
    met_cpu = [label(r) for r in rows if _lock_cpu(r) <= 1.5 * r["raw_cpu"] + r["n"] * C_TARGET]
    lines = ["Reading the table:", "",
             f"* **Target met in wall-clock time** for {', '.join(met) or 'none'}; "
             f"**in CPU time** (the same target with each figure's CPU instead of its wall-clock "
             f"time) for {', '.join(met_cpu) or 'none'}."]
    by = {(r["carrier"], r["n"], r["processes"]): r for r in rows}
    for carrier in dict.fromkeys(r["carrier"] for r in rows):
        parts = []
        for procs, what in ((1, "in one process"), (None, "one process each")):
            a, b = by.get((carrier, 1, procs)), by.get((carrier, 16, procs))
            if a and b:
                parts.append(f"{what} {us((_lock_cpu(b) - _lock_cpu(a)) / 15)} µs")
        if parts:
            lines.append(f"* **{carrier}: CPU per additional controller** (N = 1 → 16), "
                         + ", ".join(parts) + " — against the 20 µs the target allows.")
        each, one, two = (by.get((carrier, 16, p)) for p in (None, 1, 2))
        if each and one:
            lines.append(f"  N = 16 in one process against one process each: "
                         f"{us(one['lockstep'])} against {us(each['lockstep'])} µs per step "
                         f"({each['lockstep'] / one['lockstep']:.1f}× faster), "
                         f"{us(_lock_cpu(one))} against {us(_lock_cpu(each))} µs of CPU "
                         f"({_lock_cpu(each) / _lock_cpu(one):.1f}× less).")
        if one and two:
            lines.append(f"  The second process: the bare library's own fan-out to 2 processes "
                         f"costs {us(two['fanout_cpu'])} µs of CPU per round trip against "
                         f"{us(two['raw_cpu'])} for one ({us(two['raw_fanout'])} against "
                         f"{us(two['raw_rtt'])} µs wall-clock)"
                         + (" — already more than 1.5 round trips before cosim adds anything"
                            if two["fanout_cpu"] > 1.5 * two["raw_cpu"] else "")
                         + "; N = 16 in 2 processes takes "
                         f"{us(_lock_cpu(two))} µs of CPU against {us(_lock_cpu(one))} in one.")
    return "\n".join(lines)


def _procs(r) -> str:
    p = r["processes"]
    return "one process each" if p is None else f"{p} process" + ("es" if p > 1 else "")


def analysis(rows) -> str:
    """The reading of the table that goes with it into docs/performance.md."""
    by = {(r["carrier"], r["n"]): r for r in rows}
    us = lambda x: f"{x * 1e6:.0f}"

    def per_extra(name):
        ns = sorted(n for (c, n) in by if c == name)
        if len(ns) < 2:
            return None
        a, b = by[(name, ns[0])], by[(name, ns[-1])]
        return (b["raw_fanout"] - a["raw_fanout"]) / (ns[-1] - ns[0])

    met = [f"{r['carrier']} N = {r['n']}" for r in rows if r["met"]]
    lines = ["Reading the table:", ""]
    lines.append(f"* **Target met** for {', '.join(met) if met else 'none'}; not for N ≥ 4. On this "
                 "2-core machine the bare libraries' own fan-out already costs more than the 20 µs per "
                 "process the target allows, before cosim adds anything:")
    z, c = per_extra("zenoh"), per_extra("can")
    if z is not None:
        lines.append(f"  (raw fan-out to 16 − raw fan-out to 1)/15 = {us(z)} µs per extra Zenoh process, "
                     + (f"{us(c)} µs per extra python-can-remote client." if c is not None else ""))
    lines.append("  Every process, the orchestrator's threads and the CAN server compete for two cores: a "
                 "step cannot be shorter than (orchestrator CPU + N × controller CPU) / 2 (columns 9 and 10).")
    zr = by.get(("zenoh", 16))
    if zr:
        lines.append(f"* **Zenoh, N = 16**: the orchestrator spends {us(zr['master_cpu'] / 16)} µs of CPU per "
                     f"controller and step (Zenoh's threads included) and each controller process "
                     f"{us(zr['controller_cpu'])} µs per tick. cosim's Python share of the latter — decoding the "
                     "tick, the very `ControllerRuntime.step` the in-process host runs, encoding the answer — is "
                     "≈ 30 µs in a warm micro-benchmark and ≈ 65 µs measured in place (cold caches after each "
                     "wake-up); the rest is Zenoh's receive and send path and waking a process per tick.")
    for topo in ("zenoh", "zenoh-router"):
        a, b = by.get((topo, 1)), by.get((topo + "-auth", 1))
        if a:
            lines.append(f"* **Reliability ({topo}, N = 1)**: the bare round trip with reliable, blocking "
                         f"publishers takes {us(a['raw_rtt_reliable'])} µs, with Zenoh's default (drop on "
                         f"congestion) {us(a['raw_rtt'])} µs: {us(a['raw_rtt_reliable'] - a['raw_rtt'])} µs "
                         "per round trip. Blocking only changes what happens when a queue is full: the step "
                         "waits instead of losing a TICK or OUTPUT.")
        if a and b:
            lines.append(f"* **Authentication ({topo}, N = 1)**: {us(b['lockstep'])} µs per step with "
                         f"HMAC-SHA256 on every message, {us(a['lockstep'])} µs without: "
                         f"{us(b['lockstep'] - a['lockstep'])} µs per step for two seals and two checks.")
    lines.append("* **CAN**: python-can-remote's `RemoteServer` spends of the order of 100–150 µs of Python "
                 "per frame (a thread per client, a `can.Message` and a deep copy per receiver; the server "
                 "process is not in the CPU columns). Classic float64 frames "
                 "need 5 frames per tick for one scalar in and one out (time, value, commit; value, commit), "
                 "FD 2 (the commit frame carries the values). `server_impl = \"relay\"` serves the same "
                 "clients and wire protocol from one thread that forwards each frame's bytes: fewer, cheaper "
                 "frames are the whole difference between the four CAN rows.")
    lines.append("* **How the exchange is built for this**: one message per controller and direction and tick "
                 "(Zenoh: the TICKs of all due controllers in *one* TICKS publication; CAN FD: one frame); "
                 "submit to all before collecting; a controller steps right in the carrier's receive "
                 "callback (no thread hand-over); the orchestrator's receive thread only checks the header and "
                 "counts the answers down, waking the stepping thread once per step, which decodes the "
                 "values; struct-packed headers and float64 arrays, no per-message JSON.")
    return "\n".join(lines)


def write_docs(text: str, section: str = "## Lockstep exchange\n") -> None:
    path = ROOT / "docs" / "performance.md"
    doc = path.read_text(encoding="utf-8") if path.exists() else "# Performance\n"
    start = doc.find(section)
    if start < 0:
        doc = doc.rstrip("\n") + "\n\n" + text.rstrip("\n") + "\n"
    else:
        nxt = re.search(r"^## ", doc[start + len(section):], flags=re.M)
        end = start + len(section) + nxt.start() if nxt else len(doc)
        doc = doc[:start] + text.rstrip("\n") + "\n" + ("\n" + doc[end:] if nxt else "")
    path.write_text(doc, encoding="utf-8")


def _use_cosim(root: str | None) -> None:
    """Import cosim from `root` here and in every process started from here."""
    if not root:
        return
    root = str(Path(root).resolve())
    sys.path.insert(0, root)
    os.environ["BENCH_COSIM"] = root
    os.environ["PYTHONPATH"] = root + os.pathsep + os.environ.get("PYTHONPATH", "")


def main(argv=None) -> int:
    if argv is None and len(sys.argv) > 1 and sys.argv[1] in ("zenoh-echo", "can-echo", "zenoh-router"):
        _use_cosim(os.environ.get("BENCH_COSIM"))
        if sys.argv[1] == "zenoh-echo":
            zenoh_echo(int(sys.argv[2]), int(sys.argv[3]), *sys.argv[4:6])
        elif sys.argv[1] == "zenoh-router":
            zenoh_router(int(sys.argv[2]))
        else:
            can_echo(*sys.argv[2:6])
        return 0
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--carriers", default=",".join(VARIANTS),
                    help="comma-separated: " + ", ".join(VARIANTS))
    ap.add_argument("--n", default="1,4,16")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--groups", metavar="P,...", help="controller groups: the N controllers in P "
                    "processes (e.g. each,1,2; each = one process per controller, side by side); "
                    "--write-docs then writes the section \"Lockstep: controller groups\"")
    ap.add_argument("--write-docs", action="store_true", help="update docs/performance.md")
    ap.add_argument("--json", metavar="FILE", help="also write the rows (incl. every round) as JSON")
    ap.add_argument("--from-json", metavar="FILE", help="no measuring: the rows of an earlier --json")
    ap.add_argument("--before", metavar="FILE", help="also print a table of the rows against "
                    "those of an earlier --json (e.g. measured with --cosim on main)")
    ap.add_argument("--cosim", metavar="DIR", help="measure the cosim package of another "
                    "checkout (e.g. an export of main: before/after with the same script)")
    a = ap.parse_args(argv)
    _use_cosim(a.cosim)
    carriers = [c.strip() for c in a.carriers.split(",") if c.strip()]
    ns = [int(x) for x in a.n.split(",")]
    if a.from_json:
        rows = json.loads(Path(a.from_json).read_text())
    else:
        try:
            rows = run(carriers, ns, a.steps, a.rounds,
                       [None if x == "each" else int(x) for x in a.groups.split(",")]
                       if a.groups else None)
        finally:
            _Router.stop()
    grouped = any(r.get("inproc") is not None for r in rows)
    t = group_table(rows) if grouped else table(rows)
    print(t)
    if a.before:
        print()
        print(compare_table(rows, json.loads(Path(a.before).read_text())))
    if LOST:
        print("raw round trips lost (2 s without an answer): "
              + ", ".join(f"CAN fan-out to {k[1]}: {v}" if k[0] == "can" else
                        f"{k[0]} publishers{' via router' if k[1] else ''}: {v}" for k, v in LOST.items()))
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=2, default=float))
    if a.write_docs:
        if a.from_json:
            args = [x for x in (argv if argv is not None else sys.argv[1:])]
            drop = {"--from-json", "--write-docs"}
            cmd_args, skip = [], False
            for x in args:
                if skip:
                    skip = False
                    continue
                if x in drop:
                    skip = x == "--from-json"
                    continue
                cmd_args.append(x)
            cmd_args += ["--n", ",".join(str(n) for n in sorted({r["n"] for r in rows}))] if "--n" not in cmd_args else []
        else:
            cmd_args = [x for x in (argv if argv is not None else sys.argv[1:]) if x != "--write-docs"]
        cmd = "python benchmarks/bench_lockstep.py " + " ".join(cmd_args) + " --write-docs"
        if grouped:
            intro = ("N controllers (the Passthrough plug-in, one scalar each way) in 1 or 2 "
                     "`cosim controller` processes (`process = \"group-name\"`; processes `N`: one each, "
                     "as without groups): per step one TICK "
                     "to each process with all its controllers' inputs and one OUTPUT back, side "
                     "by side in the same run with the bare library's round trip, its fan-out to "
                     "the same number of processes and the same controllers stepped in-process. "
                     f"Rounds alternate; medians of {a.rounds} rounds × {a.steps} steps.")
            write_docs(f"## Lockstep: controller groups\n\n```\n{cmd}\n```\n\n{intro}\n\n{t}\n\n"
                       f"({time.strftime('%Y-%m-%d')}, {platform.machine()}, {os.cpu_count()} CPUs, "
                       f"shared with other work; Python {platform.python_version()}.)\n\n"
                       f"{group_analysis(rows)}\n", "## Lockstep: controller groups\n")
            return 0
        intro = ("Per-step cost of the lockstep exchange (submit a tick to N controller processes, "
                 "collect their answers) with the Echo plug-in (`y = x`, one scalar each way), side by "
                 "side in the same run with a bare ping-pong of the same library between two processes "
                 "(the raw round trip) and a bare fan-out to N echo processes; see the docstring of "
                 "`benchmarks/bench_lockstep.py`. Raw and lockstep rounds alternate; medians of "
                 f"{a.rounds} rounds × {a.steps} steps.")
        write_docs(f"## Lockstep exchange\n\n```\n{cmd}\n```\n\n{intro}\n\n{t}\n\n"
                   f"({time.strftime('%Y-%m-%d')}, {platform.machine()}, {os.cpu_count()} CPUs, shared with "
                   f"other work; Python {platform.python_version()}.)\n\n{analysis(rows)}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
