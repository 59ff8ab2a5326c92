"""The controller side of a remote run: serve one plug-in over a carrier until STOP.

`serve_controller(carrier, run_id, name)` opens the carrier (retrying while the
orchestrator, a Zenoh router or a CAN server is not up yet), says HELLO until the
orchestrator answers with CONFIG (or refuses it: the name was claimed by another process,
or the run accepts only authenticated controllers — EXIT_CLAIMED) — the plug-in spec, parameters, slots, context, port
sizes and transforms, i.e. everything to build the very same `ControllerRuntime` the
in-process host would build — builds the runtime and runs its setup (READY, or ERROR
with the failure), then answers every TICK with OUTPUT (or ERROR) until STOP, tears the
plug-in down and says DONE.

It leaves on its own when the orchestrator vanishes: its parent process died (when
started with a parent pid), the carrier reports the orchestrator gone (Zenoh
liveliness, a closed CAN server connection), or nothing was heard for the idle timeout
(the master sends heartbeats). A watchdog thread enforces this even while the plug-in
hangs. Plug-ins are looked up in the `plugin_path` folders (the command line's first,
then the orchestrator's from CONFIG), then on sys.path (cosim.controller).
"""

from __future__ import annotations

import importlib
import os
import secrets
import socket
import sys
import threading
import time
from typing import Sequence

import numpy as np

from .carriers.base import ControllerCarrier
from .controller import Context, load_controller_class
from .errors import CosimError, RunFailure, traceback_text
from .protocol import MASTER_ID, VERSION, Kind, Message, OutputLayout, Timeouts, newer, same
from .runtime import ControllerRuntime, Delivery, Slot
from .supervise import (EXIT_CLAIMED, EXIT_FAILED, EXIT_NO_MASTER, EXIT_OK, EXIT_ORPHANED, POLL,
                        parent_alive)

class _Watchdog:
    """Ends the process when the orchestrator is gone, even if the plug-in hangs."""

    def __init__(self, carrier: ControllerCarrier, parent_pid: int | None, in_thread: bool):
        self.carrier = carrier
        self.parent_pid = parent_pid
        self.in_thread = in_thread
        self.idle: float | None = None        # set once configured
        self.last_heard = time.monotonic()
        self.reason: str | None = None
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True, name="cosim-watchdog")

    def start(self):
        self._t.start()
        return self

    def heard(self) -> None:
        self.last_heard = time.monotonic()

    def check(self) -> str | None:
        if self.parent_pid is not None and not parent_alive(self.parent_pid):
            return f"its parent process {self.parent_pid} died"
        gone = self.carrier.master_gone()
        if gone:
            return gone
        if self.idle is not None:
            heard = max(self.last_heard, getattr(self.carrier, "last_heard", 0.0))
            if time.monotonic() - heard > self.idle:
                return f"nothing heard from the orchestrator for {self.idle:g} s"
        return None

    def _run(self) -> None:
        while not self._stop.wait(POLL):
            r = self.check()
            if r and self.reason is None:
                self.reason = r
                if self.in_thread:
                    return
                # give the main loop a moment to leave cleanly, then leave regardless
                if not self._stop.wait(2.0):
                    log(f"leaving: {r}")
                    os._exit(EXIT_ORPHANED)

    def stop(self) -> None:
        self._stop.set()


def log(text: str) -> None:
    try:
        sys.stderr.write(f"cosim controller: {text}\n")
        sys.stderr.flush()
    except Exception:  # noqa: BLE001
        pass


def _unheard(carrier: ControllerCarrier) -> str:
    """Why a controller may have heard no orchestrator: messages it could not authenticate."""
    bad = carrier.counters.extra.get("unauthenticated", 0)
    notes = getattr(carrier, "notes", [])
    if not bad:
        return ""
    text = (f"; {bad} message(s) from the run's key space did not authenticate with this key "
            "(is --key-file the run's key?)")
    if notes:
        text += f"; an unauthenticated refusal said: {notes[-1]}"
    return text


def _failure_info(exc: BaseException, name: str) -> dict:
    """The ERROR message's info: RunFailure's fields, with the plug-in's traceback if any."""
    if isinstance(exc, RunFailure):
        d = exc.as_dict()
        d["component"] = d.get("component") or name
        return d
    d = {"message": f"controller {name!r}: {type(exc).__name__}: {exc}", "component": name,
         "variable": None, "time": None}
    if exc.__cause__ is not None:            # e.g. the plug-in's module raised on import
        d["traceback"] = traceback_text(exc.__cause__)
    return d


def _build_runtime(config: dict, plugin_path: Sequence[str] = ()) -> ControllerRuntime:
    name = config["name"]
    search = [*plugin_path, *config.get("plugin_path", ())]
    cls = load_controller_class(config["plugin"], where=f"controller {name!r} plugin", search=search)
    slots = [Slot(port=s["port"], size=int(s["size"]), source=s["source"],
                  weight=float(s.get("weight", 1.0)), meta=s.get("meta") or {},
                  kind=s.get("kind", "real"))
             for s in config["slots"]]
    context = Context(**config["context"])
    transforms = []
    for spec in config.get("transforms", []):
        module, _, attr = spec["factory"].partition(":")
        factory = importlib.import_module(module)
        for part in attr.split("."):
            factory = getattr(factory, part)
        transforms.append(factory(**spec.get("kwargs", {})))
    return ControllerRuntime(name, cls, config["params"], slots, context, transforms,
                             config.get("sizes") or {})


