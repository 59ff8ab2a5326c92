"""Controllers in their own processes, seen from the orchestrator: `RemoteControllers`.

One `RemoteControllers` per run and carrier is the master's protocol engine::

    with RemoteControllers("zenoh", run_id, options=scenario.network.zenoh,
                           timeout=scenario.network.timeout, log_dir=out / "controllers") as remote:
        host = remote.add(name, plugin, params, slots, context, sizes=sizes)   # spawns the process
        ...                                          # host is a ControllerHost like InProcessHost
        host.start(); host.submit(tick, t, delivery); outputs = host.collect(); host.stop()

`add` starts the process at once (`spawn="process"`, the default), so every controller
imports and connects while the master prepares the others; `start` waits for its
handshake (HELLO → CONFIG → READY, cosim.controller_server). `spawn="none"` expects a
process a user starts by hand (another terminal or machine) with the command
`remote.command(name)` prints; `spawn="thread"` serves it from a thread of this process
(tests, or the in-process CAN `virtual` bus). A fault of a controller (its exception,
its process's exit, a tick not answered within `network.timeout`, the carrier's report
that it is gone) becomes a `RunFailure` naming it; `close()` stops every controller and
reaps every process it spawned (cosim.supervise). `make_remote_hosts` builds the hosts of
a run plan, `check_options` validates the carrier tables without opening anything.

`add_group(name, members)` puts several controllers in one process (a *process group*,
`process = "name"` in a scenario): on the carrier the group is one controller whose slots
and outputs are its members' concatenated, so every carrier moves it unchanged — one TICK
per step once all members were submitted, one OUTPUT that each member's host
(`GroupMemberHost`) takes its part of.

Authentication (cosim.auth, `auth` / `key_file` in the carrier table): on by default for
spawned controllers, with a random key per run handed to them in their environment; the
first HELLO of a name binds it to that process's instance, a later one of another
instance — or, authenticated, one without a valid tag — is refused with a message that
says why (the controller exits with it).
"""

from __future__ import annotations

import argparse
import atexit
import dataclasses
import os
import secrets
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from .carriers.base import MasterCarrier, PeerInfo
from .controller import Context, load_controller_class
from .auth import KEY_ENV, Authenticator, new_key, read_key_file
from .errors import BadInput, CosimError, RunFailure
from .host import ControllerHost
from .protocol import Kind, Message, OutputLayout, Timeouts, VERSION, new_session_id, same
from .runtime import Delivery, Slot, resolved_ports
from .supervise import POLL, ControllerProcess, describe_exit, spawn_controller_process, stop_processes

# keys of [network.zenoh] / [network.can] that belong to the protocol, not the carrier
COMMON_KEYS = ("run_id", "spawn", "connect_timeout", "setup_timeout", "idle_timeout",
               "heartbeat", "stop_timeout", "auth", "key_file")


# =========================================================================================
# carriers by name
# =========================================================================================

def make_master_carrier(kind: str, options: Mapping[str, Any] | None = None) -> MasterCarrier:
    """The master side of carrier `kind` ("zenoh" | "can") with its scenario table."""
    from .extras import carrier_module
    if kind == "zenoh":
        return carrier_module("zenoh").ZenohMaster(dict(options or {}))
    if kind == "can":
        return carrier_module("can").CanMaster(dict(options or {}))
    raise BadInput(f"network.carrier = {kind!r}: controllers in their own processes need "
                   "\"zenoh\" or \"can\"")


# =========================================================================================
# master side
# =========================================================================================

