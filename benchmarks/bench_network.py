"""Networked loop cost: a delayed Kuramoto ring in cosim against the same model in numpy.

N phase_oscillator FMUs (θ̇ = ω + u, FMI 2 CS) on a ring, the built-in `kuramoto` law
u_i = (K/N) Σ_j sin(θ_j(t − T) − θ_i) with T = 0.1 s on every edge (initial history
hold_initial), step 1 ms, 2 s simulated. Side by side in one invocation:

  cosim (compiled)   engine "compiled": plants, delays and the law in cosim/_kernel.c
  cosim (python)     engine "python": the Python master loop, one plug-in call per agent
                     (a shorter run, --python-stop)
  cosim (batch)      engine "python", the law's batch step: one call per tick for all agents
  cosim (c+batch)    the compiled loop with the law as a user's Python plug-in (a subclass,
                     so not compiled in C): plants and links in C, the batch step called
                     from the loop at every tick
  numpy              the same model written by hand as a vectorized numpy loop (a ring
                     buffer of past phases, one RK4 step of the constant-input phase
                     equation per step, as the FMU integrates it)

Figures are µs per agent-step (wall time / (N × steps)), best of --repeat, and the ratios
to numpy: for cosim the whole stepping loop (`loop_wall_s`: tick 0 in Python, binding the
compiled loop, the steps) and, for the compiled loop, its steps alone ("per step", the
wall time of `CompiledLoop.run`) with the rest as "set-up"; max |Δθ| compares cosim's final phases with numpy's.
`--profile` shows where the time of one step goes (cProfile of the Python loop; for the
compiled loop the split between FMU calls, links and the law from runs that leave parts
out). `--memory` measures the peak RSS of a 10⁶-step run of 100 agents against 10⁵ steps.

`--lossy`: the same ring with a random delay and loss on every edge (jitter: mean 0.1 s,
std 0.01 s, order preserve; Bernoulli loss p = 0.1), compiled loop against Python loop
against numpy. The numpy loop draws each edge's schedule with the edge's own generators
(the streams cosim's links draw from, so its final phases agree with cosim's) as arrays
before its loop — which message each edge holds at each step — and then moves the
phases by it, as the compiled loop does; its time includes drawing the schedule.

    python benchmarks/bench_network.py [--sizes 10,100,1000] [--repeat 3] [--profile] [--memory]
    python benchmarks/bench_network.py --lossy [--sizes 10,100,1000]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
K, DELAY, STEP = 1.0, 0.1, 0.001
JITTER = {"mean": 0.1, "std": 0.01}          # --lossy: the delay of every edge, order preserve
LOSS_P, SEED = 0.1, 5
LOSSY = (f'{{ model = "jitter", mean = {JITTER["mean"]!r}, std = {JITTER["std"]!r}, order = "preserve" }}'
         f'\n    loss = {{ model = "bernoulli", p = {LOSS_P!r} }}')


def omegas(n: int) -> np.ndarray:
    return 1.0 + 0.2 * np.sin(np.arange(1, n + 1))


def thetas(n: int) -> np.ndarray:
    return 0.5 * np.cos(1.7 * np.arange(1, n + 1))


def ring_scenario(n: int, stop: float, engine: str, record_every: int, controllers: bool = True,
                  delay: float | str = DELAY, batch: bool = False, plugin: str = "kuramoto") -> str:
    """The ring; without controllers each plant's θ feeds its neighbour's u (profile parts)."""
    fl = lambda a: "[" + ", ".join(repr(float(x)) for x in a) + "]"
    text = f"""
    [simulation]
    stop_time = {stop!r}
    step = {STEP!r}
    engine = "{engine}"
    record_every = {record_every}
    seed = {SEED}

    [agents]
    n = {n}
    output = "theta"
    input = "u"

    [agents.plant]
    fmu = "phase_oscillator"
    parameters = {{ omega = {fl(omegas(n))} }}
    start = {{ theta = {fl(thetas(n))} }}

    [agents.controller]
    plugin = "{plugin}"
    parameters = {{ K = {K!r} }}
    batch = {str(batch).lower()}

    [agents.graph]
    topology = "ring"
    delay = {delay if isinstance(delay, str) else repr(delay)}
    """
    if not controllers:
        parts = [f"""
        [simulation]
        stop_time = {stop!r}
        step = {STEP!r}
        engine = "{engine}"
        record_every = {record_every}
        """]
        for i in range(1, n + 1):
            parts.append(f'[[plant]]\nname = "p{i}"\nfmu = "phase_oscillator"\n')
        for i in range(1, n + 1):
            parts.append(f'[[connection]]\nfrom = "p{i}.theta"\nto = "p{i % n + 1}.u"\ndelay = {delay!r}\n')
        return textwrap.dedent(parts[0]) + "\n".join(parts[1:])
    return textwrap.dedent(text)


# the shipped law as a user's plug-in: not compiled in C, so the compiled loop calls its
# batch step from Python at every tick (the path of any vectorized user plug-in)
PY_KURAMOTO = """
from cosim.controllers.kuramoto import Kuramoto


