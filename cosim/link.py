"""Link models: when (and whether) a message sent at a tick is delivered.

A delay model maps the send tick to a delivery tick; a loss model decides per message
whether it is dropped. Each link draws from its own random generator, seeded from the
run's seed and the link's index, so adding a link does not change another link's draws.

Jitter: delay = mean + N(0, std) truncated to [min, max], rounded up to the next tick.
With order "preserve" a message is never delivered before one sent earlier on the same
link (delivery tick = max(drawn, previous delivery)); with "reorder" it may be.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from . import limits as L
from .errors import BadInput, RunFailure
from .ticks import _REL, NEVER, Clock


class _Drawn:
    """A model whose draws advance state (its generator, a held flag): `save` and `restore`
    put it back where it was, so a stretch drawn ahead can be drawn again to a point."""
    _state: tuple[str, ...] = ()

    def save(self):
        rng = getattr(self, "rng", None)
        return (None if rng is None else rng.bit_generator.state,
                {k: getattr(self, k) for k in self._state})

    def restore(self, saved) -> None:
        rng_state, attrs = saved
        if rng_state is not None:
            self.rng.bit_generator.state = rng_state
        for k, v in attrs.items():
            setattr(self, k, v)


def ceil_ticks(clock: Clock, seconds: np.ndarray) -> np.ndarray:
    """`Clock.ceil` of every value, with the same floating-point steps (int64 ticks)."""
    s = np.asarray(seconds, dtype=float)
    with np.errstate(invalid="ignore"):
        ratio = s / clock.tick
        up = np.ceil(np.where(ratio <= L.MAX_TICKS, ratio, 0.0) - _REL).astype(np.int64)
        return np.where(s > 0, np.where(ratio <= L.MAX_TICKS, up, NEVER), 0)


class DelayModel(_Drawn):
    fifo = True   # delivery ticks never decrease along the link

    def delivery(self, send_tick: int) -> int:
        raise NotImplementedError

    def deliveries(self, send_ticks: np.ndarray) -> tuple[np.ndarray, RunFailure | None]:
        """`delivery` of messages sent at these ticks, in send order, as one array; it ends
        before the first message whose delay fails, returned with that failure."""
        out = np.empty(len(send_ticks), dtype=np.int64)
        for i, k in enumerate(send_ticks.tolist()):
            try:
                out[i] = self.delivery(k)
            except RunFailure as exc:
                return out[:i], exc
        return out, None

    def describe(self) -> dict:
        return {}


class ConstantDelay(DelayModel):
    def __init__(self, ticks: int):
        self.ticks = ticks

    def delivery(self, send_tick: int) -> int:
        return send_tick + self.ticks

    def deliveries(self, send_ticks: np.ndarray) -> tuple[np.ndarray, RunFailure | None]:
        return np.asarray(send_ticks, dtype=np.int64) + self.ticks, None

    def describe(self) -> dict:
        return {"model": "constant", "ticks": self.ticks}


class FunctionOfTimeDelay(DelayModel):
    """Delay d(t) of the send time; delivered at the first tick at or after t + d(t).

    Such a delay can shrink faster than time advances, so the link is not FIFO in
    general; set order by the model (time-varying delays reorder when d' < -1)."""

    fifo = False

    def __init__(self, clock: Clock, fn, label: str):
        self.clock = clock
        self.fn = fn
        self.label = label

    def delivery(self, send_tick: int) -> int:
        t = self.clock.time(send_tick)
        try:
            with np.errstate(all="ignore"):      # an overflow is reported below, by name
                d = float(self.fn(t))
        except Exception as exc:  # noqa: BLE001 - the user's expression or table
            raise RunFailure(f"{self.label} delay failed at t = {t:g} s: {exc}", time=t) from None
        if not math.isfinite(d) or d < 0:
            raise RunFailure(f"{self.label} delay at t = {t:g} s is {d!r}; it must be a finite "
                             "number of seconds >= 0", time=t)
        return send_tick + self.clock.ceil(d)      # beyond MAX_TICKS: never delivered

    def describe(self) -> dict:
        return {"model": self.label}


class JitterDelay(DelayModel):
    _state = ("last",)

    def __init__(self, clock: Clock, mean: float, std: float, lo: float, hi: float | None,
                 order: str, rng: np.random.Generator):
        self.clock, self.mean, self.std, self.lo, self.hi = clock, mean, std, lo, hi
        self.fifo = order == "preserve"
        self.rng = rng
        self.last = -1

    def delivery(self, send_tick: int) -> int:
        d = self.mean + self.std * float(self.rng.standard_normal())
        d = max(d, self.lo)
        if self.hi is not None:
            d = min(d, self.hi)
        k = send_tick + self.clock.ceil(d)
        if self.fifo:
            k = max(k, self.last)
            self.last = k
        return k

    def deliveries(self, send_ticks: np.ndarray) -> tuple[np.ndarray, RunFailure | None]:
        """The draws of `delivery` for n messages at once: Generator.standard_normal(n) is the
        stream of n scalar calls, and each step below is the scalar one elementwise."""
        n = len(send_ticks)
        if n == 0:
            return np.zeros(0, dtype=np.int64), None
        d = self.mean + self.std * self.rng.standard_normal(n)
        d = np.maximum(d, self.lo)
        if self.hi is not None:
            d = np.minimum(d, self.hi)
        k = np.asarray(send_ticks, dtype=np.int64) + ceil_ticks(self.clock, d)
        if self.fifo:
            k = np.maximum.accumulate(np.maximum(k, self.last))
            self.last = int(k[-1])
        return k, None

    def describe(self) -> dict:
        return {"model": "jitter", "mean": self.mean, "std": self.std,
                "order": "preserve" if self.fifo else "reorder"}


@functools.lru_cache(maxsize=64)
def fifo_mean_delay(clock_tick: float, mean: float, std: float, lo: float, hi: float | None,
                    send_every: int, n: int = 20000) -> float:
    """Mean delay (s) of an order-preserving jitter link sending every `send_every` ticks:
    a seeded Monte-Carlo of `JitterDelay` itself. Holding a message behind an earlier,
    later-drawn one only ever adds delay, so this exceeds the requested mean (0.2 s, std
    0.05 s, sent every 1 ms: ≈ 0.29 s)."""
    j = JitterDelay(Clock(clock_tick), mean, std, lo, hi, "preserve", np.random.default_rng(0))
    total = 0
    for i in range(n):
        k = i * send_every
        total += j.delivery(k) - k
    return total / n * clock_tick


def is_zero_delay(spec) -> bool:
    """A delay spec that always delivers at once: none, 0, or {model = "constant", delay = 0}."""
    if spec is None:
        return True
    if isinstance(spec, (int, float)):
        return spec == 0
    return getattr(spec, "model", None) == "constant" and getattr(spec, "delay", None) == 0


class LossModel(_Drawn):
    def dropped(self) -> bool:
        raise NotImplementedError

    def drops(self, n: int) -> np.ndarray:
        """`dropped` of the next n messages, in order, as one boolean array."""
        return np.array([self.dropped() for _ in range(n)], dtype=bool)


class NoLoss(LossModel):
    def dropped(self) -> bool:
        return False

    def drops(self, n: int) -> np.ndarray:
        return np.zeros(n, dtype=bool)


class BernoulliLoss(LossModel):
    def __init__(self, p: float, rng: np.random.Generator):
        self.p, self.rng = p, rng

    def dropped(self) -> bool:
        return bool(self.rng.random() < self.p)

    def drops(self, n: int) -> np.ndarray:
        return self.rng.random(n) < self.p         # the stream of n scalar random() calls


class GilbertElliottLoss(LossModel):
    """Markov chain good/bad, one transition per message, then loss with the state's rate."""
    _state = ("bad",)

    def __init__(self, p_gb: float, p_bg: float, loss_good: float, loss_bad: float,
                 rng: np.random.Generator):
        self.p_gb, self.p_bg, self.lg, self.lb, self.rng = p_gb, p_bg, loss_good, loss_bad, rng
        self.bad = False

    def dropped(self) -> bool:
        u = self.rng.random()
        self.bad = (u >= self.p_bg) if self.bad else (u < self.p_gb)
        return bool(self.rng.random() < (self.lb if self.bad else self.lg))

    def drops(self, n: int) -> np.ndarray:
        """Two uniforms per message (transition, then loss), drawn as one array of 2n; the
        chain itself is sequential."""
        u = self.rng.random(2 * n).tolist()
        out = np.zeros(n, dtype=bool)
        bad, p_gb, p_bg, lg, lb = self.bad, self.p_gb, self.p_bg, self.lg, self.lb
        for i in range(n):
            bad = (u[2 * i] >= p_bg) if bad else (u[2 * i] < p_gb)
            out[i] = u[2 * i + 1] < (lb if bad else lg)
        self.bad = bad
        return out


def table_function(t_points, d_points):
    tp = np.asarray(t_points, dtype=float)
    dp = np.asarray(d_points, dtype=float)
    return lambda t: float(np.interp(t, tp, dp))


def expression_function(expr: str, where: str):
    """A delay expression of t; evaluated with numpy (np) and math (m), no builtins."""
    try:
        code = compile(expr, where, "eval")
    except SyntaxError as exc:
        raise BadInput(f"{where} = {expr!r}: not a valid expression: {exc.msg}") from None
    env = {"__builtins__": {}, "np": np, "m": math, "sin": np.sin, "cos": np.cos, "pi": np.pi,
           "exp": np.exp, "abs": abs, "min": min, "max": max}

    def fn(t):
        return eval(code, env, {"t": t})  # noqa: S307 - restricted namespace, user's own scenario
    try:
        with np.errstate(all="ignore"):
            d0 = float(fn(0.0))
    except Exception as exc:  # noqa: BLE001
        raise BadInput(f"{where} = {expr!r}: evaluating it at t = 0 failed: {exc}") from None
    if not math.isfinite(d0) or d0 < 0:
        raise BadInput(f"{where} = {expr!r}: the delay at t = 0 is {d0!r}; it must be a finite "
                       "number of seconds >= 0")
    return fn


def make_delay(spec, clock: Clock, rng: np.random.Generator, where: str) -> DelayModel:
    """A delay model from a scenario delay spec (None, float or a model table)."""
    from . import scenario as sc
    if spec is None:
        return ConstantDelay(0)
    if isinstance(spec, (int, float)):
        return ConstantDelay(clock.exact(float(spec), where))
    if isinstance(spec, sc.ConstantDelaySpec):
        return ConstantDelay(clock.exact(spec.delay, where))
    if isinstance(spec, sc.TableDelaySpec):
        return FunctionOfTimeDelay(clock, table_function(spec.t, spec.delay), f"{where} (table)")
    if isinstance(spec, sc.FunctionDelaySpec):
        return FunctionOfTimeDelay(clock, expression_function(spec.expr, where), f"{where} (function)")
    if isinstance(spec, sc.JitterDelaySpec):
        return JitterDelay(clock, spec.mean, spec.std, spec.min, spec.max, spec.order, rng)
    raise BadInput(f"{where}: delay model {getattr(spec, 'model', spec)!r} is handled by the network")


def make_loss(spec, rng: np.random.Generator) -> LossModel:
    from . import scenario as sc
    if spec is None:
        return NoLoss()
    if isinstance(spec, sc.BernoulliLossSpec):
        return BernoulliLoss(spec.p, rng)
    if isinstance(spec, sc.GilbertElliottLossSpec):
        return GilbertElliottLoss(spec.p_gb, spec.p_bg, spec.loss_good, spec.loss_bad, rng)
    raise BadInput(f"unknown loss model {spec!r}")
