"""The lockstep protocol between the orchestrator ("master") and controller processes.

Logical time belongs to the master: it announces a tick with the inputs the network
delivered for it (`TICK`), the controller steps once and answers with its outputs
(`OUTPUT`) or a fault (`ERROR`). Nothing a controller does depends on wall-clock time,
so a run gives the same bytes whichever carrier moves the messages.

Life cycle of one controller (M = master, C = controller)::

    C → M  HELLO    {name, instance, pid, protocol}         (repeated until answered)
    M → C  CONFIG   {session, sender, plugin, params, slots, context, sizes, outputs, ...}
    C → M  READY    {pid}          or ERROR {message, ...} (setup failed)
    M → C  TICK     seq, tick, t, delivery                 (one per controller step)
    C → M  OUTPUT   seq, tick, outputs                     or ERROR
    M → C  STOP     (teardown)     C → M  DONE
    M → *  HEARTBEAT               (while idle; a controller leaves when they stop)

A process group (several controllers in one process) is one controller on the wire:
its CONFIG lists the members' parts under "group", its TICK carries their slots and its
OUTPUT their outputs, concatenated in the group's order.

Every message carries the run's *session id* (a random 64-bit number the master draws
per run and hands out in CONFIG), the *sender id* (0 = master, 1..N = controllers) and a
*sequence number* (strictly increasing per sender and direction; a reply echoes the
sequence number of the TICK it answers). Receivers reject and count messages from an
unknown sender, of a wrong session or out of sequence (`Counters`).

The Zenoh carrier sends each message as one payload in the binary layout below
(documented in docs/carriers.md); the CAN carrier maps the same fields onto DBC frames
(cosim.carriers.can). All integers little-endian.

    offset size  field
    0      2     magic  b"CZ"
    2      1     version (1)
    3      1     kind   (Kind)
    4      2     sender (uint16)
    6      2     flags  (uint16, kind-specific; 0)
    8      8     session (uint64)
    16     4     seq    (uint32)
    20     4     n      (uint32; TICK: number of slots, OUTPUT: number of float64 values,
                         JSON kinds: byte length of the body)
    24     8     tick   (int64)
    32     8     t      (float64, seconds)
    40     ...   body
      TICK:   n slot-flag bytes (bit 0: a value is present, bit 1: the slot is active),
              zero-padded to a multiple of 8, then the float64 values of the present
              slots, in slot order, each slot its declared size
      OUTPUT: n float64 values: the output ports in the order CONFIG lists them
      other:  UTF-8 JSON object (may be empty: n = 0)
"""

from __future__ import annotations

import enum
import json
import secrets
import struct
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from .runtime import Delivery

MAGIC = b"CZ"
VERSION = 1
MASTER_ID = 0

HEADER = struct.Struct("<2sBBHHQIIqd")
HEADER_SIZE = HEADER.size               # 40
assert HEADER_SIZE == 40

FLAG_PRESENT = 1
FLAG_ACTIVE = 2

F64 = np.dtype("<f8")


class Kind(enum.IntEnum):
    HELLO = 1
    CONFIG = 2
    READY = 3
    TICK = 4
    OUTPUT = 5
    ERROR = 6
    STOP = 7
    DONE = 8
    HEARTBEAT = 9
    TICKS = 10          # Zenoh: the TICKs of one tick for several controllers in one payload


JSON_KINDS = frozenset({Kind.HELLO, Kind.CONFIG, Kind.READY, Kind.ERROR, Kind.STOP,
                        Kind.DONE, Kind.HEARTBEAT})


class Malformed(ValueError):
    """A payload that is not a protocol message of this version."""


@dataclass(slots=True)
class Message:
    """One decoded protocol message, whatever carrier brought it."""

    kind: int
    sender: int
    session: int
    seq: int
    tick: int = 0
    t: float = 0.0
    info: dict | None = None                 # JSON kinds
    values: np.ndarray | None = None         # OUTPUT: the flat output vector
    delivery: Delivery | None = None         # TICK
    flags: int = 0
    raw: bytes | None = None                 # OUTPUT: the payload, decoded by the receiver
    authentic: bool = True                   # False: an authenticated run's tag did not check