class PyKuramoto(Kuramoto):
    "kuramoto, stepped in Python"
"""

STEPPING = [0.0]     # wall time of the compiled loop's stepping in the last run


def _timed_stepping():
    """Time CompiledLoop.run (everything after tick 0 and the binding) of each run."""
    from cosim.kernel import CompiledLoop
    run = CompiledLoop.run

    def timed(self, *args, **kwargs):
        t = time.perf_counter()
        try:
            return run(self, *args, **kwargs)
        finally:
            STEPPING[0] = time.perf_counter() - t
    CompiledLoop.run = timed


def run_cosim(text: str) -> tuple[float, dict]:
    """(loop wall time, run.json) of one run; the final row's phases in run['final'], the
    compiled stepping's wall time in run['stepping_s']."""
    import pyarrow.parquet as pq
    from cosim.run import run_scenario
    STEPPING[0] = 0.0
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "ring.toml"
        path.write_text(text)
        (Path(d) / "pykuramoto.py").write_text(PY_KURAMOTO)
        res = run_scenario(path, Path(d) / "out", plots=False)
        res.run["stepping_s"] = STEPPING[0]
        assert res.status == "complete", res.run["error"]
        table = pq.read_table(Path(d) / "out" / "results.parquet")
        names = [c for c in table.column_names if c.endswith(".theta")]
        res.run["final"] = np.array([table.column(c)[-1].as_py() for c in names])
        return res.run["loop_wall_s"], res.run


def run_numpy(n: int, steps: int) -> tuple[float, np.ndarray]:
    """The hand-written model: (wall time, final phases)."""
    w, th = omegas(n), thetas(n).copy()
    d = round(DELAY / STEP)
    hist = np.empty((d, n))          # phases sent at the last d steps, by send step mod d
    th0 = th.copy()                  # hold_initial: the value at t = 0 until the first arrival
    g = K / n
    left, right = np.roll(np.arange(n), 1), np.roll(np.arange(n), -1)
    t0 = time.perf_counter()
    for k in range(steps + 1):
        held = hist[k % d] if k >= d else th0      # sent at k − d, arrives now
        u = g * (np.sin(held[left] - th) + np.sin(held[right] - th))
        hist[k % d] = th
        if k == steps:
            break
        f = w + u                           # RK4 of θ̇ = ω + u with u held over the step
        th = th + STEP / 6.0 * (f + 2.0 * f + 2.0 * f + f)
    return time.perf_counter() - t0, th


