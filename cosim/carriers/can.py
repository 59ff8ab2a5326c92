"""CAN carrier: the lockstep messages as CAN frames laid out by a DBC.

Buses (``network.can.interface``):

* ``remote`` (default) — python-can-remote: every process is a `can_remote.RemoteBus`
  client of a server on 127.0.0.1 that the orchestrator starts and stops
  (cosim.carriers.can_server); ``segments = "per_controller"`` (default) gives each
  controller its own virtual bus segment in that server, ``"shared"`` one bus for all.
  ``server = "ws://…"`` uses a server someone else runs (then one shared bus).
* ``virtual`` — python-can's in-process virtual bus: the orchestrator and controllers
  served from threads of the same process (`spawn="thread"`).
* ``socketcan`` — a real (or vcan) SocketCAN channel, ``channel = "can0"``.

Frames per tick and controller (see cosim.dbc for the signal layout): the data frames of
the tick message (time, input values, slot flags when some are absent or inactive), then
its commit frame (session, sequence number, number of data frames, CRC-16 over their
payloads); the answer the same way with the outputs. A receiver buffers data frames by
ID and checks them against the commit; a mismatch (a foreign or corrupt frame) is
counted and answered with a NACK frame, upon which the sender repeats its message (up to
`MAX_RESENDS` times). The handshake (HELLO/CONFIG/READY/ERROR/STOP/DONE, JSON) travels
segmented in classic 8-byte frames on 29-bit IDs ``0x1E000000 | channel << 16 | node``,
node = CRC-16 of the controller name. Frames with an ID the run does not use, error
frames, and frames of a known ID with the wrong length are counted, never delivered.

Per frame the hot path is cosim's own: payloads packed by a codec compiled from the DBC
(`can_codec`; cantools reads, writes and checks the DBC), and on python-can-remote buses
a tick's frames written in one websocket write and read in one (`can_wire`).
"""

from __future__ import annotations

import binascii
import errno
import hmac
import json
import select
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from .. import dbc as D
from ..auth import TAG_SIZE
from ..errors import BadInput
from ..protocol import MASTER_ID, Counters, Kind, Message
from ..runtime import Delivery
from .can_codec import FrameCodec
from .can_wire import RemoteWire, WebsocketClosed, remote_head
from .base import ControllerCarrier, MasterCarrier, PeerInfo, key_chunk, reject_unknown, release

MAX_RESENDS = 3
FLAG_MASK = 0x01           # commit flags: slot-flag frames were sent


def node_of(name: str) -> int:
    """The 16-bit node number of a controller (its control frame IDs): CRC-16 of the name."""
    return binascii.crc_hqx(name.encode("utf-8"), 0xFFFF) or 1


_MAC_HEAD = struct.Struct("<HHB")       # session16, seq16, flags: what a commit frame carries


def _crc(payloads) -> int:
    return binascii.crc_hqx(b"".join(payloads), 0xFFFF)


# =========================================================================================
# options
# =========================================================================================

@dataclass
class CanOptions:
    interface: str = "remote"
    server: str | None = None
    channel: str | None = None
    segments: str = "per_controller"
    fd: bool = False
    brs: bool = True
    encoding: D.Encoding = field(default_factory=D.Encoding)
    dbc: str | None = None
    base_id: int = 0x100
    extended_ids: bool = False
    extra: dict = field(default_factory=dict)
    server_impl: str = "python-can-remote"

    KNOWN = ("interface", "server", "server_impl", "channel", "segments", "fd", "brs", "encoding", "bits",
             "scale", "offset", "dbc", "base_id", "extended_ids", "connect_timeout",
             "setup_timeout", "idle_timeout", "heartbeat", "stop_timeout", "run_id", "spawn")

    @classmethod
    def from_table(cls, table: dict | None, where: str = "network.can") -> "CanOptions":
        t = dict(table or {})
        reject_unknown(t, cls.KNOWN, where)
        iface = t.get("interface", "remote")
        if iface not in ("remote", "virtual", "socketcan"):
            raise BadInput(f"{where}.interface = {iface!r}: use \"remote\" (python-can-remote on "
                           "127.0.0.1, default), \"virtual\" (one process) or \"socketcan\"")
        seg = t.get("segments", "per_controller")
        if seg not in ("per_controller", "shared"):
            raise BadInput(f"{where}.segments = {seg!r}: \"per_controller\" or \"shared\"")
        if iface != "remote" or t.get("server"):
            seg = "shared"
        if iface == "socketcan" and not t.get("channel"):
            raise BadInput(f"{where}.interface = \"socketcan\" needs {where}.channel, e.g. \"can0\"")
        server = t.get("server")
        if server is not None and not (isinstance(server, str) and "://" in server):
            raise BadInput(f"{where}.server = {server!r}: a URL such as \"ws://127.0.0.1:54701\"")
        for b in ("fd", "brs", "extended_ids"):
            if b in t and not isinstance(t[b], bool):
                raise BadInput(f"{where}.{b} = {t[b]!r}: true or false")
        base = t.get("base_id", 0x100)
        if not (isinstance(base, int) and 0 <= base <= 0x1FFFFFFF):
            raise BadInput(f"{where}.base_id = {base!r}: a CAN identifier")
        extra = {k: t[k] for k in ("connect_timeout", "setup_timeout", "idle_timeout",
                                   "heartbeat", "stop_timeout") if k in t}
        impl = t.get("server_impl", "python-can-remote")
        if impl not in ("python-can-remote", "relay"):
            raise BadInput(f"{where}.server_impl = {impl!r}: \"python-can-remote\" (its RemoteServer, "
                           "default) or \"relay\" (the same protocol, a lean single-threaded relay)")
        return cls(iface, server, t.get("channel"), seg, bool(t.get("fd", False)),
                   bool(t.get("brs", True)), D.Encoding.from_table(t, where), t.get("dbc"),
                   base, bool(t.get("extended_ids", False)), extra, impl)