class MemberFailed(Exception):
    """A controller of a process group failed: `member` names it, `error` is its exception."""

    def __init__(self, member: str, error: BaseException):
        super().__init__(str(error))
        self.member = member
        self.error = error


class GroupRuntime:
    """The controllers of one process group, stepped one after another in one process.

    A TICK's slots are the members' slots concatenated (in CONFIG order), the OUTPUT their
    outputs concatenated; each member is the very ControllerRuntime a process of its own (or
    the in-process host) would build, so the results do not depend on the grouping. A
    member's fault is raised as MemberFailed naming it."""

    def __init__(self, config: dict, plugin_path: Sequence[str] = ()):
        self.members: list[tuple[str, ControllerRuntime, OutputLayout, int, int]] = []
        self.total = 0
        s0 = 0
        for m in config["group"]:
            name = m["name"]
            layout = OutputLayout(m["outputs"])
            ns = len(m["slot_sizes"])
            try:
                rt = _build_runtime({**m, "plugin_path": config.get("plugin_path", ())}, plugin_path)
            except Exception as exc:  # noqa: BLE001 - a plug-in that does not load
                raise MemberFailed(name, exc) from exc
            self.members.append((name, rt, layout, s0, s0 + ns))
            s0 += ns
            self.total += layout.total
        self.out_ports = {f"{name}.{p}": port for name, rt, *_ in self.members
                          for p, port in rt.out_ports.items()}

    def setup(self) -> None:
        for name, rt, *_ in self.members:
            try:
                rt.setup()
            except Exception as exc:  # noqa: BLE001
                raise MemberFailed(name, exc) from exc

    def step_flat(self, t: float, delivery) -> np.ndarray:
        out = np.empty(self.total)
        o = 0
        values, active = delivery.values, delivery.active
        for name, rt, layout, a, b in self.members:
            try:
                vec = layout.flatten(rt.step(t, Delivery(values=values[a:b], active=active[a:b])))
            except Exception as exc:  # noqa: BLE001
                raise MemberFailed(name, exc) from exc
            out[o:o + layout.total] = vec
            o += layout.total
        return out

    def teardown(self) -> None:
        for _, rt, *_ in self.members:
            rt.teardown()                  # never raises (ControllerRuntime.teardown)


def _single(runtime: ControllerRuntime, layout: OutputLayout):
    """The step of a process that serves one controller: its outputs as one flat vector."""
    def step_flat(t: float, delivery) -> np.ndarray:
        return layout.flatten(runtime.step(t, delivery))
    return step_flat


class _TickServer:
    """Checks and serves the master's messages after the handshake.

    `handle(msg)` returns True for STOP (the caller tears down and answers DONE). Carriers
    with a receive thread call it right there (no hand-over to another thread per tick)."""

    def __init__(self, carrier, runtime, step_flat, name, session, failed, dog):
        self.carrier = carrier
        self.runtime = runtime
        self.step_flat = step_flat
        self.name = name
        self.session = session
        self.failed = failed
        self.dog = dog
        self.last_seq = 0
        self.smask = carrier.session_mask
        self.qmask = carrier.seq_mask
        self.lock = threading.Lock()

    def handle(self, msg: Message) -> bool:
        c = self.carrier
        if msg.sender != MASTER_ID:
            c.counters.unknown_sender += 1
            return False
        kind = msg.kind
        if kind == Kind.CONFIG:                  # a repeated answer to an early HELLO
            return False
        if not same(msg.session, self.session, self.smask):
            c.counters.wrong_session += 1
            return False
        self.dog.last_heard = time.monotonic()
        if kind == Kind.HEARTBEAT:
            return False
        with self.lock:
            if not newer(msg.seq, self.last_seq, self.qmask):
                c.counters.out_of_order += 1
                return False
            self.last_seq = msg.seq
            if kind == Kind.TICK:
                self._tick(msg)
                return False
            if kind == Kind.STOP:
                return True
            c.counters.unexpected += 1
            return False

    def _tick(self, msg: Message) -> None:
        c, name = self.carrier, self.name
        if self.failed or self.runtime is None:
            what = "process group" if isinstance(self.runtime, GroupRuntime) else "controller"
            c.send_error(msg.seq, {"message": f"{what} {name!r} failed earlier", "component": name})
            return
        try:
            vec = self.step_flat(msg.t, msg.delivery)
        except Exception as exc:  # noqa: BLE001 - RunFailure or a layout mismatch
            self.failed = True
            if isinstance(exc, MemberFailed):      # a controller of a group: name that one
                name, exc = exc.member, exc.error
            info = _failure_info(exc, name)
            if not isinstance(exc, RunFailure):
                info["message"] = (f"controller {name!r} at t = {msg.t:g} s: its outputs do not "
                                   f"match the configured layout: {exc}")
                info["time"] = msg.t
            c.send_error(msg.seq, info)
            return
        c.send_output(msg.seq, msg.tick, msg.t, vec)


