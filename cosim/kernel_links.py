"""Scheduled links of the compiled loop: loss, random and time-varying delays, switching.

Whether a message is dropped and the tick it is due do not depend on the values a link
carries. So per chunk of ticks Python asks the network's own link models about every
message the chunk sends on the link, in send order (the loss, then the delay of a kept
message; the two draw from generators of their own, so the order per link is all that
matters), and turns the answers into arrivals: at which step, in which of the master's
deliveries (the one before the controllers, or the one right after the link's own send),
which message the receiver holds after it — the last one the network pops, FIFO or in
(due, seq) order on a reordering link — and the delay statistics. `_kernel.c`
(`sched_send`, `sched_deliver`) moves the values by it, from a store of the messages in
flight indexed by message number.

A run that stops inside a chunk (interrupted, failed) leaves the link models as if
drawn only as far as it got: every chunk saves their states first, and `end_chunk`
restores them and draws again the messages the loop did send. A delay that fails (a
function that raises or returns NaN or a negative number) ends the chunk before the tick
of that send; the master's Python loop then runs that tick itself, so the error, its
time, the rows and the statistics are the Python loop's own (`CompiledLoop.run`).

A switching schedule only changes what a controller reads: per chunk, each scheduled
link into a controller gets its activity per step (`act`), which the C laws test
where `ControllerRuntime.assemble` leaves an inactive neighbour out.
"""

from __future__ import annotations

import ctypes

import numpy as np

from .link import ConstantDelay, NoLoss

_I8 = ctypes.POINTER(ctypes.c_byte)
_I64 = ctypes.POINTER(ctypes.c_longlong)
_DBL = ctypes.POINTER(ctypes.c_double)


class KSched(ctypes.Structure):
    """A scheduled link's chunk and messages in flight (KSched of _kernel.c)."""
    _fields_ = [("store", _DBL), ("cap", ctypes.c_longlong), ("msg", ctypes.c_longlong),
                ("drop", _I8), ("drop0", ctypes.c_longlong), ("ev", _I64), ("n_ev", ctypes.c_longlong),
                ("ev_at", ctypes.c_longlong), ("dropped", ctypes.c_longlong),
                ("delay_sum", ctypes.c_longlong), ("delay_max", ctypes.c_longlong)]


def scheduled(net_link, step: int) -> bool:
    """Whether a network link needs a drawn schedule (mode 1) rather than the ring of a
    constant whole-step delay (mode 0)."""
    d = net_link.delay
    return not (isinstance(net_link.loss, NoLoss) and isinstance(d, ConstantDelay) and d.ticks % step == 0)


def active_steps(net_link, ticks: np.ndarray) -> np.ndarray:
    """`Link.active` at each tick, as int8 (1: active)."""
    k = ticks % net_link.period if net_link.period else ticks
    on = np.zeros(len(ticks), dtype=bool)
    for a, b in net_link.windows:
        on |= (a <= k) & (k < b)
    return on.astype(np.int8)


def _ptr(arr: np.ndarray, kind):
    return arr.ctypes.data_as(kind)