def lossy_edges(n: int) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Per edge of the --lossy ring: its source agent, where it sits among the receiver's
    neighbour slots, and its link index as cosim resolves the scenario (which seeds its
    generators)."""
    from cosim.resolve import resolve
    from cosim.scenario import load_scenario
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "ring.toml"
        path.write_text(ring_scenario(n, 0.01, "python", 100, delay=LOSSY))
        plan = resolve(load_scenario(path, [])[0], path)
    src, slots, index = [], np.zeros((n, 2), dtype=int), []
    for e, l in enumerate(l for l in plan.links if l.dst.names == ["nbr"]):
        src.append(int(l.src.component[1:]) - 1)
        c = next(c for c in plan.controllers if c.name == l.dst.component)
        nbr = [k for k, s in enumerate(c.slots) if s.port == "nbr"]
        slots[int(c.name[1:]) - 1, nbr.index(l.dst.slot)] = e
        index.append(l.index)
    return np.array(src), slots, index


def lossy_schedule(index: list[int], steps: int) -> np.ndarray:
    """Per step and edge, the send step of the message the edge holds from then on (-1: no
    arrival), drawn from the edge's own generators as cosim's links draw: the loss of every
    message, then the delay of each kept one."""
    from cosim.net_build import link_rng
    arrive = np.full((steps + 1, len(index)), -1, dtype=np.int64)
    sent = np.arange(steps + 1)
    for e, li in enumerate(index):
        kept = sent[~(link_rng(SEED, 100000 + li).random(steps + 1) < LOSS_P)]
        d = JITTER["mean"] + JITTER["std"] * link_rng(SEED, li).standard_normal(len(kept))
        ticks = np.where(d > 0, np.ceil(np.maximum(d, 0.0) / STEP - 1e-9), 0).astype(np.int64)
        due = np.maximum.accumulate(kept + ticks)            # order preserve
        ok = due <= steps
        np.maximum.at(arrive[:, e], due[ok], kept[ok])       # FIFO: the last one sent is held
    return arrive


def run_numpy_lossy(n: int, steps: int) -> tuple[float, np.ndarray]:
    """The --lossy ring by hand: (wall time including drawing the schedule, final phases)."""
    w, th = omegas(n), thetas(n).copy()
    g = K / n
    src, slots, index = lossy_edges(n)
    t0 = time.perf_counter()
    arrive = lossy_schedule(index, steps)
    hist = np.empty((steps + 1, n))            # the phases sent at every step
    held = th[src].copy()                      # hold_initial
    for k in range(steps + 1):
        hist[k] = th
        a = arrive[k]
        got = a >= 0
        held[got] = hist[a[got], src[got]]
        u = g * (np.sin(held[slots[:, 0]] - th) + np.sin(held[slots[:, 1]] - th))
        if k == steps:
            break
        f = w + u
        th = th + STEP / 6.0 * (f + 2.0 * f + 2.0 * f + f)
    return time.perf_counter() - t0, th


def lossy(sizes: list[int], stop: float, python_stop: float, repeat: int) -> list[dict]:
    steps, psteps = round(stop / STEP), round(python_stop / STEP)
    print(f"Kuramoto ring, jitter delay (mean {JITTER['mean']} s, std {JITTER['std']} s, preserve) and "
          f"Bernoulli loss p = {LOSS_P} on every edge, step {STEP * 1e3:g} ms; µs per agent-step "
          f"(best of {repeat}); compiled and numpy {stop} s, Python loop {python_stop} s")
    print(f"{'N':>5} {'compiled':>9} {'per step':>9} {'python':>8} {'numpy':>7} {'compiled/numpy':>15} "
          f"{'per step/numpy':>15} {'python/numpy':>13} {'python/compiled':>16} {'max |Δθ|':>9}")
    rows = []
    for n in sizes:
        best = dict.fromkeys(("compiled", "stepping", "python", "numpy"), np.inf)
        for _ in range(repeat):
            wall, run = run_cosim(ring_scenario(n, stop, "compiled", 100, delay=LOSSY))
            assert run["engine"] == "compiled", run["engine_reason"]
            best["compiled"] = min(best["compiled"], wall)
            best["stepping"] = min(best["stepping"], run["stepping_s"])
            best["python"] = min(best["python"], run_cosim(ring_scenario(n, python_stop, "python", 100,
                                                                         delay=LOSSY))[0])
            wall, th = run_numpy_lossy(n, steps)
            best["numpy"] = min(best["numpy"], wall)
        row = {"n": n, "compiled": per_agent_step_us(best["compiled"], n, steps),
               "compiled_per_step": per_agent_step_us(best["stepping"], n, steps),
               "python": per_agent_step_us(best["python"], n, psteps),
               "numpy": per_agent_step_us(best["numpy"], n, steps),
               "max_dtheta": float(np.max(np.abs(run["final"] - th)))}
        for k in ("compiled", "compiled_per_step", "python"):
            row[f"{k}_over_numpy"] = row[k] / row["numpy"]
        rows.append(row)
        print(f"{n:>5} {row['compiled']:>9.3f} {row['compiled_per_step']:>9.3f} {row['python']:>8.2f} "
              f"{row['numpy']:>7.3f} {row['compiled_over_numpy']:>14.2f}× {row['compiled_per_step_over_numpy']:>14.2f}× "
              f"{row['python_over_numpy']:>12.0f}× {row['python'] / row['compiled']:>15.0f}× "
              f"{row['max_dtheta']:>9.1e}")
    return rows


def per_agent_step_us(wall: float, n: int, steps: int) -> float:
    return wall / (n * steps) * 1e6


def profile(n: int, stop: float) -> None:
    import cProfile
    import pstats
    from cosim.run import run_scenario
    steps = round(stop / STEP)
    print(f"\nprofile of one step, N = {n}, {steps} steps")
    from cosim.master import Master
    pr = cProfile.Profile()
    loop = Master.run

    def profiled(self):             # the stepping loop only, not the set-up and the results
        pr.enable()
        try:
            return loop(self)
        finally:
            pr.disable()
    Master.run = profiled
    try:
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "ring.toml"
            path.write_text(ring_scenario(n, stop, "python", 100))
            run_scenario(path, Path(d) / "out", plots=False)
    finally:
        Master.run = loop
    st = pstats.Stats(pr)
    total = st.total_tt
    print(f"  Python loop: {total / steps * 1e6:.0f} µs per step under cProfile (which inflates "
          "it ~3×); top functions by own time:")
    for (file, _, fn), (_, _, tt, _, _) in sorted(st.stats.items(), key=lambda kv: -kv[1][2])[:12]:
        print(f"    {tt / total * 100:5.1f} %  {Path(file).name}:{fn}")
    parts = {}
    for name, a in (("plants (doStep, get, set of u)", (False, 0.0)),
                    ("+ delayed links", (False, DELAY)),
                    ("+ kuramoto controllers (whole loop)", (True, DELAY))):
        parts[name] = min(run_cosim(ring_scenario(n, 10 * stop, "compiled", 100, *a))[1]["stepping_s"]
                          for _ in range(3)) / (10 * steps) * 1e6
    print(f"  compiled loop, µs per step of its stepping ({10 * stop:g} s, best of 3) as parts are added:")
    prev = 0.0
    for name, us in parts.items():
        print(f"    {us:8.1f} µs/step  (+{us - prev:7.1f})  {name}")
        prev = us


def setup_phases(n: int, runs: int) -> dict[str, list[float]]:
    """Wall time (s) of each phase of `runs` identical compiled runs of the ring in this
    process: resolve (scenario → plan), plants (instantiate and initialize the FMUs), tick
    0 (the Python loop's first exchange), bind (CompiledLoop's structures), steps
    (CompiledLoop.run), and the garbage collector's time and full passes inside tick 0 +
    bind + steps (the run's `loop_wall_s`)."""
    import gc
    import cosim.run as run_mod
    from cosim.kernel import CompiledLoop
    from cosim.master import Master
    marks: dict[str, float] = {}
    collector = {"t": 0.0, "full": 0, "on": False, "since": 0.0}

    def mark(obj, name, before=None, after=None):
        f = getattr(obj, name)

        def timed(*a, **k):
            if before:
                marks[before] = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                if after:
                    marks[after] = time.perf_counter()
                if after == "steps1":      # the loop ends here (results and metrics follow)
                    collector["on"] = False
        setattr(obj, name, timed)
        return f

    def on_gc(phase, info):
        if not collector["on"]:
            return
        if phase == "start":
            collector["since"] = time.perf_counter()
        else:
            collector["t"] += time.perf_counter() - collector["since"]
            collector["full"] += info["generation"] == 2

    saved = [(run_mod, "resolve", mark(run_mod, "resolve", "resolve0", "resolve1")),
             (run_mod, "build_network", mark(run_mod, "build_network", None, "plants0")),
             (run_mod, "make_hosts", mark(run_mod, "make_hosts", "plants1")),
             (Master, "initialize", mark(Master, "initialize", "tick0", "bind0")),
             (CompiledLoop, "run", mark(CompiledLoop, "run", "steps0", "steps1"))]
    out: dict[str, list[float]] = {k: [] for k in ("resolve", "plants", "tick 0", "bind", "steps",
                                                   "gc in loop", "full gc passes")}
    gc.callbacks.append(on_gc)
    real_init = Master.initialize

    def initialize(self):
        collector.update(t=0.0, full=0, on=True)
        return real_init(self)
    Master.initialize = initialize
    try:
        for _ in range(runs):
            run_cosim(ring_scenario(n, 2.0, "compiled", 100))
            out["resolve"].append(marks["resolve1"] - marks["resolve0"])
            out["plants"].append(marks["plants1"] - marks["plants0"])
            out["tick 0"].append(marks["bind0"] - marks["tick0"])
            out["bind"].append(marks["steps0"] - marks["bind0"])
            out["steps"].append(marks["steps1"] - marks["steps0"])
            out["gc in loop"].append(collector["t"])
            out["full gc passes"].append(collector["full"])
    finally:
        gc.callbacks.remove(on_gc)
        Master.initialize = real_init
        for obj, name, f in saved:
            setattr(obj, name, f)
    return out


def peak_memory(n: int, steps: int) -> float:
    """Max RSS (MiB) of a child process running the ring of n agents for `steps` steps."""
    code = textwrap.dedent(f"""
        import resource, sys, tempfile
        from pathlib import Path
        sys.path.insert(0, {str(HERE)!r})
        from bench_network import ring_scenario
        from cosim.run import run_scenario
        with tempfile.TemporaryDirectory() as d:
            p = Path(d) / "m.toml"
            p.write_text(ring_scenario({n}, {steps * STEP!r}, "compiled", 100))
            r = run_scenario(p, Path(d) / "o", plots=False)
            assert r.status == "complete", r.run["error"]
        print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="10,100,1000")
    ap.add_argument("--stop", type=float, default=2.0)
    ap.add_argument("--python-stop", type=float, default=0.2,
                    help="simulated seconds of the (slow) Python-loop run")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--memory", action="store_true")
    ap.add_argument("--setup", type=int, default=0, metavar="RUNS",
                    help="also time each set-up phase of the compiled ring over RUNS identical runs")
    ap.add_argument("--lossy", action="store_true", help="the ring with jitter and loss on every edge")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    _timed_stepping()
    if args.lossy:
        rows = lossy([int(x) for x in args.sizes.split(",")], args.stop, args.python_stop, args.repeat)
        if args.json:
            Path(args.json).write_text(json.dumps({"lossy_ring": rows}, indent=2))
        return
    steps, psteps = round(args.stop / STEP), round(args.python_stop / STEP)
    print(f"Kuramoto ring, delay {DELAY} s on every edge, step {STEP * 1e3:g} ms; µs per agent-step "
          f"(best of {args.repeat}); compiled and numpy {args.stop} s, Python loop {args.python_stop} s")
    print(f"{'N':>5} {'compiled':>9} {'per step':>9} {'set-up':>7} {'python':>8} {'batch':>8} {'c+batch':>8} "
          f"{'numpy':>7} {'compiled/numpy':>15} {'per step/numpy':>15} {'python/numpy':>13} {'batch/numpy':>12} "
          f"{'c+batch/numpy':>14} {'max |Δθ|':>9}")
    rows = []
    for n in [int(x) for x in args.sizes.split(",")] if args.repeat else []:    # --repeat 0: phases only
        best = {"compiled": np.inf, "stepping": np.inf, "python": np.inf, "batch": np.inf, "cbatch": np.inf,
                "numpy": np.inf}
        for _ in range(args.repeat):
            wall, run = run_cosim(ring_scenario(n, args.stop, "compiled", 100))
            assert run["engine"] == "compiled", run["engine_reason"]
            best["compiled"] = min(best["compiled"], wall)
            best["stepping"] = min(best["stepping"], run["stepping_s"])
            best["python"] = min(best["python"], run_cosim(ring_scenario(n, args.python_stop, "python", 100))[0])
            best["batch"] = min(best["batch"], run_cosim(ring_scenario(n, args.python_stop, "python", 100,
                                                                       batch=True))[0])
            wall, crun = run_cosim(ring_scenario(n, args.stop, "compiled", 100, batch=True,
                                                 plugin="pykuramoto:PyKuramoto"))
            assert crun["engine"] == "compiled" and "batch" in crun["controllers"]["c1"], crun["engine_reason"]
            assert np.array_equal(crun["final"], run["final"]), "the Python batch differs from the C law"
            best["cbatch"] = min(best["cbatch"], wall)
            wall, th = run_numpy(n, steps)
            best["numpy"] = min(best["numpy"], wall)
        dth = float(np.max(np.abs(run["final"] - th)))
        step_us = per_agent_step_us(best["stepping"], n, steps)
        row = {"n": n, "compiled": per_agent_step_us(best["compiled"], n, steps), "compiled_per_step": step_us,
               "setup_s": best["compiled"] - best["stepping"],
               "python": per_agent_step_us(best["python"], n, psteps),
               "batch": per_agent_step_us(best["batch"], n, psteps),
               "cbatch": per_agent_step_us(best["cbatch"], n, steps),
               "numpy": per_agent_step_us(best["numpy"], n, steps), "max_dtheta": dth}
        for k in ("compiled", "compiled_per_step", "python", "batch", "cbatch"):
            row[f"{k}_over_numpy"] = row[k] / row["numpy"]
        rows.append(row)
        print(f"{n:>5} {row['compiled']:>9.3f} {step_us:>9.3f} {row['setup_s']:>6.2f}s {row['python']:>8.2f} "
              f"{row['batch']:>8.2f} {row['cbatch']:>8.3f} {row['numpy']:>7.3f} {row['compiled_over_numpy']:>14.2f}× "
              f"{row['compiled_per_step_over_numpy']:>14.2f}× {row['python_over_numpy']:>12.0f}× "
              f"{row['batch_over_numpy']:>11.0f}× {row['cbatch_over_numpy']:>13.1f}× {dth:>9.1e}")
    result = {"ring": rows}
    if args.setup:
        result["setup"] = {}
        print(f"\nphases of the compiled ring, {args.setup} identical runs: min / median / max (s)")
        for n in [int(x) for x in args.sizes.split(",")]:
            phases = result["setup"][n] = setup_phases(n, args.setup)
            print(f"  N = {n}: " + ", ".join(
                f"{k} {min(v):.3g}/{float(np.median(v)):.3g}/{max(v):.3g}" for k, v in phases.items()))
    if args.profile:
        profile(100, 0.2)
    if args.memory:
        small, big = peak_memory(100, 100_000), peak_memory(100, 1_000_000)
        result["memory_mib"] = {"1e5_steps": small, "1e6_steps": big}
        print(f"\npeak RSS, 100 agents, recorded every 100 steps: 10⁵ steps {small:.0f} MiB, "
              f"10⁶ steps {big:.0f} MiB")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