# =========================================================================================
# frame codecs
# =========================================================================================

class Corrupt(Exception):
    pass


class Frame:
    """A lockstep frame: its message's wire constants (`FrameSpec`) and a payload."""

    __slots__ = ("spec", "data")

    def __init__(self, spec: "FrameSpec", data: bytes):
        self.spec, self.data = spec, data

    arbitration_id = property(lambda self: self.spec.arbitration_id)
    is_extended_id = property(lambda self: self.spec.is_extended_id)
    is_fd = property(lambda self: self.spec.is_fd)
    bitrate_switch = property(lambda self: self.spec.bitrate_switch)

    def message(self) -> can.Message:
        s = self.spec
        return can.Message(arbitration_id=s.arbitration_id, is_extended_id=s.is_extended_id,
                           is_fd=s.is_fd, bitrate_switch=s.bitrate_switch, data=self.data,
                           check=False)


class FrameSpec:
    """What every frame of one DBC message shares on the wire."""

    __slots__ = ("arbitration_id", "is_extended_id", "is_fd", "bitrate_switch", "remote_head")

    def __init__(self, m, brs: bool):
        self.arbitration_id, self.is_extended_id = m.frame_id, m.is_extended_frame
        self.is_fd, self.bitrate_switch = m.is_fd, m.is_fd and brs
        self.remote_head = remote_head(m.frame_id, m.is_extended_frame, m.is_fd,
                                       m.is_fd and brs, m.length)


# The commit header's raw values sit in front of the values in one source vector per
# message: a signal's source is an index into (session, seq, flags, frames, crc, 0, *values).
_H_SESSION, _H_SEQ, _H_FLAGS, _H_FRAMES, _H_CRC, _ZERO = range(6)
_SRC0 = 6