class RemoteControllers:
    """All remote controllers of one run over one carrier: the master's protocol engine."""

    def __init__(self, carrier: str | MasterCarrier = "zenoh", run_id: str | None = None, *,
                 options: Mapping[str, Any] | None = None, timeout: float | None = None,
                 timeouts: Timeouts | None = None, log_dir: str | Path | None = None,
                 python: str | None = None, plugin_path: Sequence[str | Path] = ()):
        """`plugin_path`: folders where `module:Class` plug-ins are looked up before sys.path,
        here and in every controller process (sent in CONFIG), e.g. the scenario's folder."""
        opts = dict(options or {})
        common = {k: opts.pop(k) for k in COMMON_KEYS if k in opts}
        self.carrier = carrier if isinstance(carrier, MasterCarrier) else make_master_carrier(carrier, opts)
        self.run_id = run_id or common.get("run_id") or f"run-{secrets.token_hex(4)}"
        self.default_spawn = "process" if common.get("spawn", True) else "none"
        self.timeouts = timeouts or Timeouts.from_options(timeout, common)
        self.session = new_session_id()
        self.key_file, self.key = run_key(common, self.carrier.kind, self.default_spawn)
        if self.key is not None:
            self.carrier.auth = Authenticator(self.key)
        self.log_dir = Path(log_dir) if log_dir else None
        self.python = python or sys.executable
        self.plugin_path = [str(Path(d).resolve()) for d in plugin_path]
        self.hosts: list[RemoteHost] = []
        self._by_name: dict[str, RemoteHost] = {}
        self._by_sender: dict[int, RemoteHost] = {}
        self._controllers: set[str] = set()          # every controller added, grouped or not
        self._opened = False
        self._closed = False
        self._lock = threading.Lock()
        self._outstanding = 0
        self._all = threading.Event()
        self._hb_stop = threading.Event()
        self._hb_thread: threading.Thread | None = None
        self._tmp: tempfile.TemporaryDirectory | None = None

    # -- life cycle ----------------------------------------------------------------------
    def open(self) -> "RemoteControllers":
        if not self._opened:
            self.carrier.open(self.run_id, self.session, self._on_message, self._on_gone)
            self._opened = True
            self._hb_thread = threading.Thread(target=self._heartbeats, daemon=True,
                                               name=f"cosim-heartbeat-{self.run_id}")
            self._hb_thread.start()
            atexit.register(self.close)          # no process outlives a forgotten close()
        return self

    def __enter__(self) -> "RemoteControllers":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Stop every controller (STOP, then terminate/kill spawned processes), close the carrier."""
        if self._closed:
            return
        self._closed = True
        atexit.unregister(self.close)
        try:
            self._stop_all()
        finally:
            self._hb_stop.set()
            if self._hb_thread is not None:
                self._hb_thread.join(2.0)
            try:
                self._reap_all()
            finally:
                try:
                    self.carrier.close()
                finally:
                    if self._tmp is not None:
                        self._tmp.cleanup()

    def _stop_all(self) -> None:
        """STOP to every host not stopped yet, then wait for their DONEs together."""
        todo = [h for h in self.hosts if not h._stopped]
        for h in todo:
            try:
                h._send_stop()
            except Exception:  # noqa: BLE001 - closing must reach every host
                pass
        end = time.monotonic() + self.timeouts.stop
        for h in todo:
            try:
                h._await_done(end)
            except Exception:  # noqa: BLE001
                pass

    def _reap_all(self) -> None:
        """Every spawned process ends: a moment to leave on its own, then SIGTERM, SIGKILL."""
        stop_processes([h.process.popen for h in self.hosts if h.process is not None],
                       wait_first=min(self.timeouts.stop, 2.0))
        for h in self.hosts:
            if h.thread is not None:
                h.thread.join(0.5)

    def _heartbeats(self) -> None:
        seq = 0
        while not self._hb_stop.wait(self.timeouts.heartbeat):
            seq += 1
            try:
                self.carrier.heartbeat(seq)
            except Exception:  # noqa: BLE001 - a closing session; the loop ends with the run
                pass

    # -- controllers -----------------------------------------------------------------------
    def add(self, name: str, plugin: str, params: Mapping[str, Any], slots: Sequence[Slot],
            context: Context, sizes: Mapping[str, int] | None = None, transforms: Sequence = (),
            outputs: Mapping[str, int] | None = None, spawn: str | None = None) -> "RemoteHost":
        """A RemoteHost for controller `name`; `spawn`: "process" (default) | "thread" | "none".

        `outputs` (port → size, in order) is the output layout incl. ports that slot
        transforms add; by default the plug-in class's resolved output ports."""
        m = self._member(name, plugin, params, slots, context, sizes, transforms, outputs)
        peer_fields = dict(slot_sizes=m["slot_sizes"], outputs=[tuple(o) for o in m["outputs"]],
                           slot_labels=[f"{s['port']}<-{s['source']}" for s in m["slots"]])
        return self._add_peer(name, peer_fields, m, spawn)

    def add_group(self, group: str, members: Sequence[Mapping[str, Any]],
                  spawn: str | None = None) -> list["GroupMemberHost"]:
        """Several controllers served by one process, named `group`: one TICK per step
        carries all their inputs, one OUTPUT all their outputs. `members`: the keyword
        arguments of `add` (name, plugin, params, slots, context, sizes, transforms,
        outputs) per controller, in order. Returns one ControllerHost per member."""
        if not members:
            raise BadInput(f"process group {group!r} has no controllers")
        configs = [self._member(**dict(m)) for m in members]
        slot_sizes, outputs, labels = [], [], []
        for m in configs:
            slot_sizes += m["slot_sizes"]
            outputs += [(f"{m['name']}.{p}", n) for p, n in m["outputs"]]
            labels += [f"{m['name']}:{s['port']}<-{s['source']}" for s in m["slots"]]
        wire = self._add_peer(group, dict(slot_sizes=slot_sizes, outputs=outputs, slot_labels=labels),
                              {"group": configs}, spawn, members=[m["name"] for m in configs])
        hosts, out0 = [], 0
        for i, m in enumerate(configs):
            layout = OutputLayout(m["outputs"])
            hosts.append(GroupMemberHost(wire, i, m["name"], layout, out0))
            out0 += layout.total
        return hosts

    def _member(self, name: str, plugin: str, params: Mapping[str, Any], slots: Sequence[Slot],
                context: Context, sizes: Mapping[str, int] | None = None, transforms: Sequence = (),
                outputs: Mapping[str, int] | None = None) -> dict:
        """One controller's part of a CONFIG: all the process needs to build its runtime."""
        if name in self._controllers:
            raise BadInput(f"controller {name!r} is added twice")
        if outputs is None:
            cls = load_controller_class(plugin, where=f"controller {name!r} plugin",
                                        search=self.plugin_path)
            _, outs = resolved_ports(cls, params, sizes or {})
            outputs = {p: port.size for p, port in outs.items()}
        self._controllers.add(name)
        return {"name": name, "plugin": plugin, "params": dict(params),
                "slots": [_slot_dict(s) for s in slots], "slot_sizes": [int(s.size) for s in slots],
                "context": dataclasses.asdict(context), "sizes": dict(sizes or {}),
                "transforms": [_transform_spec(tr) for tr in transforms],
                "outputs": [[str(p), int(n)] for p, n in outputs.items()]}

    def _add_peer(self, name: str, peer_fields: dict, body: dict, spawn: str | None,
                  members: Sequence[str] = ()) -> "RemoteHost":
        """One process on the carrier: a controller, or a group of them (`members`)."""
        self.open()
        spawn = spawn or self.default_spawn
        if name in self._by_name:
            raise BadInput(f"{'process group' if members else 'controller'} {name!r} is added "
                           "twice (a process group's name must differ from every controller "
                           "that has its own process)")
        if spawn not in ("process", "thread", "none"):
            raise ValueError(f"spawn = {spawn!r}")
        sender = len(self.hosts) + 1
        if sender > 0xFFFF:
            raise BadInput("more than 65535 remote controllers in one run")
        peer = PeerInfo(name=name, sender=sender, **peer_fields)
        self.carrier.add_peer(peer)
        config = {
            "run": self.run_id, "name": name, "sender": sender, "session": self.session,
            "protocol": VERSION, "plugin_path": self.plugin_path, **body,
            "slot_sizes": peer.slot_sizes, "outputs": [list(o) for o in peer.outputs],
            "timeouts": dataclasses.asdict(self.timeouts),
        }
        host = RemoteHost(self, peer, config, spawn, members=members)
        self.hosts.append(host)
        self._by_name[name] = host
        self._by_sender[sender] = host
        if spawn == "process":
            host._spawn()
        elif spawn == "thread":
            host._spawn_thread()
        else:
            if self.key is not None and self.key_file is None:
                self.key_file = str(self._write_key_file())
            _log_master(f"waiting for {host.what}; start it with: " + " ".join(self.command(name)))
        return host

    def command(self, name: str) -> list[str]:
        """The command line that starts controller (or process group) `name` by hand."""
        host = self._by_name[name]
        return ["cosim", "controller"] + self._controller_args(host)

    def _controller_args(self, host: "RemoteHost") -> list[str]:
        """Arguments of `cosim controller` for `host`; the key itself never travels on a
        command line (visible to every user in `ps`): a spawned controller gets it in its
        environment, a hand-started one reads the key file."""
        by_hand = ["--key-file", self.key_file] if self.key_file and host.spawn == "none" else []
        return (["--carrier", self.carrier.kind, "--run", self.run_id,
                 "--group" if host.members else "--name", host.name,
                 "--connect-timeout", repr(self.timeouts.connect),
                 "--idle-timeout", repr(self.timeouts.idle)]
                + by_hand + self.carrier.controller_args(host.peer))

    def _write_key_file(self) -> Path:
        """The run's random key in a file only this user can read, for controllers started
        by hand on this machine (deleted with the run's temporary folder)."""
        if self._tmp is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="cosim-ctl-")
        path = Path(self._tmp.name) / "run.key"
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(self.key.decode())           # a random key is hex text (cosim.auth.new_key)
        return path

    def log_path(self, name: str) -> Path:
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            return self.log_dir / f"{_file_safe(name)}.log"
        if self._tmp is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="cosim-ctl-")
        return Path(self._tmp.name) / f"{_file_safe(name)}.log"

    def stats(self) -> dict:
        """Carrier-level counters (messages nobody could be blamed for) and per-host stats."""
        return {"carrier": self.carrier.stats(), "hosts": {h.name: h.stats() for h in self.hosts}}

    def describe(self) -> dict:
        """Where this run's controllers connect, for run.json before the run starts."""
        return {"run_id": self.run_id, "carrier": self.carrier.kind,
                "endpoints": list(getattr(self.carrier, "endpoints", []) or []),
                "via": self.carrier.describe(), "authenticated": self.key is not None,
                "key_file": self.key_file}

    # -- receive (carrier thread, or pump() in the caller's thread) --------------------------
    def _on_message(self, msg: Message) -> None:
        c = self.carrier
        if msg.kind == Kind.HELLO:
            info = msg.info or {}
            host = self._by_name.get(info.get("name"))
            if host is None:
                c.counters.unknown_sender += 1
                return
            if not msg.authentic:                # counted by the carrier; tell it why
                host._refuse(info, f"the orchestrator of run {self.run_id!r} accepts only "
                                   "authenticated controllers: start this one with the run's "
                                   "--key-file (its HELLO had no valid tag)", sealed=False)
                return
            host._on_hello(info)
            return
        if not msg.authentic:
            return
        host = self._by_sender.get(msg.sender)
        if host is None:
            c.counters.unknown_sender += 1
            return
        if not same(msg.session, self.session, c.session_mask):
            c.counters.wrong_session += 1
            return
        host._on_message(msg)

    def _on_gone(self, name: str, reason: str) -> None:
        host = self._by_name.get(name)
        if host is not None:
            host._on_gone(reason)

    def _wait(self, host: "RemoteHost", timeout: float) -> None:
        """Let messages arrive for at most `timeout` s (returns early on news for `host`)."""
        if self.carrier.threaded:
            host._event.wait(timeout)
            host._event.clear()
        else:
            self.carrier.pump(timeout)

    # -- one tick's replies ---------------------------------------------------------------
    # submit() counts the replies a step waits for; the carrier thread counts them down and
    # wakes the master once, when the last one (or a fault) arrived.
    def _submitted(self) -> None:
        with self._lock:
            if self._outstanding == 0:
                self._all.clear()
            self._outstanding += 1

    def _answered(self) -> None:
        with self._lock:
            self._outstanding -= 1
            if self._outstanding <= 0:
                self._outstanding = 0
                self._all.set()

    def _wait_step(self, timeout: float) -> None:
        c = self.carrier
        c.flush()
        if c.threaded:
            self._all.wait(timeout)
        else:
            c.pump(timeout)


