"""Shipped scenarios, the Python loop against the compiled loop, side by side in one run.

For each scenario (relative to scenarios/; `name.toml@key=value@...` adds overrides) both
engines run the same simulated time; reported are the loop's wall time (`loop_wall_s`:
tick 0, binding and stepping — not the FMU build or the report), best of `--repeat`, the
speed-up, and whether results.parquet and the link/bus/node statistics are equal (they
must be: the command exits 1 otherwise). This is the figure for runs whose links the
Python network carries from inside the compiled loop (CAN, jitter, loss) and for
plug-ins stepped in Python from it (scattering, teleoperation).

    python benchmarks/bench_engines.py [--repeat 3] [--stop 20] [scenario ...]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
JITTER = '{model="jitter",mean=0.05,std=0.02}'
DEFAULT = ["networks/ex3_can_load.toml",
           f"chopra_spong/kuramoto_identical.toml@agents.graph.delay={JITTER}",
           'chopra_spong/kuramoto_identical.toml@agents.graph.loss={model="bernoulli",p=0.2}@agents.graph.delay=0.05',
           f"chopra_spong/ex2_pendula_sync.toml@agents.graph.delay={JITTER}",
           "chopra_spong/scattering_integrators.toml", "teleop/wave_jitter.toml"]
SAME_KEYS = ("links", "buses", "nodes")


def run(entry: str, engine: str, stop: float | None, out: Path):
    from cosim.run import run_scenario
    scenario, *sets = entry.split("@")
    sets += [f"simulation.engine={engine}"] + ([f"simulation.stop_time={stop}"] if stop else [])
    res = run_scenario(SCENARIOS / scenario, out, plots=False, overrides=sets)
    if res.status != "complete":
        raise SystemExit(f"{scenario} ({engine}): {res.status}: {res.run['error']}")
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="*", default=DEFAULT)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--stop", type=float, default=None, help="simulated seconds (default: the scenario's)")
    args = ap.parse_args(argv)
    print("| scenario | simulated | Python loop (s) | compiled loop (s) | speed-up | bytes equal | engine of auto |")
    print("|---|---:|---:|---:|---:|---|---|")
    bad = 0
    for sc in args.scenarios:
        best = {}
        with tempfile.TemporaryDirectory() as d:
            for r in range(args.repeat):
                for engine in ("python", "compiled"):
                    res = run(sc, engine, args.stop, Path(d) / f"{engine}{r}")
                    best[engine] = min(best.get(engine, (1e9,))[0], res.run["loop_wall_s"]), res
            py, cc = best["python"][1], best["compiled"][1]
            same = (py.out_dir / "results.parquet").read_bytes() == (cc.out_dir / "results.parquet").read_bytes() \
                and all(py.run.get(k) == cc.run.get(k) for k in SAME_KEYS)
            auto = run(sc, "auto", args.stop, Path(d) / "auto").run
        bad += not same
        t_py, t_cc = best["python"][0], best["compiled"][0]
        why = auto["engine"] + (f" ({auto['engine_reason']})" if auto["engine_reason"] else "")
        print(f"| {sc} | {cc.run['time_reached']:g} s | {t_py:.3f} | "
              f"{t_cc:.3f} | {t_py / t_cc:.1f}× | {'yes' if same else 'NO'} | {why} |", flush=True)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