class _Dir:
    """One direction of one controller's lockstep message: values ⇄ frames via the DBC.

    Each message's layout is compiled once into a FrameCodec and a list of source indices,
    so a frame costs one struct pack or unpack (see cosim.carriers.can_codec)."""

    def __init__(self, db, cs: D.ControllerSignals, down: bool, brs: bool):
        self.down = down
        self.brs = brs
        self.commit = db.get_message_by_name(cs.down_commit if down else cs.up_commit)
        pre = self.commit.name
        header = {f"{pre}_session": _H_SESSION, f"{pre}_seq": _H_SEQ, f"{pre}_flags": _H_FLAGS,
                  f"{pre}_frames": _H_FRAMES, f"{pre}_crc": _H_CRC}
        if down:
            names = [cs.time_signal] + [n for g in cs.input_signals() for n in g]
        else:
            names = [n for g in cs.output_signals() for n in g]
        self.names = names
        self.nvals = len(names)
        index = {n: i for i, n in enumerate(names)}
        flag_index: dict[str, tuple[int, int]] = {}
        if down:
            for j in range(len(cs.slot_sizes)):
                flag_index[f"{cs.c}__p{j}"] = (j, 0)
                flag_index[f"{cs.c}__a{j}"] = (j, 1)
        self.nslots = len(cs.slot_sizes) if down else 0
        data, masks = [], []
        for m in db.messages:
            if m is self.commit:
                continue
            sig = {s.name for s in m.signals}
            if sig & flag_index.keys():
                masks.append(m)
            elif sig & index.keys():
                data.append(m)
        data.sort(key=lambda m: (m.frame_id, m.name))
        masks.sort(key=lambda m: (m.frame_id, m.name))
        self.data, self.masks = data, masks
        covered = {s.name for m in data + [self.commit] for s in m.signals}
        lost = [n for n in names if n not in covered]
        if lost:
            raise BadInput(f"CAN DBC: signals {lost[:5]} of controller {cs.name!r} are in no frame")
        # saturation of bounded integer signals (scaled encodings) before they are packed
        self.clamps = [(index[s.name], s.minimum, s.maximum) for m in data + [self.commit]
                       for s in m.signals if s.name in index and not s.is_float
                       and s.minimum is not None and s.maximum is not None]

        # signals of the frames that carry none of our values are sent as 0 (saturated)
        self.consts: list[float] = []
        bounded = {s.name: (s.minimum, s.maximum) for m in data + [self.commit] for s in m.signals
                   if not s.is_float and s.minimum is not None and s.maximum is not None}

        def source(name):
            if name in header:
                return header[name]
            if name in index:
                return _SRC0 + index[name]
            if name in bounded:
                lo, hi = bounded[name]
                self.consts.append(lo if 0.0 < lo else hi if 0.0 > hi else 0.0)
                return _SRC0 + self.nvals + len(self.consts) - 1
            return _ZERO

        def compiled(m):
            codec = FrameCodec(m)
            return FrameSpec(m, brs), codec, [source(n) for n in codec.names]
        self.data_plan = [compiled(m) for m in data]
        self.commit_plan = compiled(self.commit)
        self.mask_plan = []
        for m in masks:
            codec = FrameCodec(m)
            self.mask_plan.append((FrameSpec(m, brs), codec, [flag_index.get(n) for n in codec.names]))
        self.expected_all = [(m.frame_id, m.is_extended_frame) for m in data]
        self.expected_masks = [(m.frame_id, m.is_extended_frame) for m in masks]
        self.msg_by_key = {(m.frame_id, m.is_extended_frame): m for m in data + masks + [self.commit]}
        self.lengths = {k: m.length for k, m in self.msg_by_key.items()}
        self.commit_key = (self.commit.frame_id, self.commit.is_extended_frame)
        self._keys = {False: self.expected_all, True: self.expected_all + self.expected_masks}
        self._buf: dict = {}
        self._count = 0
        self.auth = None                  # set: the commit's check is a truncated HMAC
        self._mac_prefix = (b"down" if down else b"up") + cs.node.to_bytes(2, "little")

    def check(self, session: int, seq: int, fl: int, payloads) -> int:
        """The commit frame's 16-bit check: CRC-16/CCITT of the payloads, or, in an
        authenticated run, the first 16 bits of the HMAC-SHA256 over direction, node,
        session, sequence number, flags and payloads (what fits in a classic frame)."""
        if self.auth is None:
            return _crc(payloads)
        head = self._mac_prefix + _MAC_HEAD.pack(session & 0xFFFF, seq & 0xFFFF, fl)
        return int.from_bytes(self.auth.tag(head + b"".join(payloads))[:2], "little")

    # -- sender ------------------------------------------------------------------------
    def encode(self, session: int, seq: int, values, flags: list[tuple[bool, bool]] | None) -> list[Frame]:
        src = [0, 0, 0, 0, 0, 0.0]
        src.extend(values.tolist() if isinstance(values, np.ndarray) else values)
        src.extend(self.consts)
        for i, lo, hi in self.clamps:
            v = src[_SRC0 + i]
            src[_SRC0 + i] = lo if v < lo else hi if v > hi else v
        frames, payloads = [], []
        for spec, codec, at in self.data_plan:
            p = codec.encode([src[k] for k in at])
            frames.append(Frame(spec, p))
            payloads.append(p)
        fl = 0
        if flags is not None:
            fl |= FLAG_MASK
            for spec, codec, at in self.mask_plan:
                p = codec.encode([0 if ja is None else int(flags[ja[0]][ja[1]]) for ja in at])
                frames.append(Frame(spec, p))
                payloads.append(p)
        src[_H_SESSION], src[_H_SEQ], src[_H_FLAGS] = session & 0xFFFF, seq & 0xFFFF, fl
        src[_H_FRAMES], src[_H_CRC] = len(payloads), self.check(session, seq, fl, payloads)
        spec, codec, at = self.commit_plan
        frames.append(Frame(spec, codec.encode([src[k] for k in at])))
        return frames

    # -- receiver ----------------------------------------------------------------------
    def feed(self, key, data: bytes) -> None:
        self._buf[key] = bytes(data)
        self._count += 1

    def reset(self) -> None:
        self._buf.clear()
        self._count = 0

    def decode_commit(self, data: bytes):
        """(session, seq, values, flags | None) of a complete message; raises Corrupt."""
        buf, count = self._buf, self._count
        self._buf, self._count = {}, 0
        spec, codec, at = self.commit_plan
        try:
            head = codec.decode(data)
        except Exception as exc:  # noqa: BLE001 - a payload the layout does not decode
            raise Corrupt(f"commit frame: {exc}") from None
        hv = [0] * _SRC0
        for k, v in zip(at, head):
            if k < _SRC0:
                hv[k] = v
        session, seq, fl, nframes, crc = (int(hv[k]) for k in range(_ZERO))
        keys = self._keys[bool(fl & FLAG_MASK)]
        if count != nframes or len(keys) != nframes or any(k not in buf for k in keys):
            raise Corrupt(f"{count} data frames buffered, the commit announces {nframes}", session, seq)
        payloads = [buf[k] for k in keys]
        if self.check(session, seq, fl, payloads) != crc:
            raise Corrupt("CRC mismatch", session, seq)
        out = [0.0] * (_SRC0 + self.nvals + len(self.consts))
        for (_, codec_k, at_k), p in zip(self.data_plan, payloads):
            for k, v in zip(at_k, codec_k.decode(p)):
                out[k] = v
        for k, v in zip(at, head):
            out[k] = v
        values = out[_SRC0:_SRC0 + self.nvals]
        flags = None
        if fl & FLAG_MASK:
            flags = [[True, True] for _ in range(self.nslots)]
            for (_, codec_k, at_k), p in zip(self.mask_plan, payloads[len(self.data_plan):]):
                for ja, v in zip(at_k, codec_k.decode(p)):
                    if ja is not None:
                        flags[ja[0]][ja[1]] = bool(v)
        return session, seq, values, flags


# -- segmented JSON (handshake) -----------------------------------------------------------

_SEG_START = 0x80


def bulk_frames(arb_id: int, payload: bytes) -> list[can.Message]:
    """`payload` in classic 8-byte frames: [0x80|k, len u32, 3 bytes], then [k, 7 bytes]…"""
    out = []
    first = bytes([_SEG_START]) + struct.pack("<I", len(payload)) + payload[:3]
    out.append(can.Message(arbitration_id=arb_id, is_extended_id=True, data=first, check=False))
    k, pos = 1, 3
    while pos < len(payload):
        out.append(can.Message(arbitration_id=arb_id, is_extended_id=True,
                               data=bytes([k & 0x7F]) + payload[pos:pos + 7], check=False))
        k, pos = k + 1, pos + 7
    return out