def run_key(common: Mapping[str, Any], carrier: str, spawn: str) -> tuple[str | None, bytes | None]:
    """(key file, key) of a run: `auth` (default: on when the orchestrator spawns the
    controllers) with a fresh random key, or the key in `key_file` (both ends read it)."""
    where = f"network.{carrier}"
    key_file = common.get("key_file")
    auth = common.get("auth")
    if auth is not None and not isinstance(auth, bool):
        raise BadInput(f"{where}.auth = {auth!r}: true or false")
    if key_file is not None:
        if auth is False:
            raise BadInput(f"{where}: key_file is given but auth = false; drop one")
        path = str(Path(key_file).expanduser().resolve())
        return path, read_key_file(path, f"{where}.key_file")
    if auth is None:
        auth = spawn != "none"
    if not auth:
        return None, None
    if spawn == "none":
        raise BadInput(f"{where}.auth = true with spawn = false needs {where}.key_file: the "
                       "private key file that the hand-started controllers get with --key-file")
    return None, new_key()


def _slot_dict(s: Slot) -> dict:
    return {"port": s.port, "size": int(s.size), "source": s.source, "weight": float(s.weight),
            "kind": s.kind,
            "meta": dict(s.meta)}


def _transform_spec(tr) -> dict:
    """A slot transform as {"factory": "module:callable", "kwargs": {...}} for the child.

    Accepted: such a dict; a spec dict with "kind" (cosim.scattering.make_transform); an
    object with `remote_spec()` returning either, or with `spec()` (ScatteringTransform)."""
    if isinstance(tr, Mapping) and "factory" in tr:
        return {"factory": str(tr["factory"]), "kwargs": dict(tr.get("kwargs", {}))}
    if isinstance(tr, Mapping) and "kind" in tr:
        return {"factory": "cosim.scattering:make_transform", "kwargs": {"spec": dict(tr)}}
    for attr in ("remote_spec", "spec"):
        spec = getattr(tr, attr, None)
        if callable(spec):
            return _transform_spec(spec())
    raise BadInput(f"slot transform {type(tr).__name__} cannot run in a controller process: "
                   "give it a remote_spec() returning {'factory': 'module:callable', 'kwargs': {...}}")