def new_session_id() -> int:
    """A random, non-zero 64-bit session id (one per run)."""
    while True:
        s = secrets.randbits(64)
        if s & 0xFFFF and s:            # the CAN carrier uses the low 16 bits: keep them non-zero
            return s


# -- binary codec (Zenoh payloads) --------------------------------------------------------

_pack_header = HEADER.pack
_pack_header_into = HEADER.pack_into
_unpack_header = HEADER.unpack_from


def pack_json(kind: int, sender: int, session: int, seq: int, info: dict | None = None,
              tick: int = 0, t: float = 0.0) -> bytes:
    body = json.dumps(info or {}, separators=(",", ":"), allow_nan=True,
                      default=_json_default).encode()
    return _pack_header(MAGIC, VERSION, kind, sender, 0, session, seq, len(body), tick, t) + body


def _json_default(obj: Any):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, (set, frozenset, tuple)):
        return list(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


class TickCodec:
    """Packs and unpacks TICK messages for one controller (its slot sizes are fixed)."""

    __slots__ = ("sizes", "n", "pad", "offsets", "total", "_flags_all", "_all3")

    def __init__(self, slot_sizes: Sequence[int]):
        self.sizes = [int(s) for s in slot_sizes]
        self.n = len(self.sizes)
        self.pad = (-self.n) % 8
        self.total = sum(self.sizes)
        off = 0
        self.offsets = []
        for s in self.sizes:
            self.offsets.append(off)
            off += s
        self._flags_all = bytes([FLAG_PRESENT | FLAG_ACTIVE]) * self.n + bytes(self.pad)
        self._all3 = bytes([FLAG_PRESENT | FLAG_ACTIVE]) * self.n

    def pack(self, sender: int, session: int, seq: int, tick: int, t: float,
             delivery: Delivery) -> bytes:
        values, active = delivery.values, delivery.active
        parts = []
        flags = bytearray(self.n + self.pad)
        for i in range(self.n):
            v = values[i]
            f = FLAG_ACTIVE if active[i] else 0
            if v is not None:
                f |= FLAG_PRESENT
                a = np.asarray(v, dtype=F64)
                if a.size != self.sizes[i]:
                    raise ValueError(f"slot {i} carries {a.size} values, its connection "
                                     f"declares {self.sizes[i]}")
                parts.append(a.tobytes())
            flags[i] = f
        body = b"".join(parts)
        return b"".join((_pack_header(MAGIC, VERSION, Kind.TICK, sender, 0, session, seq,
                                      self.n, tick, t), flags, body))

    def unpack_body(self, payload: bytes | memoryview, n: int) -> Delivery:
        if n != self.n:
            raise Malformed(f"TICK carries {n} slots, expected {self.n}")
        start = HEADER_SIZE + self.n + self.pad
        flags = payload[HEADER_SIZE:HEADER_SIZE + self.n]
        if flags == self._all3:                       # the common case: all present and active
            if len(payload) != start + 8 * self.total:
                raise Malformed("TICK body length does not match its slots")
            flat = np.frombuffer(payload, dtype=F64, count=self.total, offset=start).copy()
            return Delivery(values=[flat[a:a + s] for a, s in zip(self.offsets, self.sizes)],
                            active=[True] * self.n)
        present = [bool(f & FLAG_PRESENT) for f in flags]
        count = sum(s for s, p in zip(self.sizes, present) if p)
        if len(payload) != start + 8 * count:
            raise Malformed(f"TICK body has {len(payload) - start} bytes, expected {8 * count}")
        flat = np.frombuffer(payload, dtype=F64, count=count, offset=start).copy()
        values: list[np.ndarray | None] = []
        off = 0
        for s, p in zip(self.sizes, present):
            if p:
                values.append(flat[off:off + s])
                off += s
            else:
                values.append(None)
        return Delivery(values=values, active=[bool(f & FLAG_ACTIVE) for f in flags])


_SECTION = struct.Struct("<HHI")


def pack_ticks(session: int, seq: int, tick: int, t: float, sections: Sequence[tuple[int, bytes]]) -> bytes:
    """TICKS: several TICK messages in one payload — body: per section (sender u16, 0 u16,
    length u32), then the sections (complete TICK messages) in that order."""
    table = b"".join(_SECTION.pack(sender, 0, len(sec)) for sender, sec in sections)
    return b"".join((_pack_header(MAGIC, VERSION, Kind.TICKS, MASTER_ID, 0, session, seq,
                                  len(sections), tick, t), table, *(sec for _, sec in sections)))


def section_of(payload: bytes, sender: int) -> bytes | None:
    """The TICK section of `sender` in a TICKS payload (None: not due this tick)."""
    if len(payload) < HEADER_SIZE:
        raise Malformed("TICKS shorter than a header")
    magic, version, kind, _, _, _, _, n, _, _ = _unpack_header(payload)
    if magic != MAGIC or version != VERSION or kind != Kind.TICKS:
        raise Malformed("not a TICKS message")
    off = HEADER_SIZE + 8 * n
    if len(payload) < off:
        raise Malformed("TICKS table truncated")
    pos = HEADER_SIZE
    for _ in range(n):
        s, _, length = _SECTION.unpack_from(payload, pos)
        if s == sender:
            if off + length > len(payload):
                raise Malformed("TICKS section truncated")
            return payload[off:off + length]
        off += length
        pos += 8
    return None


def pack_output(sender: int, session: int, seq: int, tick: int, t: float,
                values: np.ndarray) -> bytes:
    v = np.ascontiguousarray(values, dtype=F64)
    return _pack_header(MAGIC, VERSION, Kind.OUTPUT, sender, 0, session, seq, v.size,
                        tick, t) + v.tobytes()


def unpack(payload: bytes, tick_codec: TickCodec | None = None) -> Message:
    """Decode one binary payload; raises Malformed. TICK bodies need the receiver's codec."""
    if len(payload) < HEADER_SIZE:
        raise Malformed(f"{len(payload)} bytes: shorter than the {HEADER_SIZE}-byte header")
    magic, version, kind, sender, flags, session, seq, n, tick, t = _unpack_header(payload)
    if magic != MAGIC:
        raise Malformed("bad magic")
    if version != VERSION:
        raise Malformed(f"protocol version {version}, expected {VERSION}")
    msg = Message(kind, sender, session, seq, tick, t, flags=flags)
    if kind == Kind.OUTPUT:
        if len(payload) != HEADER_SIZE + 8 * n:
            raise Malformed("OUTPUT length does not match its value count")
        msg.values = np.frombuffer(payload, dtype=F64, count=n, offset=HEADER_SIZE).copy()
    elif kind == Kind.TICK:
        if tick_codec is None:
            raise Malformed("TICK for a receiver without slots")
        msg.delivery = tick_codec.unpack_body(payload, n)
    elif kind == Kind.TICKS:
        raise Malformed("TICKS is unpacked with section_of()")
    elif kind in JSON_KINDS:
        if len(payload) != HEADER_SIZE + n:
            raise Malformed("JSON body length does not match")
        if n:
            try:
                info = json.loads(payload[HEADER_SIZE:])
            except (ValueError, UnicodeDecodeError) as exc:
                raise Malformed(f"JSON body: {exc}") from None
            if not isinstance(info, dict):
                raise Malformed("JSON body is not an object")
            msg.info = info
        else:
            msg.info = {}
    else:
        raise Malformed(f"unknown message kind {kind}")
    return msg


# -- output layout --------------------------------------------------------------------------

class OutputLayout:
    """Output ports in a fixed order: dict port → vector  ⇄  one flat float64 vector."""

    __slots__ = ("ports", "sizes", "total", "_slices")

    def __init__(self, ports: Sequence[tuple[str, int]]):
        self.ports = [str(p) for p, _ in ports]
        self.sizes = [int(s) for _, s in ports]
        self.total = sum(self.sizes)
        self._slices = []
        off = 0
        for p, s in zip(self.ports, self.sizes):
            self._slices.append((p, off, off + s))
            off += s

    def flatten(self, outputs: dict[str, np.ndarray]) -> np.ndarray:
        if len(outputs) != len(self.ports):
            extra = sorted(set(outputs) - set(self.ports))
            missing = [p for p in self.ports if p not in outputs]
            raise KeyError(f"outputs {extra} not in the configured layout" if extra
                           else f"outputs {missing} missing")
        if len(self.ports) == 1:
            v = np.asarray(outputs[self.ports[0]], dtype=F64).ravel()
            if v.size != self.total:
                raise ValueError(f"output {self.ports[0]!r} has {v.size} values, "
                                 f"the layout {self.total}")
            return v
        flat = np.empty(self.total, dtype=F64)
        for p, a, b in self._slices:
            v = np.asarray(outputs[p], dtype=F64).ravel()
            if v.size != b - a:
                raise ValueError(f"output {p!r} has {v.size} values, the layout {b - a}")
            flat[a:b] = v
        return flat

    def split(self, flat: np.ndarray) -> dict[str, np.ndarray]:
        if flat.size != self.total:
            raise Malformed(f"{flat.size} output values, the layout has {self.total}")
        return {p: flat[a:b] for p, a, b in self._slices}

    def as_list(self) -> list[list]:
        return [[p, s] for p, s in zip(self.ports, self.sizes)]


# -- acceptance checks -------------------------------------------------------------------------

@dataclass
class Counters:
    """Rejected or otherwise discarded messages, by reason."""

    unknown_sender: int = 0
    wrong_session: int = 0
    out_of_order: int = 0
    malformed: int = 0
    unexpected: int = 0
    extra: dict = field(default_factory=dict)     # carrier-specific (e.g. CAN frame faults)

    def bump(self, reason: str, n: int = 1) -> None:
        if hasattr(self, reason) and reason != "extra":
            setattr(self, reason, getattr(self, reason) + n)
        else:
            self.extra[reason] = self.extra.get(reason, 0) + n

    def total(self) -> int:
        return (self.unknown_sender + self.wrong_session + self.out_of_order + self.malformed
                + self.unexpected + sum(self.extra.values()))

    def as_dict(self) -> dict:
        d = {"unknown_sender": self.unknown_sender, "wrong_session": self.wrong_session,
             "out_of_order": self.out_of_order, "malformed": self.malformed,
             "unexpected": self.unexpected}
        d.update(self.extra)
        return d


def same(a: int, b: int, mask: int) -> bool:
    """Equality of two session ids / sequence numbers on the bits a carrier transmits."""
    return ((a ^ b) & mask) == 0


def newer(seq: int, last: int, mask: int) -> bool:
    """seq comes after last (serial-number arithmetic on the transmitted bits)."""
    d = (seq - last) & mask
    return 0 < d <= (mask >> 1)


# -- timeouts ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Timeouts:
    """Seconds. `step`: a controller's answer to one tick; `connect`: HELLO after start
    (spawn) or after the run began (hand-started); `setup`: READY after CONFIG; `idle`:
    a controller leaves when it has heard nothing from the master for this long;
    `heartbeat`: the master's keep-alive period; `stop`: DONE after STOP."""

    step: float = 10.0
    connect: float = 60.0
    setup: float = 60.0
    idle: float = 15.0
    heartbeat: float = 1.0
    stop: float = 5.0

    @classmethod
    def from_options(cls, step: float | None = None, options: dict | None = None) -> "Timeouts":
        o = dict(options or {})
        kw = {}
        if step is not None:
            kw["step"] = float(step)
        for name in ("connect", "setup", "idle", "heartbeat", "stop"):
            key = f"{name}_timeout" if name != "heartbeat" else "heartbeat"
            if key in o:
                v = o[key]
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
                    from .errors import BadInput
                    raise BadInput(f"network.<carrier>.{key} = {v!r}: a positive number of seconds")
                kw[name] = float(v)
        t = cls(**kw)
        if "idle_timeout" not in o:
            # a controller must not give up on a master that is merely slow to step
            t = cls(**{**t.__dict__, "idle": max(t.idle, t.step + 2 * t.heartbeat)})
        return t