class BulkRx:
    def __init__(self):
        self.need = -1
        self.buf = bytearray()
        self.k = 0

    def feed(self, data: bytes) -> bytes | None:
        """The complete payload when this frame ends one; raises Corrupt on a bad segment."""
        if not data:
            raise Corrupt("empty segment")
        h = data[0]
        if h & _SEG_START:
            if len(data) < 5:
                raise Corrupt("short first segment")
            self.need = struct.unpack_from("<I", data, 1)[0]
            if self.need > 1 << 24:
                self.need = -1
                raise Corrupt("segmented message too long")
            self.buf = bytearray(data[5:])
            self.k = 1
        else:
            if self.need < 0 or h != (self.k & 0x7F):
                self.need = -1
                raise Corrupt("segment out of sequence")
            self.buf += data[1:]
            self.k += 1
        if len(self.buf) >= self.need:
            out = bytes(self.buf[:self.need])
            self.need = -1
            self.buf = bytearray()
            return out
        return None


def _envelope(kind: int, session: int, seq: int, info: dict | None) -> bytes:
    return json.dumps({"k": int(kind), "s": int(session), "q": int(seq), "i": info or {}},
                      separators=(",", ":"), default=_jd).encode()


def _jd(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, (set, tuple, frozenset)):
        return list(o)
    raise TypeError(type(o).__name__)


def _sealed(auth, node: int, envelope: bytes) -> bytes:
    """A segmented message in an authenticated run: envelope + HMAC-SHA256 over node + envelope."""
    return envelope if auth is None else envelope + auth.tag(node.to_bytes(2, "little") + envelope)


def _opened(auth, node: int, payload: bytes) -> tuple[bytes, bool]:
    """(envelope, authentic) of a received segmented message."""
    if auth is None:
        return payload, True
    env, tag = payload[:-TAG_SIZE], payload[-TAG_SIZE:]
    if len(payload) > TAG_SIZE and hmac.compare_digest(auth.tag(node.to_bytes(2, "little") + env), tag):
        return env, True
    return (env if payload[-1:] != b"}" else payload), False


def _unenvelope(payload: bytes, sender: int) -> Message:
    try:
        e = json.loads(payload)
        return Message(int(e["k"]), sender, int(e["s"]), int(e["q"]), info=dict(e.get("i") or {}))
    except (ValueError, KeyError, TypeError) as exc:
        raise Corrupt(f"segmented message: {exc}") from None


_CTL = struct.Struct("<HHI")        # control frame: session16, seq16, reserved


def _ctl_frame(arb_id: int, session: int, seq: int) -> can.Message:
    return can.Message(arbitration_id=arb_id, is_extended_id=True,
                       data=_CTL.pack(session & 0xFFFF, seq & 0xFFFF, 0), check=False)


# =========================================================================================
# buses
# =========================================================================================

def open_bus(options: CanOptions, url_path: str | None, server_url: str | None, virtual_channel: str):
    if options.interface == "virtual":
        return can.Bus(interface="virtual", channel=virtual_channel, receive_own_messages=False)
    if options.interface == "socketcan":
        return can.Bus(interface="socketcan", channel=options.channel, fd=options.fd,
                       receive_own_messages=False)
    from can_remote import RemoteBus
    url = server_url.rstrip("/") + "/" + (url_path or "")
    return RemoteBus(url)


def _send(bus, frames) -> None:
    wire = _wire_of(bus)
    if wire is not None:
        wire.send(frames)
        return
    for f in frames:
        if isinstance(f, Frame):
            f = f.message()
        for attempt in range(200):
            try:
                bus.send(f)
                break
            except can.CanOperationError as exc:      # e.g. SocketCAN ENOBUFS: queue full
                if getattr(exc, "error_code", None) not in (errno.ENOBUFS, None) or attempt == 199:
                    raise
                time.sleep(0.001)


def _wire_of(bus) -> RemoteWire | None:
    """The batched wire of a python-can-remote bus, made once (None for other buses)."""
    try:
        return bus.__dict__["_cosim_wire"]
    except KeyError:
        w = bus.__dict__["_cosim_wire"] = RemoteWire(bus) if RemoteWire.usable(bus) else None
        return w
    except AttributeError:                    # a bus without a __dict__: python-can's own calls
        return None


def _decode_commit(asm, key, f, counters, bus, nack_id: int, nacks: int):
    """(the decoded commit frame or None, the updated NACK count) of a commit frame on an
    assembler: a frame of the wrong length is counted and dropped; a message that does not
    decode is counted and, when the fault names a (session, seq), NACKed so that the sender
    resends it — at most MAX_RESENDS times in a row."""
    if len(f.data) != asm.lengths[key]:
        counters.bump("corrupt_frame")
        return None, nacks
    try:
        return asm.decode_commit(f.data), 0
    except Corrupt as exc:
        counters.bump("corrupt_message")
        if len(exc.args) == 3 and nacks < MAX_RESENDS:
            _send(bus, [_ctl_frame(nack_id, exc.args[1], exc.args[2])])
            return None, nacks + 1
        return None, nacks


