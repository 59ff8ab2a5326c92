"""`cosim` command line: build, orchestrate, sweep, check, info, controller, report, export, scenarios.

Exit codes: 0 success, 2 bad input (scenario, arguments, FMU), 1 failure during the run.
A user error prints one line; `--debug` shows the traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from .errors import BadInput, CosimError

EXAMPLES = {
    "build": "cosim build pendulum point_mass",
    "orchestrate": "cosim orchestrate scenarios/pendulum.toml --out runs/pendulum --set plant.p1.parameters.L=2",
    "sweep": "cosim sweep scenarios/chopra_spong/ex3_delayed_tracking.toml --vary agents.controller.parameters.K=0.5,1,2 --out runs/sweep\n"
             "         cosim sweep scenarios/chopra_spong/naive_delayed_spring.toml --find-critical agents.graph.delay "
             "--between 0.05,1.0 --tol 0.005 --out runs/critical",
    "check": "cosim check scenarios/chopra_spong/ex1_point_masses.toml",
    "controller": "cosim controller --endpoint tcp/127.0.0.1:7447 --run-id RUN --name c1",
    "report": "cosim report runs/pendulum",
    "info": "cosim info pendulum --fmi 3     cosim info path/to/model.fmu",
    "export": "cosim export runs/pendulum --csv",
    "scenarios": "cosim scenarios",
}


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.print_usage(sys.stderr)
        print(f"cosim: {message}", file=sys.stderr)
        raise SystemExit(2)


_COMMON = argparse.ArgumentParser(add_help=False)
_COMMON.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks")


def _positive_int(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{n} must be at least 1")
    return n


def _sub(subs, name: str, help: str):
    return subs.add_parser(name, help=help, description=help, epilog=f"example: {EXAMPLES[name]}",
                           parents=[_COMMON])


def make_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="cosim", description="Co-simulation workbench for networked, passivity-based control.")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    subs = p.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="COMMAND",
                            help="`cosim COMMAND --help` shows its options and an example")

    b = _sub(subs, "build", "build the plant FMUs in fmus/ (all, or the named ones) and print each .fmu path")
    b.add_argument("models", nargs="*", metavar="MODEL",
                   help="built-in model names (folders of fmus/); default: all")
    b.add_argument("--fmi", type=int, choices=(2, 3), action="append", help="FMI version(s) (default both)")
    b.add_argument("--out", metavar="DIR", default=None,
                   help="also copy the FMUs into DIR as prebuilt FMUs, for a machine without a C "
                        "compiler (there: COSIM_PREBUILT_FMUS=DIR)")

    o = _sub(subs, "orchestrate", "run one scenario; write results.parquet, run.json and plots to DIR")
    o.add_argument("scenario", help="the scenario file (TOML)")
    o.add_argument("--out", default=None, help="results folder (default runs/<scenario name>)")
    o.add_argument("--carrier", choices=("inproc", "zenoh", "can"), default=None,
                   help="what carries the messages of process = true controllers (default: "
                        "network.carrier of the scenario); results are identical for every carrier")
    o.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario value (dotted path), e.g. network.delay=0.5")
    o.add_argument("--all-processes", action="store_true",
                   help="with --carrier zenoh|can: run every controller as its own process over the "
                        "carrier, not only those marked process = true")
    o.add_argument("--quiet", action="store_true", help="no progress bar")

    s = _sub(subs, "sweep", "run a grid of scenario variants in parallel; one row of metrics per run")
    s.add_argument("scenario", help="the scenario file (TOML)")
    s.add_argument("--vary", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="a dotted key (as for --set) and its values: V1,V2,… (TOML; commas inside "
                        "quotes or brackets do not split), LO:HI:STEP or logspace(A,B,N); several "
                        "--vary span a grid, e.g. agents.controller.parameters.K=0.5:2:0.5; "
                        "KEY1+KEY2=… varies several keys in lockstep")
    s.add_argument("--find-critical", metavar="KEY[+KEY2]", default=None,
                   help="find by bisection the value of KEY where the verdict changes (with "
                        "--between; with --vary: at every point of their grid)")
    s.add_argument("--between", metavar="LO,HI", default=None,
                   help="the bracket of --find-critical; its two ends must give different verdicts")
    s.add_argument("--tol", type=float, default=None,
                   help="--find-critical bisects on the lattice LO + k·TOL (default 1e-3 of "
                        "--between); use a multiple of the step for a delay")
    s.add_argument("--verdict", metavar="LABEL", default=None,
                   help="--find-critical: the boundary of the runs whose verdict is LABEL (e.g. "
                        "diverged); default: of those with the low end's verdict")
    s.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario value in every run (dotted path)")
    s.add_argument("--workers", type=_positive_int, default=None, help="processes (default: cores)")
    s.add_argument("--executor", default="pool", metavar="pool|dask[=ADDRESS]",
                   help="where the runs go: a local process pool (default), or a Dask distributed "
                        "scheduler at ADDRESS (plain dask: a LocalCluster on 127.0.0.1)")
    s.add_argument("--resume", action="store_true",
                   help="take the rows of runs already complete in --out with the same scenario")
    s.add_argument("--keep", choices=("results", "failed", "none"), default="none",
                   help="which runs keep results.parquet, energy.parquet and plots (every run "
                        "keeps run.json; default none)")
    s.add_argument("--out", required=True, help="sweep folder: sweep.parquet, runs/<id>/, report.html")

    c = _sub(subs, "check", "validate a scenario; report the graph's hypotheses and which theorems apply")
    c.add_argument("scenario", help="the scenario file (TOML)")
    c.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario value (dotted path), e.g. network.delay=0.5")

    i = _sub(subs, "info", "show an FMU's interfaces, default experiment and variables (type, "
                           "causality, start, unit) and how cosim records them")
    i.add_argument("fmu", metavar="FMU|MODEL", help="a .fmu file or a built-in model name")
    i.add_argument("--fmi", type=int, choices=(2, 3), default=None,
                   help="FMI version of a built-in model (default 2)")

    k = _sub(subs, "controller", "host one plug-in controller as its own process")
    try:
        from .controller_cli import add_controller_arguments
        add_controller_arguments(k)
    except ImportError:
        k.add_argument("args", nargs="*")

    r = _sub(subs, "report", "plots and an HTML report of a run or a sweep")
    r.add_argument("dir", help="a run folder (run.json) or a sweep folder (sweep.parquet)")

    e = _sub(subs, "export", "write the Parquet tables of a run or sweep folder as CSV, for tools "
                             "that do not read Parquet")
    e.add_argument("dir", help="a run folder (results.parquet, energy.parquet) or a sweep folder")
    e.add_argument("--csv", action="store_true", required=True, help="the format: CSV, one header line")
    e.add_argument("--out", metavar="DIR", default=None, help="where the .csv files go (default: DIR itself)")

    _sub(subs, "scenarios", "list the scenarios shipped with cosim (orchestrate, check and sweep "
                            "take these names from any folder)")
    return p


def cmd_build(args) -> int:
    from .build import build_models, export_prebuilt
    versions = tuple(args.fmi) if args.fmi else (2, 3)
    paths = build_models(args.models or None, fmi_versions=versions)
    if args.out:
        paths = export_prebuilt(paths, Path(args.out))
    for path in paths:
        print(path)
    return 0


class _Progress:
    """A rich progress bar over simulated time, with wall time and real-time factor."""

    def __init__(self, plan, enabled: bool):
        self.enabled = enabled
        self.plan = plan
        self.last = 0.0
        if not enabled:
            return
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
        self.bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                            TextColumn("t = {task.fields[t]:.3f} / {task.total:.3f} s"),
                            TimeElapsedColumn(), TextColumn("RTF {task.fields[rtf]:.2f}"),
                            transient=False)
        self.start = time.perf_counter()
        self.task = self.bar.add_task(Path(plan.source).stem, total=plan.clock.time(plan.stop),
                                      t=0.0, rtf=0.0)
        self.bar.start()

    def __call__(self, tick: int) -> None:
        now = time.perf_counter()
        if now - self.last < 0.1 and tick < self.plan.stop:
            return
        self.last = now
        t = self.plan.clock.time(tick)
        wall = now - self.start
        self.bar.update(self.task, completed=t, t=t, rtf=t / wall if wall > 0 else 0.0)

    def close(self):
        if self.enabled:
            self.bar.stop()


def cmd_orchestrate(args) -> int:
    from .resolve import resolve
    from .run import run_plan
    from .scenario import load_scenario
    scenario, raw = load_scenario(args.scenario, args.set)
    carrier = args.carrier or scenario.network.carrier
    scenario.network.carrier = carrier
    plan = resolve(scenario, args.scenario, raw)
    out = Path(args.out) if args.out else Path("runs") / Path(args.scenario).stem
    progress = _Progress(plan, sys.stderr.isatty() and not args.quiet)
    try:
        result = run_plan(plan, out, raw, carrier, progress if progress.enabled else None,
                          args.all_processes)
    finally:
        progress.close()
    run = result.run
    verdict = run.get("metrics", {}).get("verdict")
    line = (f"{result.status}: {run['time_reached']:g} s simulated, {run['rows']} rows, "
            f"loop {run['loop_wall_s']:.3f} s → {out}")
    if verdict:
        line += f"  verdict: {verdict}"
    print(line)
    if result.status == "failed":
        print(f"cosim: run failed: {run['error']['message']}", file=sys.stderr)
        if args.debug and run["error"].get("traceback"):     # a plug-in's own traceback
            print(run["error"]["traceback"], file=sys.stderr, end="")
        return 1
    if result.status == "interrupted":
        return 130
    return 0


def cmd_check(args) -> int:
    from .resolve import delay_note, resolve
    from .scenario import load_scenario
    scenario, raw = load_scenario(args.scenario, args.set)
    plan = resolve(scenario, args.scenario, raw)
    from .plant import probe
    try:
        probe(plan)                       # the FMUs themselves judge parameters and starts
        for c in plan.controllers:        # and each plug-in its own construction
            try:
                c.cls(c.params)
            except Exception as exc:  # noqa: BLE001
                raise BadInput(f"controller[{c.name}]: plug-in {c.plugin!r} cannot be created with "
                               f"its parameters: {type(exc).__name__}: {exc}") from None
        from .inputs import bind_inputs
        feeds = bind_inputs(plan)
    except BadInput as exc:
        raise BadInput(f"{args.scenario}: {exc}") from None
    print(f"{args.scenario}: valid — {plan.clock.time(plan.stop):g} s in steps of "
          f"{plan.clock.time(plan.step):g} s ({plan.scenario.simulation.algorithm})")
    print("plants:")
    for p in plan.plants:
        print(f"  {p.name:10s} {p.fmu_path.name} (FMI {p.fmi_version}, {p.interface}) "
              f"inputs {p.inputs} outputs {p.outputs}")
    if plan.controllers:
        print("controllers:")
        for c in plan.controllers:
            where = "process" if c.process else "in-process"
            print(f"  {c.name:10s} {c.plugin} ({where}) params {c.params}")
            for line in _check_notes(plan, c, args.scenario):
                print(f"      {line}")
    if feeds:
        print("inputs:")
        for spec in plan.scenario.input:
            print(f"  {spec.file} ({spec.interpolation}) → "
                  + ", ".join(f"{c} → {t}" for c, t in _input_pairs(spec)))
    print("connections:")
    for l in plan.links:
        delay = "local" if l.local else (l.delay if l.delay is not None else 0)
        if hasattr(delay, "model_dump"):
            delay = delay.model_dump()
        note = delay_note(plan, l)
        print(f"  {l.name}  delay {delay}" + (f"\n      {note}" if note else ""))
    if plan.agents is not None:
        try:
            from .hypotheses import check_plan
            print(check_plan(plan).format())
        except ImportError:
            pass
    return 0


def _input_pairs(spec) -> list[tuple[str, str]]:
    if spec.columns is None:
        return [("every column", "the plant input it names")]
    return [(c, t if isinstance(t, str) else ", ".join(t)) for c, t in spec.columns.items()]


def _check_notes(plan, c, source) -> list[str]:
    """The plug-in's own `check_notes` for its parameters and its plant's scenario values."""
    from .resolve import check_plant_notes
    plant = next((p for p in plan.plants if p.name == c.plant), None)
    return check_plant_notes(c.cls, c.params, plant, f"{source}: controller[{c.name}].parameters",
                             c.plugin, c.plant)


def cmd_sweep(args) -> int:
    from .sweep import run_sweep
    return run_sweep(args.scenario, args.vary, args.set, args.out, args.workers,
                     args.find_critical, args.between, args.tol, args.verdict, args.executor,
                     args.resume, args.keep)


def cmd_report(args) -> int:
    from .report import make_report
    path = make_report(Path(args.dir))
    print(path)
    return 0


def cmd_info(args) -> int:
    from .fmu_info import fmu_file, info_text
    sys.stdout.write(info_text(fmu_file(args.fmu, args.fmi)))
    return 0


def cmd_export(args) -> int:
    from .export import export_csv
    for path in export_csv(Path(args.dir), Path(args.out) if args.out else None):
        print(path)
    return 0


def cmd_scenarios(args) -> int:
    from .scenario import load_raw
    from .shipped import data_dir, scenarios
    root = data_dir("scenarios")
    for name in scenarios():
        description = str(load_raw(root / name.removeprefix("scenarios/")).get("description", ""))
        print(f"{name:55s} {description.splitlines()[0] if description else ''}")
    return 0


def cmd_controller(args) -> int:
    from .controller_cli import controller_main
    return controller_main(args)


COMMANDS = {"build": cmd_build, "orchestrate": cmd_orchestrate, "check": cmd_check,
            "sweep": cmd_sweep, "report": cmd_report, "controller": cmd_controller,
            "export": cmd_export, "scenarios": cmd_scenarios, "info": cmd_info}


def main(argv: list[str] | None = None) -> int:
    code = 0
    try:
        try:
            code = _run(argv)
        except SystemExit as exc:   # argparse's --help and usage errors exit from inside
            if not isinstance(exc.code, (int, type(None))):
                raise
            code = exc.code or 0
        sys.stdout.flush()          # a closed pipe shows up here, not at interpreter exit
    except BrokenPipeError:
        # the reader went away (`cosim check … | head`): stop quietly with the usual code;
        # stdout goes to devnull so the interpreter's final flush does not raise again
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    return code


def _run(argv: list[str] | None) -> int:
    parser = make_parser()
    args = parser.parse_args(argv)
    if isinstance(getattr(args, "scenario", None), str):
        from .shipped import scenario_file
        args.scenario = scenario_file(args.scenario)    # a shipped one also from any folder
    try:
        return COMMANDS[args.command](args)
    except CosimError as exc:
        if args.debug:
            raise
        print(f"cosim: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("cosim: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
