"""Where a Python-loop run spends its time with the batch API, against per-agent calls.

The side-by-side figures (compiled loop, Python loop per agent, Python loop with the batch
step, hand-written numpy) are `benchmarks/bench_network.py`; this script, on the same
Kuramoto ring (its `ring_scenario`, Python loop), answers the follow-up questions:

  --split      the share of the loop spent in the controllers (the master's submit and
               collect of every agent, timed around the hosts' calls), per-agent and batch
  --profile N  the cProfile of a batch run of N agents

    python benchmarks/bench_batch.py --split [--n 10 100 1000] [--stop 0.5]
    python benchmarks/bench_batch.py --profile 100 [--stop 0.5]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_network import STEP, ring_scenario  # noqa: E402 - the benchmark next to this one


def run_cosim(n: int, stop: float, batch: bool, folder: Path) -> float:
    """µs per agent-step of the Python master loop."""
    from cosim.run import run_scenario
    path = folder / f"ring{n}-{'batch' if batch else 'agent'}.toml"
    path.write_text(ring_scenario(n, stop, "python", 100, batch=batch))
    res = run_scenario(path, folder / path.stem, plots=False)
    assert res.status == "complete", res.run["error"]
    return res.run["loop_wall_s"] / (n * round(stop / STEP)) * 1e6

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
                    loop = run_cosim(n, stop, batch, Path(d))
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
    ap.add_argument("--stop", type=float, default=0.5, help="simulated seconds (default 0.5)")
    ap.add_argument("--profile", type=int, metavar="N", help="cProfile a batch run of N agents")
    ap.add_argument("--split", action="store_true", help="the controllers' share of the loop")
    args = ap.parse_args()
    if args.profile:
        profile(args.profile, args.stop)
    elif args.split:
        split(args.n, args.stop)
    else:
        ap.error("say --split or --profile N (the side-by-side table is bench_network.py)")


if __name__ == "__main__":
    main()