def _resend_on_nack(f, session: int, last, resends: int, bus, counters) -> int:
    """A peer NACKed a frame: resend our last tick frame if the NACK names it (same session
    and sequence), at most MAX_RESENDS times. Returns the updated resend count."""
    if len(f.data) != _CTL.size:
        counters.bump("corrupt_frame")
        return resends
    nack_session, seq, _ = _CTL.unpack(bytes(f.data))
    if nack_session != session & 0xFFFF:
        counters.wrong_session += 1
        return resends
    if last is not None and last[0] & 0xFFFF == seq and resends < MAX_RESENDS:
        counters.bump("resent")
        _send(bus, last[1])
        return resends + 1
    return resends


def _fileno(bus) -> int | None:
    try:
        n = bus.fileno()
        return n if isinstance(n, int) and n >= 0 else None
    except (NotImplementedError, AttributeError, OSError):
        return None


class _Rx:
    """Reads frames from one or more buses and calls `handle(frame)`."""

    def __init__(self, handle, counters: Counters):
        self.handle = handle
        self.counters = counters
        self.buses: list = []
        self._by_fd: dict[int, Any] = {}

    def add(self, bus) -> None:
        self.buses.append(bus)
        fd = _fileno(bus)
        if fd is not None:
            self._by_fd[fd] = bus

    def _drain(self, bus, first_timeout: float) -> int:
        wire = _wire_of(bus)
        if wire is not None:
            return self._drain_wire(wire, first_timeout)
        n = 0
        timeout = first_timeout
        while True:
            try:
                f = bus.recv(timeout)
            except Exception as exc:  # noqa: BLE001 - a remote error event or a closed link
                if type(exc).__name__ == "WebsocketClosed":
                    raise ConnectionError(f"CAN server connection closed: {exc}") from None
                self.counters.bump("bus_error")
                return n
            if f is None:
                return n
            n += 1
            self.handle(f)
            timeout = 0.0
            if n > 10000:
                return n

    def _drain_wire(self, wire: RemoteWire, timeout: float) -> int:
        try:
            frames = wire.recv(timeout)
        except WebsocketClosed as exc:
            raise ConnectionError(f"CAN server connection closed: {exc}") from None
        except Exception:  # noqa: BLE001 - the server's error event, a broken socket
            self.counters.bump("bus_error")
            return 0
        for f in frames:
            self.handle(f)
        return len(frames)

    def pump(self, timeout: float) -> int:
        if len(self.buses) == 1:
            return self._drain(self.buses[0], timeout)
        if self._by_fd and len(self._by_fd) == len(self.buses):
            try:
                ready, _, _ = select.select(list(self._by_fd), [], [], timeout)
            except (OSError, ValueError):
                return 0
            return sum(self._drain(self._by_fd[fd], 0.0) for fd in ready)
        n = 0
        for b in self.buses:
            n += self._drain(b, 0.0)
        if not n and timeout > 0:
            time.sleep(min(timeout, 0.001))
        return n


# =========================================================================================
# master side
# =========================================================================================

@dataclass
class _MPeer:
    info: PeerInfo
    cs: D.ControllerSignals
    node: int
    db: Any
    down: _Dir
    up: _Dir
    bus: Any
    bulk: BulkRx = field(default_factory=BulkRx)
    last_tick: tuple[int, list] | None = None
    resends: int = 0
    nack_sent: int = 0