def _file_safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name) or "controller"


class RemoteHost(ControllerHost):
    """The master-side stand-in for a controller that runs in another process."""

    def __init__(self, group: RemoteControllers, peer: PeerInfo, config: dict, spawn: str,
                 members: Sequence[str] = ()):
        self.group = group
        self.peer = peer
        self.name = peer.name
        # a process group: the controllers it serves; messages about it name them
        self.members = list(members)
        self.what = (f"process group {self.name!r} ({_controller_list(self.members)})"
                     if self.members else f"controller {self.name!r}")
        self.component = self.name
        self._pending: list[Delivery | None] | None = None   # a group's inputs of this tick
        self._pending_at: tuple[int, float] = (0, 0.0)
        self._missing = 0
        self._flat: np.ndarray | None = None       # a group's reply of this tick, split by members
        self.config = config
        self.spawn = spawn
        self.layout = OutputLayout(peer.outputs)
        self.process: ControllerProcess | None = None
        self.thread: threading.Thread | None = None
        self._event = threading.Event()
        self._instance: int | None = None
        self._hello: dict | None = None
        self._ready = False
        self._ready_info: dict | None = None
        self._error: dict | None = None
        self._gone: str | None = None
        self._done = False
        self._stopped = False
        self._started = False
        self._seq = 0
        self._awaiting: int | None = None
        self._reply: Message | None = None
        self._tick = 0
        self._t = 0.0
        self._t_created = time.monotonic()
        # statistics
        self.ticks = 0
        self.wait_s = 0.0
        self.max_wait_s = 0.0
        self.duplicate_hello = 0
        self.controller_rejected: dict | None = None     # the controller's counters (DONE)
        self._bound: dict = {}

    # -- process management ------------------------------------------------------------------
    def _spawn(self) -> None:
        env = {k: v for k, v in os.environ.items() if k != KEY_ENV}
        if self.group.key is not None:          # out of band: only this user's processes see it
            env[KEY_ENV] = self.group.key.hex()
        self.process = spawn_controller_process(self.group._controller_args(self), python=self.group.python,
                                                log_path=self.group.log_path(self.name), env=env)

    def _spawn_thread(self) -> None:
        from .controller_cli import add_controller_arguments, controller_main
        argv = self.group._controller_args(self)
        parser = argparse.ArgumentParser(prog="cosim controller")
        add_controller_arguments(parser)
        args = parser.parse_args(argv)
        args.in_thread = True
        args.key = self.group.key
        self.thread = threading.Thread(target=controller_main, args=(args,), daemon=True,
                                       name=f"cosim-controller-{self.name}")
        self.thread.start()

    def _process_problem(self) -> str | None:
        if self.process is not None:
            rc = self.process.poll()
            if rc is not None:
                return f"its process exited with {describe_exit(rc)}" + self.process.log_tail()
        if self.thread is not None and not self.thread.is_alive() and not self._done:
            return "its controller thread ended"
        return None

    # -- receive side (called by the group) ---------------------------------------------------
    def _on_hello(self, info: dict) -> None:
        inst = info.get("instance")
        if not isinstance(inst, int):
            self.group.carrier.counters.malformed += 1
            return
        if self._instance is None:
            self._instance = inst
            self._hello = info
            self._bound = self.group.carrier.bind(self.peer, inst)
        elif inst != self._instance:
            self.duplicate_hello += 1
            self.group.carrier.counters.bump("duplicate_controller")
            first = self._hello or {}
            self._refuse(info, f"another process claimed {self.what} first (pid "
                               f"{first.get('pid')} on {first.get('host')!r}); this one was "
                               "refused")
            return
        if not self._ready and self._error is None:
            self.group.carrier.send_config(self.peer, {**self.config, **self._bound, "instance": inst})
        self._event.set()

    def _refuse(self, info: dict, reason: str, sealed: bool = True) -> None:
        """Tell a controller instance why it gets no CONFIG (it exits with that message)."""
        inst = info.get("instance")
        if isinstance(inst, int):
            self.group.carrier.send_config(self.peer, {"instance": inst, "rejected": reason},
                                           sealed=sealed)

    def _on_message(self, msg: Message) -> None:
        k = msg.kind
        counters = self.group.carrier.counters
        if k == Kind.OUTPUT:
            if self._awaiting is None or not same(msg.seq, self._awaiting, self.group.carrier.seq_mask) \
                    or self._reply is not None:
                counters.out_of_order += 1
                return
            self._reply = msg
            self.group._answered()
            return
        elif k == Kind.ERROR:
            setup_error = msg.seq == 0 and not self._ready
            tick_error = self._awaiting is not None and same(msg.seq, self._awaiting,
                                                             self.group.carrier.seq_mask)
            if not (setup_error or tick_error):
                counters.out_of_order += 1
                return
            self._error = msg.info or {"message": "unspecified error"}
            if tick_error:
                self.group._answered()
            self.group._all.set()
        elif k == Kind.READY:
            if self._ready:
                counters.unexpected += 1
                return
            self._ready_info = msg.info or {}
            self._ready = True
        elif k == Kind.DONE:
            self._done = True
            seen = (msg.info or {}).get("rejected")
            if isinstance(seen, dict):
                self.controller_rejected = seen
        else:
            counters.unexpected += 1
            return
        self._event.set()

    def _on_gone(self, reason: str) -> None:
        if not self._done and not self._stopped:
            self._gone = reason
            self._event.set()
            self.group._all.set()

    # -- ControllerHost ------------------------------------------------------------------------
    def start(self) -> None:
        g = self.group
        t = g.timeouts
        deadline = self._t_created + t.connect if self.spawn != "none" else time.monotonic() + t.connect
        deadline = max(deadline, time.monotonic() + min(t.connect, 5.0))
        next_check = 0.0
        while not self._ready:
            if self._error is not None:
                raise self._failure_from_error(during="setup")
            now = time.monotonic()
            if self._hello is not None and deadline < now + t.setup and not self._ready:
                deadline = max(deadline, now + t.setup)            # connected: setup has its own budget
            if now >= next_check:
                problem = self._process_problem()
                if problem and not self._ready:
                    self._drain()
                    if self._error is not None:
                        raise self._failure_from_error(during="setup")
                    raise RunFailure(f"{self.what} {problem} before it was ready",
                                     component=self.component)
                if self._gone and self._hello is not None:
                    raise RunFailure(f"{self.what}: {self._gone} before it was ready",
                                     component=self.component)
                next_check = now + POLL
            if now >= deadline:
                if self._hello is None:
                    hint = ("" if self.spawn != "none" else
                            "; start it with: " + " ".join(g.command(self.name)))
                    raise RunFailure(f"{self.what} did not connect within "
                                     f"{t.connect:g} s ({g.carrier.describe()}, run id "
                                     f"{g.run_id!r}){hint}", component=self.component)
                raise RunFailure(f"{self.what} connected but was not ready within "
                                 f"{t.setup:g} s (plug-in {self.config['plugin']!r} setup)",
                                 component=self.component)
            g._wait(self, min(POLL, max(deadline - now, 0.001)))
        self._started = True

    def _drain(self) -> None:
        """Give messages already on their way a moment (an ERROR sent just before an exit)."""
        end = time.monotonic() + 0.3
        while time.monotonic() < end and self._error is None:
            self.group._wait(self, 0.05)

    def submit(self, tick: int, t: float, delivery: Delivery) -> None:
        if not self._started:
            raise RuntimeError(f"RemoteHost {self.name!r}: submit before start")
        if self._error is not None:
            raise self._failure_from_error()
        if self._gone is not None:
            raise RunFailure(f"{self.what}: {self._gone} (t = {t:g} s)",
                             component=self.component, time=t)
        self._seq = seq = self._seq + 1
        self._reply = None
        self._awaiting = seq
        self._tick, self._t = tick, t
        self._t_submit = time.perf_counter()
        self.group._submitted()
        try:
            self.group.carrier.send_tick(self.peer, seq, tick, t, delivery)
        except CosimError:
            raise
        except Exception as exc:  # noqa: BLE001 - a broken carrier link
            raise RunFailure(f"{self.what}: sending tick {tick} failed: "
                             f"{type(exc).__name__}: {exc}", component=self.component, time=t) from exc

    def collect(self) -> dict[str, np.ndarray]:
        values = self.collect_flat()
        try:
            return self.layout.split(values)
        except Exception as exc:  # noqa: BLE001 - Malformed: a reply of the wrong size
            raise RunFailure(f"{self.what}: {exc} at t = {self._t:g} s",
                             component=self.component, time=self._t) from None

    # -- a process group: its members' submits make one TICK, its OUTPUT their outputs -------
    def _member_submit(self, i: int, tick: int, t: float, delivery: Delivery) -> None:
        if self._pending is None:
            self._pending = [None] * len(self.members)
            self._pending_at = (tick, t)
            self._missing = len(self.members)
            self._flat = None
        if self._pending[i] is None:
            self._missing -= 1
        self._pending[i] = delivery
        if not self._missing:
            self._send_pending()           # the whole group is in: off it goes, before any collect

    def _send_pending(self) -> None:
        pending, self._pending = self._pending, None
        tick, t = self._pending_at
        missing = [self.members[i] for i, d in enumerate(pending) if d is None]
        if missing:                        # resolve checks that a group shares one period
            raise RunFailure(f"{self.what}: {_controller_list(missing)} not due at tick {tick} "
                             "with the others; a process group steps together",
                             component=self.component, time=t)
        values: list = []
        active: list = []
        for d in pending:
            values += d.values
            active += d.active
        self.submit(tick, t, Delivery(values=values, active=active))

    def _member_outputs(self) -> np.ndarray:
        if self._flat is None:
            if self._pending is not None:
                self._send_pending()
            flat = self.collect_flat()
            if flat.size != self.layout.total:
                raise RunFailure(f"{self.what}: {flat.size} output values, the group's layout has "
                                 f"{self.layout.total} (t = {self._t:g} s)",
                                 component=self.component, time=self._t)
            self._flat = flat
        return self._flat

    def collect_flat(self) -> np.ndarray:
        """This tick's reply: the output vector in the CONFIG's layout."""
        reply = self._reply
        if reply is None:
            reply = self._await_reply()
        self._reply = None
        self._awaiting = None
        self.ticks += 1
        w = time.perf_counter() - self._t_submit
        self.wait_s += w
        if w > self.max_wait_s:
            self.max_wait_s = w
        values = reply.values
        if values is None:                 # Zenoh: decoded here, not on the receive thread
            values = np.frombuffer(reply.raw, dtype="<f8", offset=40).copy()
        return values

    def _await_reply(self) -> Message:
        g = self.group
        limit = g.timeouts.step
        deadline = time.monotonic() + limit
        next_check = time.monotonic() + POLL
        while True:
            reply = self._reply
            if reply is not None:
                return reply
            if self._error is not None:
                raise self._failure_from_error()
            if self._gone is not None:
                raise RunFailure(f"{self.what}: {self._gone} at t = {self._t:g} s "
                                 f"(tick {self._tick})", component=self.component, time=self._t)
            now = time.monotonic()
            if now >= next_check:
                problem = self._process_problem()
                if problem:
                    self._drain()
                    if self._reply is not None:
                        return self._reply
                    if self._error is not None:
                        raise self._failure_from_error()
                    raise RunFailure(f"{self.what} {problem} at t = {self._t:g} s "
                                     f"(tick {self._tick})", component=self.component, time=self._t)
                next_check = now + POLL
            if now >= deadline:
                raise RunFailure(f"{self.what} did not answer tick {self._tick} "
                                 f"(t = {self._t:g} s) within {limit:g} s (network.timeout): "
                                 "it hangs or its process is unreachable",
                                 component=self.component, time=self._t)
            g._wait_step(min(POLL, deadline - now))

    def _failure_from_error(self, during: str | None = None) -> RunFailure:
        e = self._error or {}
        msg = e.get("message") or "unspecified error"
        who = e.get("component")
        if during and self.name not in msg and not (who in self.members and repr(who) in msg):
            msg = f"{self.what} failed in {during}: {msg}"
        return RunFailure(msg, component=e.get("component") or self.name,
                          variable=e.get("variable"), time=e.get("time"),
                          traceback=e.get("traceback"))

    def stop(self) -> None:
        """STOP, and wait (up to `stop_timeout`) for DONE: the plug-in's teardown ran. The
        process itself is reaped by `RemoteControllers.close()`, all at once."""
        if self._stopped:
            return
        self._send_stop()
        self._await_done(time.monotonic() + self.group.timeouts.stop)

    def _send_stop(self) -> None:
        if self._stopped:
            return
        self._stopped = True
        if self._hello is not None and self._gone is None and self._process_problem() is None:
            self._seq += 1
            self._stop_sent = True
            try:
                self.group.carrier.send_stop(self.peer, self._seq)
            except Exception:  # noqa: BLE001 - a broken link: reaping handles the process
                self._stop_sent = False

    def _await_done(self, end: float) -> None:
        if not getattr(self, "_stop_sent", False):
            return
        g = self.group
        while not self._done and time.monotonic() < end and self._process_problem() is None:
            g._wait(self, min(0.05, max(end - time.monotonic(), 0.001)))

    def stats(self) -> dict:
        d = {"carrier": self.group.carrier.kind, "ticks": self.ticks,
             "mean_wait_s": self.wait_s / self.ticks if self.ticks else 0.0,
             "max_wait_s": self.max_wait_s, "duplicate_hello": self.duplicate_hello,
             "rejected_by_controller": self.controller_rejected}
        if self.process is not None:
            d["pid"] = self.process.pid
            d["exit"] = self.process.returncode
        elif self._hello:
            d["pid"] = self._hello.get("pid")
        return d


