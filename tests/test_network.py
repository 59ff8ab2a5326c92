"""Delay semantics of the emulated network, independent of any FMU."""

import math

import numpy as np
import pytest

from cosim import scenario as sc
from cosim.errors import BadInput
from cosim.link import BernoulliLoss, ConstantDelay, GilbertElliottLoss, JitterDelay, make_delay
from cosim.network import Link, Network
from cosim.ticks import Clock


def one_link(delay, initial="hold_initial", loss=None):
    kw = {} if loss is None else {"loss": loss}
    link = Link(0, "a->b", 1, delay, initial_history=initial, **kw)
    return Network([link], 0.001), link


@pytest.mark.parametrize("d", [0, 1, 7, 250])
def test_constant_delay_delivers_at_k_plus_d(d):
    net, link = one_link(ConstantDelay(d))
    arrivals = {}
    for k in range(400):
        net.send(0, k, np.array([100.0 + k]))
        net.deliver(k)
        arrivals[k] = link.held[0]
    # what is held at tick k is the value sent at k - d (the sender's initial value before)
    for k in range(400):
        assert arrivals[k] == 100.0 + (k - d if k >= d else 0)
    assert link.stats.delivered == 400 - d
    assert link.stats.delay_max == d


def test_initial_history_conventions():
    held = {}
    for conv in ("hold_initial", "zero", "none"):
        net, link = one_link(ConstantDelay(3), conv)
        net.send(0, 0, np.array([5.0]))
        net.deliver(0)
        held[conv] = None if link.held is None else float(link.held[0])
    assert held == {"hold_initial": 5.0, "zero": 0.0, "none": None}


def test_jitter_reproducible_and_order_preserving():
    clock = Clock(0.001)

    def draws(seed, order):
        j = JitterDelay(clock, 0.01, 0.005, 0.0, None, order, np.random.default_rng([seed, 0]))
        return [j.delivery(k) for k in range(2000)]

    a, b, c = draws(1, "preserve"), draws(1, "preserve"), draws(2, "preserve")
    assert a == b and a != c
    assert all(y >= x for x, y in zip(a, a[1:]))          # FIFO
    r = draws(1, "reorder")
    assert any(y < x for x, y in zip(r, r[1:]))            # reordering happens
    lat = np.array(r) - np.arange(2000)
    # delays rounded up to ticks: mean ≈ 10 ms + ½ tick, std ≈ 5 ms
    assert abs(lat.mean() - 10.5) < 0.5 and abs(lat.std() - 5.0) < 0.5


def test_reordering_link_delivers_every_message_once():
    clock = Clock(0.001)
    net, link = one_link(JitterDelay(clock, 0.02, 0.02, 0.0, None, "reorder", np.random.default_rng(3)))
    for k in range(3000):
        net.send(0, k, np.array([float(k)]))
        net.deliver(k)
    net.deliver(10**6)
    assert link.stats.delivered == 3000 and link.stats.dropped == 0


@pytest.mark.parametrize("p", [0.05, 0.3])
def test_bernoulli_loss_within_binomial_bounds(p):
    n = 20000
    net, link = one_link(ConstantDelay(0), loss=BernoulliLoss(p, np.random.default_rng(7)))
    for k in range(n):
        net.send(0, k, np.array([1.0]))
        net.deliver(k)
    sigma = math.sqrt(n * p * (1 - p))
    assert abs(link.stats.dropped - n * p) < 4.5 * sigma
    assert link.stats.delivered + link.stats.dropped == n


def test_gilbert_elliott_burst_loss_rate_and_bursts():
    p_gb, p_bg = 0.02, 0.25
    loss = GilbertElliottLoss(p_gb, p_bg, 0.0, 1.0, np.random.default_rng(11))
    drops = np.array([loss.dropped() for _ in range(200000)])
    pi_bad = p_gb / (p_gb + p_bg)                      # stationary share of the bad state
    assert abs(drops.mean() - pi_bad) < 0.01
    # bursts: mean run length of losses is 1 / p_bg
    runs, cur = [], 0
    for d in drops:
        if d:
            cur += 1
        elif cur:
            runs.append(cur)
            cur = 0
    assert abs(np.mean(runs) - 1 / p_bg) < 0.3


def test_table_and_function_delays():
    clock = Clock(0.01)
    rng = np.random.default_rng(0)
    tab = make_delay(sc.TableDelaySpec(model="table", t=[0.0, 1.0], delay=[0.1, 0.5]), clock, rng, "x")
    assert tab.delivery(0) == 10
    assert tab.delivery(50) == 50 + 30           # t = 0.5 s → 0.3 s
    fn = make_delay(sc.FunctionDelaySpec(model="function", expr="0.2 + 0.1*sin(2*pi*t)"), clock, rng, "x")
    assert fn.delivery(0) == 20
    assert fn.delivery(25) == 25 + 30            # sin(π/2) = 1
    with pytest.raises(BadInput):
        make_delay(sc.FunctionDelaySpec(model="function", expr="0.2 +"), clock, rng, "x")


def test_delay_not_representable_in_ticks():
    clock = Clock(0.001)
    assert clock.exact(0.1, "d") == 100
    with pytest.raises(BadInput, match="whole number of ticks"):
        clock.exact(0.0005, "connection[0].delay")
    with pytest.raises(BadInput, match=">= 0"):
        clock.exact(-0.1, "connection[0].delay")