class CanMaster(MasterCarrier):
    kind = "can"
    seq_mask = 0xFFFF
    session_mask = 0xFFFF
    threaded = False

    def __init__(self, options: CanOptions | dict | None = None):
        self.options = options if isinstance(options, CanOptions) else CanOptions.from_table(options)
        self.counters = Counters()
        self._server = None
        self.server_url: str | None = None
        self._peers: dict[int, _MPeer] = {}
        self._by_node: dict[int, _MPeer] = {}
        self._rx_table: dict[tuple[int, bool], Any] = {}
        self._owners: dict[tuple[int, bool], str] = {}
        self._next_id = self.options.base_id
        self._shared_bus = None
        self._user_db = D.load(self.options.dbc) if self.options.dbc else None
        self._rx = _Rx(self._on_frame, self.counters)
        self._lock = threading.Lock()

    # -- set-up ---------------------------------------------------------------------------
    def open(self, run_id, session, on_message, on_gone) -> None:
        self.run_id = run_id
        self.run_chunk = key_chunk(run_id)
        self.session = session
        self._on_message = on_message
        self._on_gone = on_gone
        o = self.options
        self.prefix = o.channel or f"cosim.{self.run_chunk}"
        if o.interface == "remote":
            if o.server:
                self.server_url = o.server
            else:
                from .can_server import CanRemoteServer
                self._server = CanRemoteServer(relay=o.server_impl == "relay").start()
                self.server_url = self._server.url
        if o.segments == "shared":
            self._shared_bus = open_bus(o, self.prefix, self.server_url, self.prefix)
            self._rx.add(self._shared_bus)

    def _claim(self, key, owner: str) -> None:
        if key in self._owners and self._owners[key] != owner:
            raise BadInput(f"network.can: CAN ID 0x{key[0]:X} is used by both {self._owners[key]} and {owner}")
        self._owners[key] = owner

    def add_peer(self, peer: PeerInfo) -> None:
        o = self.options
        node = node_of(peer.name)
        if node in self._by_node:
            raise BadInput(f"controllers {self._by_node[node].info.name!r} and {peer.name!r} share "
                           f"the CAN node number 0x{node:04X} (CRC-16 of the name); rename one")
        cs = D.ControllerSignals(peer.name, node, list(peer.slot_sizes), list(peer.outputs),
                                 list(peer.slot_labels))
        if self._user_db is None:
            db = D.generate([cs], fd=o.fd, encoding=o.encoding, base_id=self._next_id,
                            extended_ids=o.extended_ids)
            self._next_id = max(m.frame_id for m in db.messages) + 1
        else:
            full = D.complete(self._user_db, [cs], fd=o.fd)
            db = D.subset(full, _names_for(full, cs))
        down, up = _Dir(db, cs, True, o.brs), _Dir(db, cs, False, o.brs)
        down.auth = up.auth = self.auth
        if o.segments == "per_controller":
            bus = open_bus(o, f"{self.prefix}.{key_chunk(peer.name)}", self.server_url, self.prefix)
            self._rx.add(bus)
        else:
            bus = self._shared_bus
        p = _MPeer(peer, cs, node, db, down, up, bus)
        owner = f"controller {peer.name!r}"
        for m in db.messages:
            self._claim((m.frame_id, m.is_extended_frame), owner)
        for ch in (D.CH_BULK_DOWN, D.CH_BULK_UP, D.CH_NACK_DOWN, D.CH_NACK_UP, D.CH_HEARTBEAT):
            self._claim((D.control_id(ch, node), True), owner)
        with self._lock:
            for key in up.msg_by_key:
                if key == up.commit_key:
                    self._rx_table[key] = (self._on_commit, p)
                else:
                    self._rx_table[key] = (self._on_data, p)
            self._rx_table[(D.control_id(D.CH_BULK_UP, node), True)] = (self._on_bulk, p)
            self._rx_table[(D.control_id(D.CH_NACK_UP, node), True)] = (self._on_nack, p)
            for key in down.msg_by_key:          # our own frames, echoed on a shared bus
                self._rx_table.setdefault(key, (None, p))
            for ch in (D.CH_BULK_DOWN, D.CH_NACK_DOWN, D.CH_HEARTBEAT):
                self._rx_table.setdefault((D.control_id(ch, node), True), (None, p))
            self._peers[peer.sender] = p
            self._by_node[node] = p

    def dbc_text(self) -> str:
        """The run's DBC so far (all controllers), e.g. to write next to the results."""
        msgs = [m for p in self._peers.values() for m in p.db.messages]
        return D.dumps(D._database(msgs, any(m.is_fd for m in msgs)))

    # -- receive -------------------------------------------------------------------------
    def pump(self, timeout: float) -> None:
        try:
            self._rx.pump(timeout)
        except ConnectionError as exc:
            for p in list(self._peers.values()):
                self._on_gone(p.info.name, str(exc))

    def _on_frame(self, f: can.Message) -> None:
        if f.is_error_frame:
            self.counters.bump("error_frame")
            return
        key = (f.arbitration_id, f.is_extended_id)
        entry = self._rx_table.get(key)
        if entry is None:
            if f.is_extended_id and f.arbitration_id & 0x1F000000 == D.CONTROL_BASE:
                self.counters.unknown_sender += 1
            else:
                self.counters.bump("unknown_frame")
            return
        handler, p = entry
        if handler is None:
            return
        handler(p, key, f)

    def _on_data(self, p: _MPeer, key, f) -> None:
        if len(f.data) != p.up.lengths[key]:
            self.counters.bump("corrupt_frame")
            return
        p.up.feed(key, f.data)

    def _on_commit(self, p: _MPeer, key, f) -> None:
        decoded, p.nack_sent = _decode_commit(p.up, key, f, self.counters, p.bus,
                                              D.control_id(D.CH_NACK_DOWN, p.node), p.nack_sent)
        if decoded is None:
            return
        session, seq, values, _ = decoded
        self._on_message(Message(Kind.OUTPUT, p.info.sender, session, seq,
                                 values=np.asarray(values, dtype=np.float64)))

    def _on_bulk(self, p: _MPeer, key, f) -> None:
        try:
            payload = p.bulk.feed(bytes(f.data))
            if payload is None:
                return
            payload, authentic = _opened(self.auth, p.node, payload)
            msg = _unenvelope(payload, p.info.sender)
        except Corrupt:
            self.counters.bump("corrupt_message")
            return
        if not authentic:
            self.counters.bump("unauthenticated")
            if msg.kind != Kind.HELLO:
                return                           # only a HELLO is answered (with a refusal)
            msg.authentic = False
        if msg.kind == Kind.HELLO:
            msg.session = 0
        self._on_message(msg)

    def _on_nack(self, p: _MPeer, key, f) -> None:
        p.resends = _resend_on_nack(f, self.session, p.last_tick, p.resends, p.bus, self.counters)

    # -- send ----------------------------------------------------------------------------
    def _bulk(self, p: _MPeer, kind, session, seq, info, sealed=True) -> None:
        env = _envelope(kind, session, seq, info)
        _send(p.bus, bulk_frames(D.control_id(D.CH_BULK_DOWN, p.node),
                                 _sealed(self.auth if sealed else None, p.node, env)))

    def send_config(self, peer, config, sealed=True) -> None:
        p = self._peers[peer.sender]
        if "rejected" in config:
            self._bulk(p, Kind.CONFIG, 0, 0, config, sealed)
            return
        can_cfg = {"dbc": D.dumps(p.db), "node": p.node, "fd": self.options.fd,
                   "brs": self.options.brs,
                   "run_ids": sorted({k[0] for k in self._owners})}
        self._bulk(p, Kind.CONFIG, 0, 0, {**config, "can": can_cfg})

    def send_tick(self, peer, seq, tick, t, delivery: Delivery) -> None:
        p = self._peers[peer.sender]
        values = [t]
        flags = None
        for i, (v, size) in enumerate(zip(delivery.values, peer.slot_sizes)):
            act = bool(delivery.active[i])
            if v is None:
                values.extend([0.0] * size)
            else:
                a = np.asarray(v, dtype=np.float64).ravel()
                if a.size != size:
                    raise ValueError(f"slot {i} carries {a.size} values, its connection declares {size}")
                values.extend(a.tolist())
            if v is None or not act:
                if flags is None:
                    flags = [(True, True)] * len(peer.slot_sizes)
                flags[i] = (v is not None, act)
        frames = p.down.encode(self.session, seq, values, flags)
        p.last_tick = (seq, frames)
        p.resends = 0
        _send(p.bus, frames)

    def send_stop(self, peer, seq) -> None:
        self._bulk(self._peers[peer.sender], Kind.STOP, self.session, seq, {})

    def heartbeat(self, seq) -> None:
        for p in list(self._peers.values()):
            try:
                _send(p.bus, [_ctl_frame(D.control_id(D.CH_HEARTBEAT, p.node), self.session, seq)])
            except Exception:  # noqa: BLE001
                pass

    def controller_args(self, peer) -> list[str]:
        o = self.options
        args = ["--can-interface", o.interface, "--can-segments", o.segments,
                "--can-channel", o.channel if o.interface == "socketcan" else self.prefix]
        if self.server_url:
            args = ["--connect", self.server_url] + args
        if o.fd:
            args.append("--can-fd")
        return args

    def describe(self) -> str:
        o = self.options
        if o.interface == "remote":
            return f"can via python-can-remote {self.server_url} ({o.segments})"
        return f"can {o.interface} {o.channel or self.prefix}"

    def stats(self) -> dict:
        return {"carrier": "can", "interface": self.options.interface, "server": self.server_url,
                **self.counters.as_dict()}

    def close(self) -> None:
        buses = list(self._rx.buses)
        self._rx.buses.clear()
        for b in buses:
            release(b, "shutdown")
        if self._server is not None:
            self._server.stop()
            self._server = None