class _Scheduled:
    """One scheduled link: its network link, the messages in flight (number, send tick,
    due tick) and the arrays of the current chunk."""

    def __init__(self, net, index: int, klink, step: int, every: int, from_plant: bool):
        self.net, self.index, self.k = net, index, klink
        self.ks = KSched()
        klink.sched = ctypes.pointer(self.ks)
        self.link = link = net.links[index]
        self.step, self.every, self.from_plant = step, every, from_plant
        self.size = link.size
        # the messages of tick 0, sent in Python: the network's queue moves to the store
        self.msg = link.stats.sent
        items = net.in_flight(index)
        assert all(sent == 0 for _, sent, _ in items) and self.msg <= 1, items
        self.cap = 8
        self.store = np.zeros((self.cap, self.size))
        for _, _, value in items:
            self.store[0] = value
        self.p_msg = np.zeros(len(items), dtype=np.int64)
        self.p_sent = np.zeros(len(items), dtype=np.int64)
        self.p_due = np.array([d for d, _, _ in items], dtype=np.int64)
        link.fifo_queue.clear()
        link.heap.clear()
        net._pending.discard(index)
        self.ks.msg, self.ks.cap = self.msg, self.cap
        self.ks.store = _ptr(self.store, _DBL)
        self.chunk = None

    def plan(self, tick0: int, n: int, stop_step: int) -> int | None:
        """Draw the chunk of n steps after tick0 and hand its arrays to the C link; the
        tick of a send whose delay fails, or None."""
        step, link = self.step, self.link
        s0, s_end = tick0 // step, tick0 // step + n
        if self.from_plant:
            sends = np.arange(s0 + 1, s_end + 1, dtype=np.int64) * step
        else:
            first = (tick0 // self.every + 1) * self.every
            sends = np.arange(first, s_end * step + 1, self.every, dtype=np.int64)
        saved = (link.loss.save(), link.delay.save())
        drop = link.loss.drops(len(sends))
        kept = np.flatnonzero(~drop)
        dues, err = link.delay.deliveries(sends[kept])
        fail = None
        if err is not None:
            fail = int(sends[kept[len(dues)]])
            kept = kept[:len(dues)]
        msg = np.concatenate([self.p_msg, self.msg + kept])
        sent = np.concatenate([self.p_sent, sends[kept]])
        due = np.concatenate([self.p_due, dues])
        arrival = -(-due // step)                        # the first step at or after due
        here = np.flatnonzero(arrival <= s_end)
        a, m, d = arrival[here], msg[here], due[here]
        # a plant's link sends before the network delivers; a controller's after the first
        # delivery, and what it sends due at once arrives in the delivery after its send
        phase = np.ones(len(here), dtype=np.int64) if self.from_plant else \
            (sent[here] == a * step).astype(np.int64)
        keys = 2 * a + phase
        delay = a * step - sent[here]
        if not link.delay.fifo:        # a FIFO link's arrivals are in send order already
            order = np.lexsort((m, d, keys))             # the order the network pops them in
            key, m, delay = keys[order], m[order], delay[order]
        else:
            key = keys
        first_at = np.flatnonzero(np.r_[True, key[1:] != key[:-1]]) if len(key) else np.zeros(0, np.int64)
        last_at = np.r_[first_at[1:], len(key)] - 1
        ev = np.zeros((len(first_at), 5), dtype=np.int64)
        if len(first_at):
            ev[:, 0], ev[:, 1], ev[:, 2] = key[first_at], m[last_at], last_at - first_at + 1
            ev[:, 3] = np.add.reduceat(delay, first_at)
            ev[:, 4] = np.maximum.reduceat(delay, first_at)
        self._fit(msg, arrival, sends, s_end, stop_step)
        drop8 = drop.astype(np.int8)
        self.chunk = dict(saved=saved, sends=sends, msg=msg, sent=sent, due=due, here=here,
                          keys=keys, ev=ev, drop=drop8, msg0=self.msg)
        k = self.ks
        k.drop, k.drop0 = _ptr(drop8, _I8), self.msg
        k.ev, k.n_ev, k.ev_at = _ptr(ev, _I64), len(ev), 0
        return fail

    def _fit(self, msg, arrival, sends, s_end, stop_step) -> None:
        """Grow the store so that no message arriving in the run is overwritten before it
        arrives: message i at i % cap must outlive the sends up to its arrival."""
        valid = arrival <= stop_step
        if not valid.any():
            return
        upto = np.minimum(arrival[valid], s_end) * self.step
        # sends are evenly spaced: how many of them are at or before each arrival
        gap = self.step if self.from_plant else self.every
        sent_by = self.msg + (np.clip((upto - sends[0]) // gap + 1, 0, len(sends)) if len(sends) else 0)
        need = int((sent_by - msg[valid]).max())
        if need <= self.cap:
            return
        cap = max(need, 2 * self.cap)
        store = np.zeros((cap, self.size))
        keep = self.p_msg[-(-self.p_due // self.step) <= stop_step]
        store[keep % cap] = self.store[keep % self.cap]
        self.cap, self.store = cap, store
        self.ks.cap, self.ks.store = cap, _ptr(store, _DBL)

    def end_chunk(self) -> None:
        """After the loop ran (part of) the chunk: the messages still in flight, and the
        models drawn again only as far as the loop sent."""
        c, self.chunk = self.chunk, None
        if c is None:
            return
        k = self.ks
        sent_n = k.msg - c["msg0"]
        if sent_n < len(c["sends"]):
            link = self.link
            link.loss.restore(c["saved"][0])
            link.delay.restore(c["saved"][1])
            drop = link.loss.drops(sent_n)
            if link.delay.save() != (None, {}):          # a delay that draws
                link.delay.deliveries(c["sends"][:sent_n][~drop])
        delivered = np.zeros(len(c["msg"]), dtype=bool)
        if k.ev_at:
            last = c["ev"][k.ev_at - 1, 0]
            delivered[c["here"][c["keys"] <= last]] = True
        left = (c["msg"] < k.msg) & ~delivered
        self.p_msg, self.p_sent, self.p_due = c["msg"][left], c["sent"][left], c["due"][left]
        self.msg = k.msg

    def hand_back(self, stop_step: int, in_flight: bool = True) -> None:
        """Statistics of the stretch and (in_flight) the messages in flight into the network
        link (a message due after the run ends is never delivered; its value is not kept)."""
        self.end_chunk()
        k, ks, s = self.k, self.ks, self.link.stats
        s.sent += k.sent
        s.dropped += ks.dropped
        s.delivered += k.delivered
        s.delay_sum += ks.delay_sum
        s.delay_max = max(s.delay_max, ks.delay_max)
        k.sent = k.delivered = ks.dropped = ks.delay_sum = ks.delay_max = 0
        link = self.link
        link.fifo_queue.clear()
        link.heap.clear()
        self.net._pending.discard(self.index)
        if not in_flight:
            return
        values = self.store[self.p_msg % self.cap]      # a copy: the network keeps rows of it
        values[-(-self.p_due // self.step) > stop_step] = np.nan
        for sent, due, value in zip(self.p_sent.tolist(), self.p_due.tolist(), values):
            self.net._enqueue(link, sent, due, value)


class ScheduledLinks:
    """The scheduled and the switching links of a compiled loop."""

    def __init__(self, master, L):
        self.m, self.L = master, L
        self.links: list[_Scheduled] = []
        self.switching: list[int] = []           # links into controllers with a schedule
        self.stop_step = master.plan.stop // master.plan.step
        self._act: list = []

    def bind(self, index: int, from_plant: bool, every: int) -> None:
        m = self.m
        self.links.append(_Scheduled(m.net, index, self.L[index], m.plan.step, every, from_plant))

    def bind_switching(self, index: int) -> None:
        self.switching.append(index)

    def __bool__(self) -> bool:
        return bool(self.links or self.switching)

    def chunk_steps(self, budget: int = 1 << 21) -> int:
        """Steps per chunk that keep the drawn arrays of all links to about `budget`
        messages (some tens of bytes each)."""
        return max(1, budget // max(1, len(self.links) + len(self.switching)))

    def plan(self, tick0: int, n: int) -> int | None:
        """Draw a chunk of n steps after tick0 for every scheduled link; the first tick
        whose send fails, or None."""
        fails = [f for f in (s.plan(tick0, n, self.stop_step) for s in self.links) if f is not None]
        step = self.m.plan.step
        ticks = (tick0 // step + 1 + np.arange(n, dtype=np.int64)) * step
        self._act = []
        for li in self.switching:
            act = active_steps(self.m.net.links[li], ticks)
            self._act.append(act)
            self.L[li].act, self.L[li].act0 = _ptr(act, _I8), tick0 // step + 1
        return min(fails) if fails else None

    def end_chunk(self) -> None:
        for s in self.links:
            s.end_chunk()

    def hand_back(self, in_flight: bool = True) -> None:
        for s in self.links:
            s.hand_back(self.stop_step, in_flight)


def ring_hand_back(net, index: int, klink, ring: np.ndarray, full: np.ndarray, tick: int, step: int) -> None:
    """The messages in the ring of a constant-delay link into the network's FIFO queue (sent
    at the step s ≡ slot mod D in the last D steps), oldest first — one copy of the ring's
    rows per link, as thousands of links with long delays hand back hundreds of thousands."""
    D = klink.slots
    if D == 0:
        return
    slots = np.flatnonzero(full[:D])
    if not len(slots):
        return
    s_now = tick // step
    sent_steps = s_now - ((s_now - slots) % D)
    order = np.argsort(sent_steps)
    link = net.links[index]
    values = ring[:D * link.size].reshape(D, link.size)[slots[order]]     # fancy index: a copy
    sent = (sent_steps[order] * step).tolist()
    link.fifo_queue.extend(zip([s + klink.delay for s in sent], sent, values))
    net._pending.add(index)