class GroupMemberHost(ControllerHost):
    """One controller of a process group, seen from the master: its inputs travel in the
    group's TICK (sent once every member of the group has submitted), its outputs are its
    part of the group's OUTPUT. Faults of the group's process are the group's (named with
    all its controllers); an exception of this controller's plug-in names this one."""

    def __init__(self, wire: RemoteHost, index: int, name: str, layout: OutputLayout, offset: int):
        self.wire = wire
        self.index = index
        self.name = name
        self.layout = layout
        self._a, self._b = offset, offset + layout.total

    def start(self) -> None:
        self.wire.start()                  # the first member waits for the group's READY

    def submit(self, tick: int, t: float, delivery: Delivery) -> None:
        self.wire._member_submit(self.index, tick, t, delivery)

    def collect(self) -> dict[str, np.ndarray]:
        return self.layout.split(self.wire._member_outputs()[self._a:self._b])

    def stop(self) -> None:
        self.wire.stop()

    def stats(self) -> dict:
        return {**self.wire.stats(), "process_group": self.wire.name}


def _controller_list(names: Sequence[str]) -> str:
    """'a', 'b' and 'c' — or, for a long list, the first and the last few and the count."""
    shown = [repr(n) for n in names]
    if len(shown) > 6:
        shown = shown[:3] + ["…"] + shown[-2:]
        return f"controllers {', '.join(shown)} ({len(names)})"
    return ("controller " if len(shown) == 1 else "controllers ") + ", ".join(shown)