def serve_controller(carrier: ControllerCarrier, run_id: str, name: str, *,
                     connect_timeout: float = 60.0, idle_timeout: float | None = None,
                     parent_pid: int | None = None, in_thread: bool = False,
                     plugin_path: Sequence[str] = ()) -> int:
    """Serve one controller over `carrier` until STOP; returns an exit code (EXIT_*).

    `plugin_path`: folders searched for a `module:Class` plug-in before those in CONFIG."""
    give_up = time.monotonic() + connect_timeout
    while True:                     # a Zenoh router or CAN server may come up after us
        try:
            carrier.open(run_id, name)
            break
        except CosimError:
            raise
        except Exception as exc:  # noqa: BLE001 - not reachable (yet)
            carrier.close()
            if time.monotonic() + 0.5 >= give_up or (parent_pid is not None and not parent_alive(parent_pid)):
                log(f"cannot reach the orchestrator over {carrier.kind}: {type(exc).__name__}: {exc}")
                return EXIT_NO_MASTER
            time.sleep(0.5)
    dog = _Watchdog(carrier, parent_pid, in_thread).start()
    runtime: ControllerRuntime | None = None
    try:
        # ---- handshake --------------------------------------------------------------------
        instance = secrets.randbits(63) or 1
        hello = {"name": name, "instance": instance, "pid": os.getpid(), "protocol": VERSION,
                 "host": socket.gethostname(), "python": sys.version.split()[0]}
        deadline = time.monotonic() + connect_timeout
        next_hello, period = 0.0, 0.2
        config = None
        while config is None:
            now = time.monotonic()
            if dog.reason or (r := dog.check()):
                log(f"leaving before the handshake: {dog.reason or r}")
                return EXIT_ORPHANED
            if now >= deadline:
                log(f"no orchestrator answered within {connect_timeout:g} s (run {run_id!r})"
                    + _unheard(carrier))
                return EXIT_NO_MASTER
            if now >= next_hello:
                try:
                    carrier.send_hello(hello)
                except Exception as exc:  # noqa: BLE001 - e.g. a CAN bus not up yet
                    log(f"hello failed: {exc}")
                next_hello, period = now + period, min(period * 1.5, 2.0)
            msg = carrier.recv(min(0.1, max(deadline - now, 0.001)))
            if msg is None:
                continue
            if msg.kind == Kind.CONFIG and msg.info and msg.info.get("instance") == instance:
                if msg.info.get("rejected"):
                    log(f"refused by the orchestrator: {msg.info['rejected']}")
                    return EXIT_CLAIMED
                config = msg.info
            elif msg.kind not in (Kind.HEARTBEAT, Kind.CONFIG):
                carrier.counters.unexpected += 1
        dog.heard()
        session = int(config["session"])
        timeouts = Timeouts(**config.get("timeouts", {}))
        dog.idle = idle_timeout if idle_timeout is not None else timeouts.idle
        carrier.configure(config)
        failed = False
        step_flat = None
        try:
            if "group" in config:
                runtime = GroupRuntime(config, plugin_path)
                step_flat = runtime.step_flat
            else:
                runtime = _build_runtime(config, plugin_path)
                step_flat = _single(runtime, OutputLayout(config["outputs"]))
            runtime.setup()
        except (CosimError, Exception) as exc:  # noqa: BLE001 - reported to the orchestrator
            runtime = None
            failed = True
            who = name
            if isinstance(exc, MemberFailed):
                who, exc = exc.member, exc.error
            carrier.send_error(0, _failure_info(exc, who))
        else:
            carrier.send_ready({"pid": os.getpid(), "outputs": [[p, port.size] for p, port in
                                                                runtime.out_ports.items()]})
        # ---- ticks -------------------------------------------------------------------------
        server = _TickServer(carrier, runtime, step_flat, name, session, failed, dog)
        inline = getattr(carrier, "set_tick_handler", None)
        if inline is not None:
            inline(server.handle)            # ticks are served on the carrier's receive thread
        while True:
            msg = carrier.recv(POLL)
            if msg is None:
                if dog.reason or (r := dog.check()):
                    log(f"leaving: {dog.reason or r}")
                    return EXIT_ORPHANED
                continue
            if server.handle(msg):
                if inline is not None:
                    inline(None)
                runtime, server.runtime = server.runtime, None
                if runtime is not None:
                    runtime.teardown()
                    runtime = None
                carrier.send_done(msg.seq, {"rejected": carrier.counters.as_dict()})
                time.sleep(0.05)                 # let the last message leave before closing
                return EXIT_FAILED if server.failed else EXIT_OK
    finally:
        dog.stop()
        if runtime is not None:
            runtime.teardown()
        carrier.close()

