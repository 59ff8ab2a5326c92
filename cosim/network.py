"""The emulated network: every connection is a link that decides when a message arrives.

The network owns delivery time in logical ticks; carriers (cosim.carriers) only move
bytes. A message sent at tick k on a link with delay d is delivered at the first tick at
or after k + d. The receiver holds the last delivered value until a newer one arrives
(hold policy "last"; a message older than the held one — possible only on a reordering
link — is still delivered and held, as a real receiver without sequence checks would).

Initial history — what a receiver holds before the first arrival — is per link:
  hold_initial  the sender's value at t = 0 (the first message sent on the link)
  zero          zeros
  none          nothing: the slot reads as absent (None / omitted from Neighbours)
"""

from __future__ import annotations

import copy
import heapq
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from .link import DelayModel, LossModel, NoLoss


@dataclass
class LinkStats:
    sent: int = 0
    delivered: int = 0
    dropped: int = 0
    delay_sum: int = 0
    delay_max: int = 0

    def as_dict(self, tick: float) -> dict:
        """Delivery statistics; the delays are None when nothing was delivered (no mean of
        nothing)."""
        seen = self.delivered > 0
        return {"sent": self.sent, "delivered": self.delivered, "dropped": self.dropped,
                "mean_delay_s": self.delay_sum / self.delivered * tick if seen else None,
                "max_delay_s": self.delay_max * tick if seen else None}


@dataclass
class Link:
    index: int
    name: str
    size: int
    delay: DelayModel
    loss: LossModel = field(default_factory=NoLoss)
    initial_history: str = "hold_initial"
    windows: list[tuple[int, int]] | None = None   # active [on, off) tick windows
    period: int | None = None                      # windows repeat with this period
    can_bus: object | None = None                  # a cosim.can_timing bus, or None
    can_id: int = 0
    held: np.ndarray | None = None
    started: bool = False
    stats: LinkStats = field(default_factory=LinkStats)

    def __post_init__(self):
        self.fifo_queue: deque = deque()
        self.heap: list = []
        self.seq = 0
        from .link import ConstantDelay, NoLoss
        # no delay, no loss, no bus: delivered at once, without a queue (local links)
        self.direct = (isinstance(self.delay, ConstantDelay) and self.delay.ticks == 0
                       and isinstance(self.loss, NoLoss) and self.can_bus is None)

    def active(self, tick: int) -> bool:
        if self.windows is None:
            return True
        k = tick % self.period if self.period else tick
        return any(a <= k < b for a, b in self.windows)


class Network:
    """All links of a run, their queues and what each receiver holds."""

    def __init__(self, links: list[Link], tick: float):
        self.links = links
        self.tick = tick
        self._pending: set[int] = set()
        self._can_batch: dict[object, list] = {}
        self._direct_changed: list[int] = []

    # -- sending -------------------------------------------------------------------------
    def send(self, index: int, tick: int, value: np.ndarray) -> None:
        """Send a message. `value` must be a fresh array the caller will not change: the
        network keeps it (queued, then held) without copying — plants and controllers hand
        over new arrays every step, and receivers copy what they keep."""
        link = self.links[index]
        if link.direct and link.started:
            link.held = value
            st = link.stats
            st.sent += 1
            st.delivered += 1
            self._direct_changed.append(index)
            return
        if not link.started:
            link.started = True
            if link.initial_history == "hold_initial":
                link.held = value.copy()
            elif link.initial_history == "zero":
                link.held = np.zeros(link.size)
        link.stats.sent += 1
        if link.loss.dropped():
            link.stats.dropped += 1
            return
        if link.can_bus is not None:
            self._can_batch.setdefault(link.can_bus, []).append((index, tick, value))
            return
        self._enqueue(link, tick, link.delay.delivery(tick), value)

    def _enqueue(self, link: Link, sent: int, due: int, value: np.ndarray) -> None:
        if link.delay.fifo:
            link.fifo_queue.append((due, sent, value))
        else:
            link.seq += 1
            heapq.heappush(link.heap, (due, link.seq, sent, value))
        self._pending.add(link.index)

    def flush_can(self) -> None:
        """Hand the frames queued at this tick to their buses (arbitration by ID)."""
        for bus, batch in self._can_batch.items():
            # the payload itself, so "exact" stuffing can count the stuff bits of these bytes
            frames = [(self.links[i].can_id, v.astype("<f8").tobytes(), False) for i, _, v in batch]
            dues = bus.schedule(batch[0][1], frames)
            for (i, sent, value), due in zip(batch, dues):
                link = self.links[i]
                due = max(due, link.delay.delivery(sent))
                link.fifo_queue.append((due, sent, value))
                self._pending.add(i)
        self._can_batch.clear()

    # -- delivering ----------------------------------------------------------------------
    def deliver(self, tick: int, only: int | None = None) -> list[int]:
        """Deliver everything due at or before `tick` (on one link if `only`); returns the
        links whose held value changed."""
        if self._can_batch:
            self.flush_can()
        if only is None:
            changed, self._direct_changed = self._direct_changed, []
        else:
            changed = []
        done = []
        todo = sorted(self._pending) if only is None else ([only] if only in self._pending else [])
        for i in todo:
            link = self.links[i]
            got = False
            q = link.fifo_queue
            while q and q[0][0] <= tick:
                due, sent, value = q.popleft()
                self._arrive(link, sent, tick, value)
                got = True
            h = link.heap
            while h and h[0][0] <= tick:
                due, _, sent, value = heapq.heappop(h)
                self._arrive(link, sent, tick, value)
                got = True
            if got:
                changed.append(i)
            if not q and not h:
                done.append(i)
        for i in done:
            self._pending.discard(i)
        return changed

    def _arrive(self, link: Link, sent: int, tick: int, value: np.ndarray) -> None:
        link.held = value
        s = link.stats
        s.delivered += 1
        d = tick - sent
        s.delay_sum += d
        if d > s.delay_max:
            s.delay_max = d

    def account_stretch(self, index: int, sent: int, delivered: int, delay: int) -> None:
        """Statistics of a stretch the compiled loop carried for this link (constant delay).
        The messages it moved never entered this network's queues; the tick-0 message that
        did has been handed to the loop, so the queue is emptied."""
        link = self.links[index]
        s = link.stats
        s.sent += sent
        s.delivered += delivered
        s.delay_sum += delivered * delay
        if delivered:
            s.delay_max = max(s.delay_max, delay)
        link.fifo_queue.clear()
        self._pending.discard(index)

    def in_flight(self, index: int) -> list[tuple[int, int, np.ndarray]]:
        """(due tick, send tick, value) of the messages on a link, oldest first."""
        link = self.links[index]
        items = [(d, s, v) for d, s, v in link.fifo_queue]
        items += [(d, s, v) for d, _, s, v in link.heap]
        return sorted(items, key=lambda x: (x[1], x[0]))

    def snapshot(self):
        """Everything that evolves: queues, held values, statistics, random streams."""
        return copy.deepcopy((self.links, self._pending))

    def restore(self, snap) -> None:
        links, pending = copy.deepcopy(snap)
        for live, saved in zip(self.links, links):
            # CAN buses are shared by links and read for statistics: restore them in place
            if live.can_bus is not None and live.can_bus is not saved.can_bus:
                live.can_bus.__dict__.update(copy.deepcopy(saved.can_bus.__dict__))
                saved.can_bus = live.can_bus
        self.links, self._pending = links, pending

    def stats(self) -> dict:
        return {l.name: l.stats.as_dict(self.tick) for l in self.links}
