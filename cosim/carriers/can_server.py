"""A python-can-remote server on 127.0.0.1 that lets processes share virtual CAN buses.

It is python-can-remote's own `RemoteServer` (websocket protocol "can.binary+json.v1")
serving python-can `virtual` buses, with one addition: the URL path names the bus, so
``ws://127.0.0.1:PORT/cosim.run1.c1`` and ``ws://127.0.0.1:PORT/cosim.run1.c2`` are two
separate virtual buses in one server (the CAN carrier's default, one segment per
controller: a frame is copied to one receiver instead of all). Clients are the stock
`can_remote.RemoteBus`. ``--single-channel NAME`` serves one bus whatever the path
(the stock server's behaviour). ``--relay`` runs `Relay` instead: the same websocket
protocol and clients, one thread forwarding each frame's bytes to the other clients of
its bus — several times less work per frame than the threads, message objects and
per-receiver copies of the stock server (see docs/performance.md).

    with can_remote_server() as url:          # the orchestrator starts and stops it
        ...                                   # url == "ws://127.0.0.1:<free port>"

    python -m cosim.carriers.can_server --port 54701     # or by hand
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Iterator
from urllib.parse import unquote

from can_remote import server as _srv
from can_remote.server import RemoteServer, RemoteServerProtocol
from can_remote.websocket import WebSocket, get_accept_key

from ..errors import RunFailure
from .can_wire import frame_length, unmask
from ..supervise import parent_alive, set_parent_death_signal, spawn, stop_process

log = logging.getLogger(__name__)


class _PathHandler(_srv.ClientRequestHandler):
    """ClientRequestHandler whose virtual channel is the URL path."""

    def start_websocket(self):
        channel = self.server.single_channel or unquote(self.path.split("?")[0].strip("/")) or "default"
        self.send_response(101)
        self.send_header("Upgrade", "WebSocket")
        self.send_header("Connection", "Upgrade")
        self.send_header("Sec-WebSocket-Accept", get_accept_key(self.headers["Sec-WebSocket-Key"]))
        protocols = [p.strip() for p in self.headers.get("Sec-WebSocket-Protocol", "can.json.v1").split(",")]
        protocol = "can.binary+json.v1" if "can.binary+json.v1" in protocols else "can.json.v1"
        self.send_header("Sec-WebSocket-Protocol", protocol)
        self.end_headers()
        websocket = WebSocket(None, protocol, sock=self.request)
        try:
            proto = RemoteServerProtocol({"interface": "virtual", "channel": channel,
                                          "receive_own_messages": False}, websocket)
        except Exception as exc:  # noqa: BLE001 - a bad client request: drop that client
            log.warning("client rejected: %s", exc)
            return
        self.server.clients.append(proto)
        try:
            proto.run()
        finally:
            with contextlib.suppress(ValueError):
                self.server.clients.remove(proto)


class PathRemoteServer(RemoteServer):
    """RemoteServer serving one virtual bus per URL path (or one for all: single_channel)."""

    allow_reuse_address = True

    def __init__(self, host: str = "127.0.0.1", port: int = 0, single_channel: str | None = None):
        self.single_channel = single_channel
        super().__init__(host, port)
        self.RequestHandlerClass = _PathHandler


# -- a lean relay speaking the same wire protocol ------------------------------------------

# Bounds of the relay's websocket reader: a CAN message in "can.binary+json.v1" is under
# 100 bytes and a JSON event a few hundred, so these are generous; what exceeds them is a
# broken or hostile client and is closed with status 1009, never buffered.
MAX_FRAME = 1 << 20          # bytes of one frame's payload
MAX_MESSAGE = 1 << 20        # bytes of one message, over all its fragments
_DATA_OPS = (0x1, 0x2)       # text, binary (0x0: continuation)
_CONTROL_OPS = (0x8, 0x9, 0xA)


class _Close(Exception):
    """A client broke the websocket protocol or a limit: close with `code`, `reason`."""

    def __init__(self, code: int, reason: str):
        super().__init__(reason)
        self.code, self.reason = code, reason


class _RelayConn:
    __slots__ = ("sock", "relay", "buf", "out", "ws", "channel", "closed", "frag_op", "frag")

    def __init__(self, sock, relay):
        self.sock, self.relay = sock, relay
        self.buf = bytearray()       # unparsed input: at most one frame + one recv
        self.out = bytearray()
        self.ws = False
        self.channel = None
        self.closed = False
        self.frag_op: int | None = None      # opcode of a fragmented message in progress
        self.frag = bytearray()

    def readable(self) -> None:
        try:
            data = self.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self.relay.drop(self)
            return
        self.buf += data
        if not self.ws:
            self._handshake()
        if self.ws and not self.closed:
            try:
                self._frames()
            except _Close as exc:
                log.warning("relay: closing client on bus %s: %s", self.channel, exc.reason)
                self.write(_ws_frame(0x8, exc.code.to_bytes(2, "big") + exc.reason.encode()[:120]))
                self.relay.drop(self, flush=True)
            finally:
                self.relay.flush()

    def _handshake(self) -> None:
        end = self.buf.find(b"\r\n\r\n")
        if end < 0:
            if len(self.buf) > 65536:
                self.relay.drop(self)
            return
        head = bytes(self.buf[:end]).decode("latin-1").split("\r\n")
        del self.buf[:end + 4]
        try:
            _, path, _ = head[0].split(" ", 2)
            hdr = {k.strip().lower(): v.strip() for k, _, v in (h.partition(":") for h in head[1:])}
            key = hdr["sec-websocket-key"]
        except (ValueError, KeyError):
            self.relay.drop(self)
            return
        protos = [p.strip() for p in hdr.get("sec-websocket-protocol", "").split(",")]
        proto = "can.binary+json.v1" if "can.binary+json.v1" in protos else "can.json.v1"
        self.channel = self.relay.single_channel or unquote(path.split("?")[0].strip("/")) or "default"
        self.write(("HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                    f"Sec-WebSocket-Accept: {get_accept_key(key)}\r\nSec-WebSocket-Protocol: {proto}\r\n"
                    "\r\n").encode())
        self.ws = True
        self.relay.join(self)

    def _frames(self) -> None:
        """Parse every complete frame in `buf` (RFC 6455 §5): client frames are masked, no
        extensions (RSV bits 0), control frames unfragmented and ≤ 125 bytes, fragments of
        one message reassembled (control frames may come in between). Raises _Close."""
        buf = self.buf
        while not self.closed:
            if len(buf) < 2:
                return
            b1, b2 = buf[0], buf[1]
            fin, op = b1 & 0x80, b1 & 0x0F
            if b1 & 0x70:
                raise _Close(1002, "reserved bits set (no extension was negotiated)")
            if op not in _DATA_OPS + _CONTROL_OPS + (0x0,):
                raise _Close(1002, f"unknown opcode {op:#x}")
            if not b2 & 0x80:
                raise _Close(1002, "an unmasked frame from a client")
            length = frame_length(buf)
            if length is None:
                return
            n, pos = length
            if op in _CONTROL_OPS and (n > 125 or not fin):
                raise _Close(1002, "a control frame longer than 125 bytes or fragmented")
            if n > MAX_FRAME:                   # refused before any of it is buffered
                raise _Close(1009, f"a frame of {n} bytes exceeds the relay's limit of {MAX_FRAME}")
            need = pos + 4 + n
            if len(buf) < need:
                return
            payload = unmask(buf[pos + 4:need], bytes(buf[pos:pos + 4]))
            del buf[:need]
            if op in _CONTROL_OPS:
                self._control(op, payload)
                continue
            if op == 0x0:
                if self.frag_op is None:
                    raise _Close(1002, "a continuation frame outside a fragmented message")
                if len(self.frag) + n > MAX_MESSAGE:
                    raise _Close(1009, f"a message of more than {MAX_MESSAGE} bytes exceeds "
                                       "the relay's limit")
                self.frag += payload
                if fin:
                    op, payload = self.frag_op, bytes(self.frag)
                    self.frag_op, self.frag = None, bytearray()
                    self._message(op, payload)
                continue
            if self.frag_op is not None:
                raise _Close(1002, "a new message inside a fragmented one")
            if fin:
                self._message(op, payload)
            else:
                self.frag_op, self.frag = op, bytearray(payload)

    def _control(self, op: int, payload: bytes) -> None:
        if op == 0x8:
            self.write(_ws_frame(0x8, payload[:2]))
            self.relay.drop(self, flush=True)
        elif op == 0x9:
            self.write(_ws_frame(0xA, payload))

    def _message(self, op: int, payload: bytes) -> None:
        if op == 0x2:
            if payload[:1] == b"\x01":              # a CAN message: to every other client
                self.relay.forward(self, _ws_frame(0x2, payload))
        else:
            self._text(payload)

    def _text(self, payload: bytes) -> None:
        import json
        try:
            ev = json.loads(payload)
        except ValueError:
            return
        if isinstance(ev, dict) and ev.get("type") == "bus_request":
            self.write(_ws_frame(0x1, json.dumps({"type": "bus_response", "payload": {
                "channel_info": f"cosim relay, virtual bus {self.channel}"}}).encode()))
        # periodic tasks and JSON-encoded messages are not supported by the relay

    def write(self, data: bytes) -> None:
        if self.closed:
            return
        if not self.out:
            try:
                sent = self.sock.send(data)
            except (BlockingIOError, InterruptedError):
                sent = 0
            except OSError:
                self.relay.drop(self)
                return
            if sent == len(data):
                return
            data = data[sent:]
            self.relay.want_write(self, True)
        self.out += data
        if len(self.out) > (64 << 20):           # a client that does not read: drop it
            self.relay.drop(self)

    def writable(self) -> None:
        try:
            sent = self.sock.send(self.out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self.relay.drop(self)
            return
        del self.out[:sent]
        if not self.out:
            self.relay.want_write(self, False)


def _ws_frame(opcode: int, payload: bytes) -> bytes:
    n = len(payload)
    if n <= 125:
        head = bytes((0x80 | opcode, n))
    elif n <= 0xFFFF:
        head = bytes((0x80 | opcode, 126)) + n.to_bytes(2, "big")
    else:
        head = bytes((0x80 | opcode, 127)) + n.to_bytes(8, "big")
    return head + payload


class Relay:
    """One thread, one selector: websocket clients in the python-can-remote protocol
    (`can.binary+json.v1`), each binary CAN message forwarded as-is to the other clients
    of its bus (the URL path) — no per-message Python objects, copies or thread hand-overs.
    A drop-in for `PathRemoteServer` for the lockstep's traffic (no periodic tasks, no web
    page)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0, single_channel: str | None = None):
        import selectors
        self.single_channel = single_channel
        self.sel = selectors.DefaultSelector()
        self.lsock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.lsock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.lsock.bind((host, port))
        self.lsock.listen(128)
        self.lsock.setblocking(False)
        self.sel.register(self.lsock, selectors.EVENT_READ, None)
        self.channels: dict[str, list[_RelayConn]] = {}
        self._pending: dict[_RelayConn, list[bytes]] = {}
        self._stop = False
        self._stopped = threading.Event()
        self._stopped.set()

    @property
    def port(self) -> int:
        return self.lsock.getsockname()[1]

    def join(self, c: _RelayConn) -> None:
        self.channels.setdefault(c.channel, []).append(c)

    def forward(self, src: _RelayConn, frame: bytes) -> None:
        """Queue `frame` for the other clients of src's bus; `flush` writes the queues."""
        for c in self.channels.get(src.channel, ()):
            if c is not src:
                q = self._pending.get(c)
                if q is None:
                    self._pending[c] = [frame]
                else:
                    q.append(frame)

    def flush(self) -> None:
        """Write what `forward` queued while one read was parsed: the frames a client sent
        back to back leave in one send per receiver (one wake-up of it, not one a frame)."""
        pending, self._pending = self._pending, {}
        for c, frames in pending.items():
            c.write(b"".join(frames))

    def want_write(self, c: _RelayConn, on: bool) -> None:
        import selectors
        if not c.closed:
            self.sel.modify(c.sock, selectors.EVENT_READ | (selectors.EVENT_WRITE if on else 0), c)

    def drop(self, c: _RelayConn, flush: bool = False) -> None:
        if c.closed:
            return
        c.closed = True
        if c.channel in self.channels and c in self.channels[c.channel]:
            self.channels[c.channel].remove(c)
        try:
            self.sel.unregister(c.sock)
        except (KeyError, ValueError):
            pass
        try:
            if flush and c.out:
                c.sock.setblocking(True)
                c.sock.settimeout(0.5)
                c.sock.sendall(c.out)
            c.sock.close()
        except OSError:
            pass

    def shutdown(self, timeout: float = 5.0) -> None:
        """Ask `serve_forever` (in another thread) to return; wait for it at most `timeout` s."""
        self._stop = True
        self._stopped.wait(timeout)

    def serve_forever(self, poll_interval: float = 0.2) -> None:
        self._stopped.clear()
        try:
            self._serve(poll_interval)
        finally:
            self._stopped.set()

    def _serve(self, poll_interval: float) -> None:
        import selectors
        while not self._stop:
            for key, mask in self.sel.select(poll_interval):
                if key.data is None:
                    try:
                        sock, _ = self.lsock.accept()
                    except OSError:
                        continue
                    sock.setblocking(False)
                    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                    self.sel.register(sock, selectors.EVENT_READ, _RelayConn(sock, self))
                    continue
                c = key.data
                if mask & selectors.EVENT_READ:
                    c.readable()
                if mask & selectors.EVENT_WRITE and not c.closed:
                    c.writable()

    def server_close(self) -> None:
        self._stop = True
        for chans in list(self.channels.values()):
            for c in list(chans):
                self.drop(c)
        self.sel.close()
        self.lsock.close()


