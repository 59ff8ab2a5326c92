"""The batch API against per-agent plug-in calls and a hand-written numpy loop.

A Kuramoto ring (phase_oscillator FMUs, the shipped `kuramoto` law, 0.1 s delay on every
edge, 1 ms step, 2 s) side by side in one run:

  cosim per-agent   the Python loop, one `step` call per agent per tick (batch = false)
  cosim batch       the Python loop, one `step_batch` call per tick for all agents
  numpy             the same model as a vectorized numpy loop: θ̇ = ω + u held over the
                    step (the FMU's RK4 is exact for a constant derivative), the
                    neighbours' phases from a ring buffer 100 steps back

Figures: µs per agent-step of the master loop (run.json loop_wall_s / (N · steps)), each
the best of `--repeat` interleaved runs (the machine is shared), the ratios to numpy, and the largest difference of the final phases (the same computation:
round-off only). `--profile N` prints the cProfile of a batch run of N agents instead;
`--split` the share of the loop spent in the controllers (the master's submit and collect
of every agent, timed around the hosts' calls), per-agent and batch.

    python benchmarks/bench_batch.py [--n 10 100 1000] [--stop 2.0] [--repeat 2]
                                     [--profile 100] [--split]
"""

from __future__ import annotations

import argparse
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

STEP = 0.001
DELAY = 0.1
K = 2.0


def omegas(n: int) -> np.ndarray:
    return np.linspace(-0.5, 0.5, n)


def phases(n: int) -> np.ndarray:
    return np.linspace(0.0, 1.0, n)


def scenario(n: int, stop: float) -> str:
    return textwrap.dedent(f"""
    [simulation]
    stop_time = {stop!r}
    step = {STEP!r}
    record_every = 100
    engine = "python"
    [agents]
    n = {n}
    output = "theta"
    input = "u"
    [agents.plant]
    fmu = "phase_oscillator"
    parameters = {{ omega = {omegas(n).tolist()} }}
    start = {{ theta = {phases(n).tolist()} }}
    [agents.controller]
    plugin = "kuramoto"
    parameters = {{ K = {K!r} }}
    [agents.graph]
    topology = "ring"
    delay = {DELAY!r}
    """)


def run_cosim(n: int, stop: float, batch: bool, folder: Path) -> tuple[float, np.ndarray]:
    """(µs per agent-step, final phases)."""
    from cosim.recorder import load_results
    from cosim.run import run_scenario
    path = folder / f"ring{n}.toml"
    path.write_text(scenario(n, stop))
    out = folder / f"out{n}-{'batch' if batch else 'agent'}"
    res = run_scenario(path, out, [f"agents.controller.batch={'true' if batch else 'false'}"], plots=False)
    assert res.status == "complete", res.run["error"]
    steps = round(stop / STEP)
    table = load_results(out)
    final = np.array([table.column(f"p{i}.theta").to_numpy()[-1] for i in range(1, n + 1)])
    return res.run["loop_wall_s"] / (n * steps) * 1e6, final


def run_numpy(n: int, stop: float) -> tuple[float, np.ndarray]:
    """The same ring by hand: u_i = (K/N) Σ_{j = i±1} sin(θ_j(t − T) − θ_i)."""
    steps = round(stop / STEP)
    d = round(DELAY / STEP)
    w = omegas(n)
    th = phases(n).copy()
    hist = np.tile(th, (d + 1, 1))          # row m % (d+1) holds θ(m); θ(0) before the first arrival
    gain = K / n
    t0 = time.perf_counter()
    for k in range(steps):
        old = hist[(k + 1) % (d + 1)]        # θ(k − d): the row θ(k + 1) overwrites next
        u = gain * (np.sin(np.roll(old, 1) - th) + np.sin(np.roll(old, -1) - th))
        th = th + STEP * (w + u)
        hist[(k + 1) % (d + 1)] = th
    return (time.perf_counter() - t0) / (n * steps) * 1e6, th


def split(ns, stop: float) -> None:
    """µs per agent-step of the loop and of its controller exchange, per-agent vs batch."""
    from cosim.host import BatchMemberHost, InProcessHost
    spent = [0.0]

    def timed(f):
        def call(*a):
            t0 = time.perf_counter()
            try:
                return f(*a)
            finally:
                spent[0] += time.perf_counter() - t0
        return call

    saved = [(cls, name, getattr(cls, name)) for cls in (InProcessHost, BatchMemberHost)
             for name in ("submit", "collect")]
    for cls, name, f in saved:
        setattr(cls, name, timed(f))
    steps = round(stop / STEP)
    print(f"{'N':>6} {'mode':>9} {'loop':>8} {'controllers':>11}   µs per agent-step")
    try:
        with tempfile.TemporaryDirectory() as d:
            for n in ns:
                for batch in (False, True):
                    spent[0] = 0.0
                    loop, _ = run_cosim(n, stop, batch, Path(d))
                    print(f"{n:>6} {'batch' if batch else 'per-agent':>9} {loop:>8.2f} "
                          f"{spent[0] / (n * steps) * 1e6:>11.2f}", flush=True)
    finally:
        for cls, name, f in saved:
            setattr(cls, name, f)


def profile(n: int, stop: float) -> None:
    import cProfile
    import pstats
    with tempfile.TemporaryDirectory() as d:
        prof = cProfile.Profile()
        prof.enable()
        run_cosim(n, stop, True, Path(d))
        prof.disable()
    pstats.Stats(prof).sort_stats("tottime").print_stats(25)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[10, 100, 1000])
    ap.add_argument("--stop", type=float, default=2.0, help="simulated seconds (default 2)")
    ap.add_argument("--repeat", type=int, default=2, help="best of this many runs each (default 2)")
    ap.add_argument("--profile", type=int, metavar="N", help="cProfile a batch run of N agents")
    ap.add_argument("--split", action="store_true", help="the controllers' share of the loop")
    args = ap.parse_args()
    if args.split:
        split(args.n, args.stop)
        return
    if args.profile:
        profile(args.profile, args.stop)
        return
    print(f"Kuramoto ring, delay {DELAY} s, step {STEP * 1e3:g} ms, {args.stop:g} s; µs per agent-step")
    print(f"{'N':>6} {'per-agent':>10} {'batch':>10} {'numpy':>10} {'agent/np':>9} {'batch/np':>9} "
          f"{'agent/batch':>11} {'max |Δθ|':>9}")
    with tempfile.TemporaryDirectory() as d:
        for n in args.n:
            runs = [(run_cosim(n, args.stop, False, Path(d)), run_cosim(n, args.stop, True, Path(d)),
                     run_numpy(n, args.stop)) for _ in range(args.repeat)]    # interleaved
            (per_agent, th_a), (batch, th_b), (ref, th_np) = [
                (min(r[k][0] for r in runs), runs[0][k][1]) for k in range(3)]
            assert np.array_equal(th_a, th_b), "batch and per-agent runs differ"
            print(f"{n:>6} {per_agent:>10.3f} {batch:>10.3f} {ref:>10.4f} {per_agent / ref:>9.0f} "
                  f"{batch / ref:>9.0f} {per_agent / batch:>11.2f} {np.abs(th_b - th_np).max():>9.1e}",
                  flush=True)


if __name__ == "__main__":
    main()