def _names_for(db, cs: D.ControllerSignals) -> list[str]:
    mine = {cs.time_signal, *cs.flag_signals()}
    for g in cs.input_signals() + cs.output_signals():
        mine.update(g)
    out = []
    for m in db.messages:
        if m.name in (cs.down_commit, cs.up_commit) or any(s.name in mine for s in m.signals):
            out.append(m.name)
    return out


# =========================================================================================
# controller side
# =========================================================================================

class CanController(ControllerCarrier):
    kind = "can"
    seq_mask = 0xFFFF
    session_mask = 0xFFFF

    def __init__(self, options: CanOptions, server_url: str | None, prefix: str):
        self.options = options
        self.server_url = server_url
        self.prefix = prefix
        self.counters = Counters()
        self.bus = None
        self.last_heard = 0.0
        self._ready: deque[Message] = deque()
        self._table: dict = {}
        self._bulk = BulkRx()
        self._session = 0
        self._last_out: tuple[int, list] | None = None
        self._resends = 0
        self._nacks = 0
        self._known: set[int] = set()
        self.notes: list[str] = []

    def open(self, run_id, name) -> None:
        o = self.options
        self.name = name
        self.node = node = node_of(name)
        path = f"{self.prefix}.{key_chunk(name)}" if o.segments == "per_controller" else self.prefix
        if o.interface == "remote" and not self.server_url:
            raise BadInput("cosim controller --carrier can needs --connect ws://<host>:<port> "
                           "(the python-can-remote server the orchestrator runs)")
        self.bus = open_bus(o, path, self.server_url, self.prefix)
        self._rx = _Rx(self._on_frame, self.counters)
        self._rx.add(self.bus)
        self._table[(D.control_id(D.CH_BULK_DOWN, node), True)] = self._on_bulk
        self._table[(D.control_id(D.CH_HEARTBEAT, node), True)] = self._on_heartbeat
        self._table[(D.control_id(D.CH_NACK_DOWN, node), True)] = self._on_nack
        for ch in (D.CH_BULK_UP, D.CH_NACK_UP):       # our own frames (shared bus echo)
            self._table[(D.control_id(ch, node), True)] = None

    def configure(self, config) -> None:
        c = config["can"]
        db = D.loads(c["dbc"])
        cs = D.ControllerSignals(config["name"], int(c["node"]), list(config["slot_sizes"]),
                                 [(p, int(n)) for p, n in config["outputs"]])
        self._session = int(config["session"])
        self.slot_sizes = [int(s) for s in config["slot_sizes"]]
        self.down = _Dir(db, cs, True, bool(c.get("brs", True)))
        self.up = _Dir(db, cs, False, bool(c.get("brs", True)))
        self.down.auth = self.up.auth = self.auth
        for key in self.down.msg_by_key:
            self._table[key] = self._on_commit if key == self.down.commit_key else self._on_data
        for key in self.up.msg_by_key:
            self._table.setdefault(key, None)
        self._known = set(int(i) for i in c.get("run_ids", []))

    # -- receive ----------------------------------------------------------------------------
    def _on_frame(self, f: can.Message) -> None:
        if f.is_error_frame:
            self.counters.bump("error_frame")
            return
        key = (f.arbitration_id, f.is_extended_id)
        if key in self._table:
            h = self._table[key]
            if h is not None:
                h(key, f)
            return
        aid = f.arbitration_id
        if aid in self._known or (f.is_extended_id and aid & 0x1F000000 == D.CONTROL_BASE
                                  and self.options.segments == "shared"):
            return                                   # another controller's traffic
        self.counters.bump("unknown_frame")

    def _on_data(self, key, f) -> None:
        if len(f.data) != self.down.lengths[key]:
            self.counters.bump("corrupt_frame")
            return
        self.down.feed(key, f.data)

    def _on_commit(self, key, f) -> None:
        if len(f.data) == self.down.lengths[key]:
            self.last_heard = time.monotonic()      # a well-formed frame from the orchestrator
        decoded, self._nacks = _decode_commit(self.down, key, f, self.counters, self.bus,
                                              D.control_id(D.CH_NACK_UP, self.node), self._nacks)
        if decoded is None:
            return
        session, seq, values, flags = decoded
        vals: list[np.ndarray | None] = []
        active: list[bool] = []
        off = 1
        for j, size in enumerate(self.slot_sizes):
            present, act = (True, True) if flags is None else flags[j]
            vals.append(np.array(values[off:off + size], dtype=np.float64) if present else None)
            active.append(bool(act))
            off += size
        self._ready.append(Message(Kind.TICK, MASTER_ID, session, seq, 0, float(values[0]),
                                   delivery=Delivery(vals, active)))

    def _on_bulk(self, key, f) -> None:
        try:
            payload = self._bulk.feed(bytes(f.data))
            if payload is None:
                return
            payload, authentic = _opened(self.auth, self.node, payload)
            msg = _unenvelope(payload, MASTER_ID)
        except Corrupt:
            self.counters.bump("corrupt_message")
            return
        if not authentic:
            self.counters.bump("unauthenticated")
            if msg.kind == Kind.CONFIG and (msg.info or {}).get("rejected"):
                self.notes.append(str(msg.info["rejected"]))
            return
        self.last_heard = time.monotonic()
        self._ready.append(msg)

    def _on_heartbeat(self, key, f) -> None:
        if len(f.data) != _CTL.size:
            self.counters.bump("corrupt_frame")
            return
        session, seq, _ = _CTL.unpack(bytes(f.data))
        self._ready.append(Message(Kind.HEARTBEAT, MASTER_ID, session, seq))

    def _on_nack(self, key, f) -> None:
        self._resends = _resend_on_nack(f, self._session, self._last_out, self._resends, self.bus,
                                        self.counters)

    def recv(self, timeout):
        end = time.monotonic() + timeout
        while not self._ready:
            left = end - time.monotonic()
            if left <= 0:
                return None
            try:
                self._rx.pump(left)
            except ConnectionError:
                self._gone = "the CAN server connection closed"
                return None
        return self._ready.popleft()

    def master_gone(self):
        return getattr(self, "_gone", None)

    # -- send -------------------------------------------------------------------------------
    def _bulk_send(self, kind, session, seq, info) -> None:
        _send(self.bus, bulk_frames(D.control_id(D.CH_BULK_UP, self.node),
                                    _sealed(self.auth, self.node, _envelope(kind, session, seq, info))))

    def send_hello(self, info) -> None:
        self._bulk_send(Kind.HELLO, 0, 0, info)

    def send_ready(self, info) -> None:
        self._bulk_send(Kind.READY, self._session, 0, info)

    def send_output(self, seq, tick, t, values) -> None:
        frames = self.up.encode(self._session, seq, values, None)
        self._last_out = (seq, frames)
        self._resends = 0
        _send(self.bus, frames)

    def send_error(self, seq, info) -> None:
        self._bulk_send(Kind.ERROR, self._session, seq, info)

    def send_done(self, seq, info=None) -> None:
        self._bulk_send(Kind.DONE, self._session, seq, info or {})

    def stats(self) -> dict:
        return {"carrier": "can", **self.counters.as_dict()}

    def close(self) -> None:
        b, self.bus = self.bus, None
        release(b, "shutdown")


def controller_from_args(args) -> CanController:
    opts = CanOptions(interface=args.can_interface, server=None, channel=args.can_channel,
                      segments=args.can_segments, fd=bool(args.can_fd))
    if opts.interface == "socketcan" and not opts.channel:
        raise BadInput("cosim controller --can-interface socketcan needs --can-channel, e.g. can0")
    prefix = args.can_channel or f"cosim.{key_chunk(args.run)}"
    return CanController(opts, args.connect, prefix)


def add_arguments(parser) -> None:
    g = parser.add_argument_group("can carrier")
    g.add_argument("--can-interface", choices=("remote", "virtual", "socketcan"), default="remote",
                   help="remote: a python-can-remote server at --connect (default); socketcan: "
                        "--can-channel; virtual: only within one process")
    g.add_argument("--can-channel", metavar="NAME",
                   help="socketcan channel (can0, vcan0), or the virtual bus name / URL path prefix")
    g.add_argument("--can-segments", choices=("per_controller", "shared"), default="per_controller",
                   help="remote: one virtual bus per controller (default) or one for all")
    g.add_argument("--can-fd", action="store_true", help="CAN FD frames")