def _free_port(host: str) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def _wait_port(host: str, port: int, proc: subprocess.Popen, timeout: float) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise RunFailure(f"the python-can-remote server exited at start (code {proc.returncode})")
        with socket.socket() as s:
            s.settimeout(0.2)
            try:
                s.connect((host, port))
                return
            except OSError:
                time.sleep(0.05)
    raise RunFailure(f"the python-can-remote server did not listen on {host}:{port} within {timeout:g} s")


class CanRemoteServer:
    """A server process (python -m cosim.carriers.can_server) supervised by this process."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0, single_channel: str | None = None,
                 log_path: str | Path | None = None, relay: bool = False):
        self.host = host
        self.port = port or _free_port(host)
        self.single_channel = single_channel
        self.log_path = log_path
        self.relay = relay
        self.proc: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def start(self, timeout: float = 15.0) -> "CanRemoteServer":
        argv = [sys.executable, "-m", "cosim.carriers.can_server", "--host", self.host,
                "--port", str(self.port), "--parent-pid", str(os.getpid())]
        if self.single_channel:
            argv += ["--single-channel", self.single_channel]
        if self.relay:
            argv += ["--relay"]
        self.proc = spawn(argv, log_path=self.log_path)
        try:
            _wait_port(self.host, self.port, self.proc, timeout)
        except BaseException:
            self.stop()
            raise
        return self

    def stop(self) -> None:
        p, self.proc = self.proc, None
        if p is not None:
            stop_process(p, grace=3.0)

    def __enter__(self) -> "CanRemoteServer":
        return self.start() if self.proc is None else self

    def __exit__(self, *exc) -> None:
        self.stop()


@contextlib.contextmanager
def can_remote_server(host: str = "127.0.0.1", port: int = 0, single_channel: str | None = None,
                      log_path: str | Path | None = None, relay: bool = False) -> Iterator[str]:
    """Start a python-can-remote server process on `host` (loopback), yield its ws:// URL, stop it.
    `relay=True`: the lean relay (same wire protocol, much less work per frame)."""
    srv = CanRemoteServer(host, port, single_channel, log_path, relay).start()
    try:
        yield srv.url
    finally:
        srv.stop()


def _watch_parent(parent: int) -> None:
    while parent_alive(parent):
        time.sleep(0.5)
    os._exit(0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cosim.carriers.can_server",
                                 description="python-can-remote server with one virtual CAN bus per URL path")
    ap.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    ap.add_argument("--port", type=int, default=54701)
    ap.add_argument("--single-channel", metavar="NAME", help="serve one virtual bus for every path")
    ap.add_argument("--relay", action="store_true",
                    help="the lean single-threaded relay instead of python-can-remote's RemoteServer")
    ap.add_argument("--parent-pid", type=int, help=argparse.SUPPRESS)
    ap.add_argument("-v", "--verbose", action="store_true")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if a.verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(message)s")
    if a.parent_pid:
        if not set_parent_death_signal(a.parent_pid):
            return 0
        threading.Thread(target=_watch_parent, args=(a.parent_pid,), daemon=True).start()
    srv = Relay(a.host, a.port, a.single_channel) if a.relay else PathRemoteServer(a.host, a.port, a.single_channel)
    try:
        srv.serve_forever(poll_interval=0.2)
    except KeyboardInterrupt:
        pass
    finally:
        srv.server_close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