def _log_master(text: str) -> None:
    sys.stderr.write(f"cosim: {text}\n")
    sys.stderr.flush()


def check_options(network) -> None:
    """What the scenario schema cannot check without the file system: that a named DBC
    file loads and that a key file is private and long enough (the schema models
    ZenohOptionsSpec / CanOptionsSpec check every key and value). For `cosim check` and
    before a run starts; raises BadInput."""
    for carrier in ("zenoh", "can"):
        key_file = (dict(getattr(network, carrier, {}) or {})).get("key_file")
        if key_file:
            read_key_file(key_file, f"network.{carrier}.key_file")
    table = dict(getattr(network, "can", {}) or {})
    if not table and getattr(network, "carrier", None) != "can":
        return                                   # nothing of CAN to check (e.g. a Zenoh run)
    from .extras import carrier_module
    CanOptions = carrier_module("can").CanOptions
    from . import dbc as D
    o = CanOptions.from_table({k: v for k, v in table.items() if k not in COMMON_KEYS})
    if o.dbc:
        D.load(o.dbc)


def make_remote_hosts(plan, carrier: str, make_runtime, out_dir: str | Path | None = None):
    """Hosts for `plan.controllers` (in order): `process = true` ones as RemoteHost over
    `carrier`, those with a group name (`process = "name"`) as members of one process per
    group, the others in-process. Returns (hosts, session); the caller calls
    `session.close()` after stopping the hosts (it stops processes and servers)."""
    from .host import InProcessHost
    net = plan.scenario.network
    table = dict(net.zenoh if carrier == "zenoh" else net.can if carrier == "can" else {})
    stem = Path(str(getattr(plan, "source", "") or "run")).stem or "run"
    run_id = table.pop("run_id", None) or f"{stem}-{secrets.token_hex(4)}"
    session = RemoteControllers(carrier, run_id, options=table, timeout=net.timeout,
                                log_dir=Path(out_dir) / "controllers" if out_dir else None,
                                plugin_path=getattr(plan, "plugin_path", ()))
    spawn = None
    if carrier == "can" and getattr(session.carrier, "options", None) is not None \
            and session.carrier.options.interface == "virtual":
        spawn = "thread"                     # python-can's virtual bus lives in one process
    try:
        runtimes = [make_runtime(plan, c) for c in plan.controllers]
        hosts: list = [None] * len(plan.controllers)
        groups: dict[str, list[int]] = {}
        for j, (c, rt) in enumerate(zip(plan.controllers, runtimes)):
            if not c.process:
                hosts[j] = InProcessHost(rt)
            elif isinstance(c.process, str):
                groups.setdefault(c.process, []).append(j)
            else:
                hosts[j] = session.add(**_member_args(c, rt), spawn=spawn)
        for group, members in groups.items():
            grouped = session.add_group(group, [_member_args(plan.controllers[j], runtimes[j])
                                                 for j in members], spawn=spawn)
            for j, h in zip(members, grouped):
                hosts[j] = h
    except BaseException:
        session.close()
        raise
    return hosts, session


def _member_args(c, rt) -> dict:
    """The keyword arguments of RemoteControllers.add for controller plan `c`, runtime `rt`."""
    return dict(name=c.name, plugin=c.plugin, params=c.params, slots=c.slots, context=rt.context,
                sizes=c.sizes, transforms=rt.transforms,
                outputs={p: port.size for p, port in rt.out_ports.items()})
