"""CAN bus timing in logical time: frame durations, ID arbitration, queueing, bus load.

Frame lengths follow the frame formats of ISO 11898-1 (classical CAN, and CAN FD as in
ISO 11898-1:2015 with the stuff-bit count). Bits of a data frame, in transmission order:

classical, base format (11-bit ID)          classical, extended format (29-bit ID)
  SOF                       1                  SOF 1, base ID 11, SRR 1, IDE 1,
  identifier               11                  ID extension 18, RTR 1, r1 1, r0 1,
  RTR, IDE, r0              3                  DLC 4                             = 39
  DLC                       4     = 19
  data                     8n                  data 8n
  CRC sequence             15                  CRC sequence 15
  --- dynamically stuffed: 34 + 8n bits ---    --- stuffed: 54 + 8n bits ---
  CRC delimiter, ACK slot, ACK delimiter 3, end of frame 7, intermission (IFS) 3   = 13

  unstuffed: 47 + 8n bits (base), 67 + 8n (extended): 8 data bytes → 111 / 131 bits.
  Worst-case stuffing adds floor((34 + 8n − 1) / 4) bits (base; 54 for extended), the
  bound of Davis et al. (2007, "CAN schedulability analysis: refuted, revisited and
  revised"): 8 bytes → 135 bits (base), 160 bits (extended).

CAN FD (FDF = 1), base format: SOF 1, ID 11, RRS 1, IDE 1, FDF 1, res 1, BRS 1 (17 bits
at the nominal rate), ESI 1, DLC 4, data 8n (n ∈ 0…8, 12, 16, 20, 24, 32, 48, 64),
dynamically stuffed from SOF to the end of the data field; then the CRC field: stuff
count 4 (3-bit Gray code + parity) and CRC 17 (n ≤ 16) or CRC 21 (n > 16) with fixed
stuff bits — one before the stuff count and one after every 4 bits: 6 (CRC 17) or 7
(CRC 21); then CRC delimiter, ACK, ACK delimiter, EOF 7 and IFS 3 = 13 bits at the
nominal rate. Extended format: SOF 1, base ID 11, SRR 1, IDE 1, ID extension 18, RRS 1,
FDF 1, res 1, BRS 1 = 36 bits before ESI. With bit-rate switching (BRS = 1) the bits from
ESI to the end of the CRC field go at the data bit rate (the switch points lie at the
sample points of BRS and of the CRC delimiter; both bits are counted at the nominal rate).

Stuffing: ``"worst"`` (default: the bound above, the duration a bus can guarantee) or
``"exact"`` (the stuff bits this payload and identifier really need, computed from the
bit stream incl. the classical CRC-15), or ``"none"``.

Messages: `queue()` takes messages ``(can_id, payload, extended)``; the
payload is the bytes (needed for "exact" stuffing) or just a byte count (then "exact"
counts the worst case). A message longer than one frame (8 bytes classical, 64 FD) goes
as consecutive frames on its identifier, in order, and is delivered with its last frame.

Time: integer picoseconds, so schedules are exact and deterministic; a message is
delivered at the first tick at or after the end of its (last) frame's transmission.
Statistics: messages, frames, bits, busy time, load (busy time / time span covered),
the longest queue seen at an arbitration (frames waiting, incl. the winner), and
the mean and maximum bus latency (release to the end of the last frame) of the messages.

Arbitration: when the bus becomes free, the pending frame with the lowest identifier
wins (compared as on the wire: the 11 base-ID bits first; at equal base ID a base-format
frame beats an extended one); a frame in transmission is never preempted (ISO 11898-1,
non-preemptive fixed priority). `submit()` + `decide(horizon)` (what cosim.network uses)
and `queue()` + `advance()` (the same by ticks) arbitrate at every bus-idle instant
among all frames released by then, across ticks: a late high-priority frame overtakes
an older backlog. A decision is final once no later release can join it. The worst-case
response times of this model are those of Davis et al. (2007), cosim.rta.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

PS = 10 ** 12          # picoseconds per second

FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
_DLC_OF = {n: i for i, n in enumerate(FD_LENGTHS)}


def fd_dlc(nbytes: int) -> tuple[int, int]:
    """(DLC code, padded length) of a CAN FD payload of `nbytes`."""
    for L in FD_LENGTHS:
        if L >= nbytes:
            return _DLC_OF[L], L
    raise ValueError(f"{nbytes} bytes exceed a CAN FD frame (64)")


def worst_stuff_bits(stuffed_region_bits: int) -> int:
    return max(stuffed_region_bits - 1, 0) // 4


def _bits(value: int, n: int) -> list[int]:
    return [(value >> (n - 1 - i)) & 1 for i in range(n)]


def _data_bits(data: bytes) -> list[int]:
    out = []
    for b in data:
        out.extend(_bits(b, 8))
    return out


def crc15(bits: Iterable[int]) -> int:
    """The classical CAN CRC-15 (x^15+x^14+x^10+x^8+x^7+x^4+x^3+1), initial value 0."""
    crc = 0
    for b in bits:
        nxt = b ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= 0x4599
    return crc


def count_stuff_bits(bits: Sequence[int], split: int | None = None) -> tuple[int, int]:
    """Stuff bits a transmitter inserts into `bits` (after 5 equal bits, the complement,
    which counts towards the next run). Returns (total, inserted before bit `split`)."""
    total = before = 0
    prev, run = -1, 0
    for i, b in enumerate(bits):
        if b == prev:
            run += 1
        else:
            prev, run = b, 1
        if run == 5:
            total += 1
            if split is not None and i + 1 < split:
                before += 1
            prev, run = 1 - b, 1
    return total, before


def classic_bit_stream(can_id: int, data: bytes, extended: bool) -> list[int]:
    """SOF … CRC sequence of a classical data frame (the dynamically stuffed part)."""
    n = len(data)
    if n > 8:
        raise ValueError(f"a classical CAN frame carries at most 8 bytes, not {n}")
    if extended:
        head = [0] + _bits(can_id >> 18, 11) + [1, 1] + _bits(can_id & 0x3FFFF, 18) + [0, 0, 0]
    else:
        head = [0] + _bits(can_id, 11) + [0, 0, 0]
    bits = head + _bits(n, 4) + _data_bits(data)
    return bits + _bits(crc15(bits), 15)


def fd_bit_stream(can_id: int, data: bytes, extended: bool, brs: bool) -> tuple[list[int], int]:
    """SOF … end of data of an FD frame, and the index of its first data-phase bit (ESI)."""
    dlc, L = fd_dlc(len(data))
    data = bytes(data) + bytes(L - len(data))
    if extended:
        head = [0] + _bits(can_id >> 18, 11) + [1, 1] + _bits(can_id & 0x3FFFF, 18) + [0, 1, 0, int(brs)]
    else:
        head = [0] + _bits(can_id, 11) + [0, 0, 1, 0, int(brs)]
    split = len(head)
    return head + [0] + _bits(dlc, 4) + _data_bits(data), split


@dataclass(frozen=True)
class FrameBits:
    """Bits of one frame at the nominal rate and at the data rate (FD with BRS only)."""

    nominal: int
    data: int = 0

    @property
    def total(self) -> int:
        return self.nominal + self.data


def classic_frame_bits(nbytes: int, extended: bool = False, stuffing: str = "worst",
                       can_id: int = 0, data: bytes | None = None) -> FrameBits:
    if not 0 <= nbytes <= 8:
        raise ValueError(f"a classical CAN frame carries 0…8 bytes, not {nbytes}")
    g = 54 if extended else 34
    base = g + 8 * nbytes + 13
    if stuffing == "none":
        return FrameBits(base)
    if stuffing == "worst":
        return FrameBits(base + worst_stuff_bits(g + 8 * nbytes))
    if stuffing == "exact":
        payload = bytes(data) if data is not None else bytes(nbytes)
        stuff, _ = count_stuff_bits(classic_bit_stream(can_id, payload, extended))
        return FrameBits(base + stuff)
    raise ValueError(f"stuffing = {stuffing!r}: worst | exact | none")


def fd_frame_bits(nbytes: int, extended: bool = False, brs: bool = True, stuffing: str = "worst",
                  can_id: int = 0, data: bytes | None = None) -> FrameBits:
    _, L = fd_dlc(nbytes)
    arb = 36 if extended else 17                  # SOF … BRS, nominal rate
    dyn = arb + 5 + 8 * L                         # SOF … end of data: dynamically stuffed
    crc_len = 17 if L <= 16 else 21
    crc_field = 4 + crc_len + (6 if crc_len == 17 else 7)
    tail = 13
    if stuffing == "none":
        s_nom = s_dat = 0
    elif stuffing == "worst":
        total = worst_stuff_bits(dyn)
        s_nom = max(arb - 2, 0) // 4              # stuff after bits 5, 9, 13, … before BRS
        s_dat = total - s_nom
    elif stuffing == "exact":
        payload = bytes(data) if data is not None else bytes(L)
        bits, split = fd_bit_stream(can_id, payload, extended, brs)
        total, s_nom = count_stuff_bits(bits, split)
        s_dat = total - s_nom
    else:
        raise ValueError(f"stuffing = {stuffing!r}: worst | exact | none")
    nominal = arb + s_nom + tail
    fast = (dyn - arb) + s_dat + crc_field
    if brs:
        return FrameBits(nominal, fast)
    return FrameBits(nominal + fast, 0)


def _payload(payload) -> tuple[int, bytes | None]:
    """(byte count, bytes or None) of a payload given as bytes-like or as a byte count."""
    if isinstance(payload, (int, np.integer)):
        if payload < 0:
            raise ValueError("a payload length must be >= 0")
        return int(payload), None
    data = bytes(payload)
    return len(data), data


def arbitration_key(can_id: int, extended: bool) -> tuple[int, int, int]:
    """Sort key of the wire arbitration: base ID, then base before extended format, then the
    18 extension bits (lower wins)."""
    if extended:
        return (can_id >> 18) & 0x7FF, 1, can_id & 0x3FFFF
    return can_id & 0x7FF, 0, 0


def frames_for_values(can_id: int, values, fd: bool = False, extended: bool = False) -> list[tuple[int, bytes, bool]]:
    """Frames that carry a float64 vector as the generated DBC lays it out (8 values per FD
    frame, 1 per classical frame), on consecutive identifiers from `can_id`."""
    raw = np.ascontiguousarray(np.atleast_1d(np.asarray(values, dtype="<f8"))).tobytes()
    per = 64 if fd else 8
    out = []
    for k, pos in enumerate(range(0, max(len(raw), 1), per)):
        out.append((can_id + k, raw[pos:pos + per], extended))
    return out


class CanBus:
    """One CAN bus in logical time (see the module doc for frame formats and arbitration).

    >>> bus = CanBus(500_000, tick=1e-4)
    >>> h = bus.queue(0, [(0x100, bytes(8), False)])
    >>> bus.advance(0)                                  # 135 bits * 2 us = 270 us: tick 3
    [(1, 3)]
    """

    def __init__(self, bitrate: int = 500_000, fd: bool = False, data_bitrate: int | None = None,
                 stuffing: str = "worst", tick: float = 1e-3, brs: bool | None = None):
        if not (isinstance(bitrate, (int, np.integer)) and bitrate > 0):
            raise ValueError(f"bitrate = {bitrate!r}: a positive number of bit/s")
        if stuffing not in ("worst", "exact", "none"):
            raise ValueError(f"stuffing = {stuffing!r}: worst | exact | none")
        if not tick > 0:
            raise ValueError("tick must be > 0 s")
        self.bitrate = int(bitrate)
        self.fd = bool(fd)
        self.data_bitrate = int(data_bitrate) if data_bitrate else self.bitrate
        self.brs = bool(fd and (brs if brs is not None else data_bitrate is not None))
        self.stuffing = stuffing
        self.tick = float(tick)
        self.tick_ps = int(round(tick * PS))
        if self.tick_ps <= 0:
            raise ValueError("tick below one picosecond")
        self._free = 0                 # ps: the bus is busy until then
        self._last_T = -1
        self._arrivals: list = []      # frames released, not yet arbitrated: heap by release
        self._ready: list = []         # frames that lost an arbitration: heap by identifier
        self._horizon = 0              # ps: every bus-idle instant before it is decided
        self._background: list[list] = []   # [next release, period, station, bytes] (ps)
        self._own: set[int] = set()    # handles of background frames in flight
        self._seq = 0
        # statistics
        self.frames = 0
        self.messages = 0
        self._parts_left: dict[int, list] = {}
        self._sizes: dict[tuple, tuple[int, int]] = {}   # (id, ext, bytes) → (ps, bits), content-free
        self.bits = 0
        self.busy_ps = 0
        self.max_queue = 0
        self.lat_sum_ps = 0
        self.lat_max_ps = 0
        self._first_T: int | None = None
        self._last_end = 0

    # -- durations --------------------------------------------------------------------------
    @property
    def max_payload(self) -> int:
        return 64 if self.fd else 8

    def frame_bits(self, can_id: int, payload, extended: bool = False) -> FrameBits:
        """Bits of one frame. On an FD bus every frame is an FD frame; on a classical bus at
        most 8 bytes. `payload`: the bytes, or a byte count (content unknown: "exact"
        stuffing then counts the worst case)."""
        n, data = _payload(payload)
        stuffing = self.stuffing if (data is not None or self.stuffing != "exact") else "worst"
        if self.fd:
            return fd_frame_bits(n, extended, self.brs, stuffing, can_id, data)
        return classic_frame_bits(n, extended, stuffing, can_id, data)

    def frame_ps(self, can_id: int, payload, extended: bool = False) -> int:
        return self._duration(self.frame_bits(can_id, payload, extended))

    def _duration(self, b: FrameBits) -> int:
        t = -(-b.nominal * PS // self.bitrate)
        if b.data:
            t += -(-b.data * PS // self.data_bitrate)
        return t

    def frame_time(self, can_id: int, payload, extended: bool = False) -> float:
        """Seconds one frame occupies the bus (incl. the 3-bit intermission)."""
        return self.frame_ps(can_id, payload, extended) / PS

    def message_time(self, can_id: int, payload, extended: bool = False) -> float:
        """Seconds a message of any length takes on an idle bus (its frames back to back)."""
        return sum(self.frame_ps(can_id, seg, extended) for seg in self.segments(payload)) / PS

    def segments(self, payload) -> list:
        """A message as frame payloads: more than 8 (classical) or 64 (FD) bytes are sent as
        consecutive frames on the same identifier, in order."""
        n, data = _payload(payload)
        cap = self.max_payload
        if n <= cap:
            return [payload if data is None else data]
        sizes = [cap] * (n // cap) + ([n % cap] if n % cap else [])
        if data is None:
            return sizes
        out, pos = [], 0
        for k in sizes:
            out.append(data[pos:pos + k])
            pos += k
        return out

    def _deliver_tick(self, end_ps: int) -> int:
        return -(-end_ps // self.tick_ps)

    def _account(self, T: int, start: int, end: int, bits: int) -> None:
        self.frames += 1
        self.bits += bits
        self.busy_ps += end - start
        if end > self._last_end:
            self._last_end = end

    def _latency(self, T: int, end: int) -> None:
        self.messages += 1
        lat = end - T
        self.lat_sum_ps += lat
        if lat > self.lat_max_ps:
            self.lat_max_ps = lat

    def _check_time(self, tick: int) -> int:
        T = int(tick) * self.tick_ps
        if T < self._last_T:
            raise ValueError(f"tick {tick} is earlier than a tick already scheduled")
        self._last_T = T
        if self._first_T is None:
            self._first_T = T
        return T

    # -- full arbitration across ticks ----------------------------------------------------------
    def queue(self, tick: int, frames: Sequence[tuple[int, object, bool]]) -> list[int]:
        """Queue messages at `tick`; returns handles. Call `advance(tick)` after the last
        queue() of a tick to learn which transmissions are decided."""
        T = self._check_time(tick)
        return [self.submit(T, (can_id, bool(ext)), payload) for can_id, payload, ext in frames]

    def advance(self, tick: int) -> list[tuple[int, int]]:
        """(handle, deliver tick) of every message whose last frame starts before tick + 1."""
        return [(h, self._deliver_tick(end)) for h, end in self.decide((int(tick) + 1) * self.tick_ps)]

    # -- the medium interface of cosim.network (times in ps) ----------------------------------
    def submit(self, release_ps: int, station: tuple[int, bool], payload) -> int:
        """Queue one message released at `release_ps` (not before the last decision horizon)
        by the station `(can_id, extended)`; returns its handle."""
        if release_ps < self._horizon:
            raise ValueError(f"a frame released at {release_ps} ps, before the decided horizon "
                             f"{self._horizon} ps")
        if self._first_T is None or release_ps < self._first_T:
            self._first_T = release_ps
        self._last_T = max(self._last_T, release_ps)
        can_id, ext = station
        key = arbitration_key(can_id, ext)
        self._seq += 1
        segs = self.segments(payload)
        self._parts_left[self._seq] = [len(segs), release_ps]
        for j, seg in enumerate(segs):
            heapq.heappush(self._arrivals, (release_ps, key, self._seq, j, *self._frame(can_id, seg, ext)))
        return self._seq

    def _frame(self, can_id: int, seg, ext: bool) -> tuple[int, int]:
        """(ps, bits) of one frame; cached where they do not depend on the bytes (every
        stuffing but "exact", and byte counts), as for every periodic stream."""
        count = isinstance(seg, (int, np.integer))
        k = (can_id, ext, seg if count else len(seg))
        got = None if self.stuffing == "exact" and not count else self._sizes.get(k)
        if got is None:
            b = self.frame_bits(can_id, seg, ext)
            got = self._duration(b), b.total
            if self.stuffing != "exact" or count:
                self._sizes[k] = got
        return got

    def add_background(self, can_id: int, period: float, nbytes: int = 8, offset: float = 0.0,
                       extended: bool = False) -> None:
        """A periodic stream of frames that no link carries (other ECUs' traffic): released
        at offset + k·period, arbitrated like every frame, counted in the bus statistics."""
        self._background.append([int(round(offset * PS)), int(round(period * PS)), (can_id, extended), nbytes])

    @property
    def has_traffic(self) -> bool:
        return bool(self._background)

    def generate(self, until_ps: int) -> None:
        """Release the background frames due before `until_ps`."""
        for stream in self._background:
            while stream[0] < until_ps:
                self._own.add(self.submit(stream[0], stream[2], stream[3]))
                stream[0] += stream[1]

    def decide(self, horizon_ps: int) -> list[tuple[int, int]]:
        """Arbitrate every bus-idle instant before `horizon_ps`: the lowest identifier among
        the frames released by then wins and occupies the bus for its duration (no
        preemption). Frames released at or after the horizon may still join a later
        arbitration, so nothing at or after it is decided. Returns (handle, end in ps) of
        each message whose last frame was decided."""
        self._horizon = max(self._horizon, horizon_ps)
        ready, arrivals = self._ready, self._arrivals
        done = []
        while ready or arrivals:
            # every ready frame was released by the bus-free instant (they lost before)
            t_arb = self._free if ready else max(self._free, arrivals[0][0])
            if t_arb >= horizon_ps:
                break
            while arrivals and arrivals[0][0] <= t_arb:
                T, key, handle, j, dur, bits = heapq.heappop(arrivals)
                heapq.heappush(ready, (key, handle, j, T, dur, bits))
            self.max_queue = max(self.max_queue, len(ready))
            _, handle, _, T, dur, bits = heapq.heappop(ready)
            end = t_arb + dur
            self._account(T, t_arb, end, bits)
            self._free = end
            left = self._parts_left[handle]
            left[0] -= 1
            if left[0] == 0:
                del self._parts_left[handle]
                self._latency(T, end)
                if handle in self._own:
                    self._own.discard(handle)
                else:
                    done.append((handle, end))
        return done

    # -- statistics --------------------------------------------------------------------------
    def stats(self) -> dict:
        span = 0
        if self._first_T is not None:
            span = max(self._last_end, self._last_T + self.tick_ps) - self._first_T
        return {
            "kind": "can", "bitrate": self.bitrate, "fd": self.fd, "data_bitrate": self.data_bitrate if self.fd else None,
            "brs": self.brs, "stuffing": self.stuffing,
            "messages": self.messages, "frames": self.frames, "bits": self.bits,
            "busy_s": self.busy_ps / PS,
            "load": (self.busy_ps / span) if span else 0.0,
            "max_queue": self.max_queue,
            "mean_bus_latency_s": (self.lat_sum_ps / self.messages / PS) if self.messages else 0.0,
            "max_bus_latency_s": self.lat_max_ps / PS,
        }
