"""One run from scenario to results folder: the orchestration of all stages.

scenario → plan (cosim.resolve) → plants, controller hosts, network → master loop →
recorder → metrics → run.json and plots. Whatever happens in the loop, the recorder is
closed and run.json written, so a failed or interrupted run keeps its rows and says why.
"""

from __future__ import annotations

import gc
import json
import platform
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from . import __version__
from .batch import batch_hosts, bind_to_network
from .controller import Context
from .errors import BadInput, RunFailure
from .host import InProcessHost
from .master import LoopResult, Master
from .net_build import build_network
from .plant import start_plants
from .recorder import Recorder
from .resolve import Plan, record_types, resolve
from .runtime import ControllerRuntime
from .scenario import load_scenario


@dataclass
class RunResult:
    status: str
    out_dir: Path
    run: dict

    @property
    def results(self) -> Path:
        return self.out_dir / "results.parquet"


def make_runtime(plan: Plan, c) -> ControllerRuntime:
    ctx = Context(name=c.name, step=plan.clock.time(c.period), start_time=plan.start_time,
                  seed=plan.scenario.simulation.seed, plant=c.plant, agent=c.agent,
                  n_agents=plan.agents["n"] if plan.agents else None)
    return ControllerRuntime(c.name, c.cls, c.params, c.slots, ctx, c.transforms, c.sizes)


def versions(plan: Plan) -> dict:
    import fmpy
    import pyarrow
    v = {"cosim": __version__, "python": platform.python_version(), "fmpy": fmpy.__version__,
         "numpy": np.__version__, "pyarrow": pyarrow.__version__, "fmus": {}}
    for p in plan.plants:
        v["fmus"][p.name] = {"path": str(p.fmu_path), "fmi": p.md.fmiVersion, "guid": p.md.guid,
                             "generation_tool": p.md.generationTool, "interface": p.interface}
    return v


def describe(plan: Plan) -> dict:
    return {
        "tick_s": plan.clock.tick, "step_ticks": plan.step, "stop_ticks": plan.stop,
        "algorithm": plan.scenario.simulation.algorithm, "order": plan.order,
        "plants": [{"name": p.name, "fmu": str(p.fmu_path), "interface": p.interface,
                    "period_ticks": p.period, "parameters": p.parameters, "start": p.start}
                   for p in plan.plants],
        "controllers": [{"name": c.name, "plugin": c.plugin, "process": c.process,
                         "period_ticks": c.period, "parameters": _jsonable(c.params)}
                        for c in plan.controllers],
        "links": [{"name": l.name, "size": l.size, "local": l.local,
                   "initial_history": l.initial_history,
                   "delay": _jsonable(l.delay), "loss": _jsonable(l.loss),
                   **({"send": _jsonable(l.send)} if l.send is not None else {})} for l in plan.links],
        "initial_history": plan.scenario.network.initial_history,
        **({"buses": _jsonable(plan.scenario.network.buses)} if plan.scenario.network.buses else {}),
        **({"nodes": _jsonable(plan.scenario.network.nodes)} if plan.scenario.network.nodes else {}),
        "agents": plan.agents,
    }


def _jsonable(x):
    if hasattr(x, "model_dump"):
        return x.model_dump()
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, float) and not np.isfinite(x):
        return str(x)
    return x


def place_controllers(plan: Plan, carrier: str, all_processes: bool = False) -> None:
    """Decide where each controller runs before anything starts.

    `carrier = "inproc"` runs every controller in the orchestrator (also those marked
    `process = true`). A network carrier runs the marked ones as processes over it — or
    every one with `all_processes` — and refuses a scenario in which nothing would travel
    over the carrier the user asked for, rather than silently running in-process."""
    if carrier == "inproc":
        if all_processes:
            raise BadInput("--all-processes needs a network carrier: add --carrier zenoh or --carrier can")
        return
    if all_processes:
        for c in plan.controllers:
            c.process = c.process or True       # a process group stays one
    if not any(c.process for c in plan.controllers):
        what = "has no controllers" if not plan.controllers else "marks no controller `process = true`"
        raise BadInput(f"{plan.source}: --carrier {carrier}: the scenario {what}, so nothing would run "
                       f"over {carrier}" + ("" if not plan.controllers else
                       "; mark the controllers that should run as their own processes "
                       "(`process = true` in [[controller]] or [agents.controller]), or add "
                       "--all-processes to run every controller over the carrier"))


def placement(plan: Plan, carrier: str) -> dict:
    """run.json "controllers": where each controller ran and over what."""
    remote = carrier != "inproc"
    return {c.name: {"plugin": c.plugin,
                     "ran": "process" if c.process and remote else "in-process",
                     "over": carrier if c.process and remote else None,
                     **({"process_group": c.process} if isinstance(c.process, str) and remote else {})}
            for c in plan.controllers}


def make_hosts(plan: Plan, carrier: str, out_dir: Path, network=None) -> tuple[list, object | None, list]:
    """Controller hosts: in-process, or remote processes over the carrier (their logs in
    `<out>/controllers/`); in-process agents of a vectorized plug-in share a batch
    (cosim.batch) unless `agents.controller.batch = false` or the compiled loop runs their
    law itself. Returns (hosts, session, batches)."""
    if carrier == "inproc":
        hosts, session = [InProcessHost(make_runtime(plan, c)) for c in plan.controllers], None
    else:
        from .remote_host import make_remote_hosts   # noqa: PLC0415 - carriers load only when asked for
        hosts, session = make_remote_hosts(plan, carrier, make_runtime, out_dir)
    batch = plan.agents is not None and plan.scenario.agents.controller.batch
    if batch and network is not None:
        from .kernel import takes_per_agent
        batch = not takes_per_agent(plan, hosts, network)
    hosts, groups = batch_hosts(hosts, batch)
    return hosts, session, groups


def run_plan(plan: Plan, out_dir: Path, raw: dict, carrier: str,
             progress: Callable[[int], None] | None = None, all_processes: bool = False,
             plots: bool = True) -> RunResult:
    place_controllers(plan, carrier, all_processes)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BadInput(f"--out {str(out_dir)!r}: cannot create the results folder: "
                       f"{exc.strerror}") from None
    # a folder reused for another run must not keep the previous run's files
    for old in ["results.parquet", "run.json", "report.html", LEDGER_FILE,
                *[p.name for p in out_dir.glob("*.png")]]:
        (out_dir / old).unlink(missing_ok=True)
    t_start = time.perf_counter()
    run = {"scenario": _jsonable(raw), "source": plan.source, "seed": plan.scenario.simulation.seed,
           "carrier": carrier, "controllers": placement(plan, carrier),
           "versions": versions(plan), "resolved": describe(plan),
           "status": "running", "error": None}
    rec = Recorder(out_dir / "results.parquet", plan.record, plan.scenario.simulation.flush_rows,
                   record_types(plan))
    # a first run.json: a folder whose run was killed says "running" until recovered
    (out_dir / "run.json").write_text(json.dumps(_jsonable(run), indent=2, default=str))
    plants, hosts, session = [], [], None
    res = LoopResult()
    master = None
    bad_input = None
    old_handler = None
    try:
        network = build_network(plan)
        start_plants(plan.plants, plan.start_time, plants)
        hosts, session, batches = make_hosts(plan, carrier, out_dir, network)
        bind_to_network(batches, plan, network)
        for g in batches:        # run.json says which agents one plug-in call stepped
            for name in g.names:
                run["controllers"][name]["batch"] = g.label
        if session is not None:   # where controllers connect, known before the run starts
            run["remote"] = session.describe()
            (out_dir / "run.json").write_text(json.dumps(_jsonable(run), indent=2, default=str))
        started = []
        for h in hosts:
            h.start()
            started.append(h)
        # what is set up lives until the run ends (for 1000 agents ~600k objects, most of
        # them fmpy's FMI function wrappers): out of the collector's full passes, which
        # would otherwise traverse it all (0.4-0.7 s each) wherever they land in the loop
        gc.freeze()
        master = Master(plan, plants, hosts, network, rec, progress)
        old_handler = _install_sigterm(master)
        res = master.run()
        network.finish()
        # which loop stepped the plants, and why not the compiled one (e.g. no C compiler)
        run["engine"] = "compiled" if master.use_kernel else "python"
        run["engine_reason"] = master.engine_note or None
        if master.loops:
            run["algebraic_loops"] = master.loop_stats()
        run["links"] = network.stats()
        if network.media:
            run["buses"] = network.media_stats()
        if network.nodes:
            run["nodes"] = network.node_stats()
    except RunFailure as exc:
        res.status, res.error = "failed", exc.as_dict()
    except BadInput as exc:      # e.g. an FMU that rejects its parameters: exit code 2
        msg = str(exc) if str(exc).startswith(plan.source) else f"{plan.source}: {exc}"
        res.status, res.error = "failed", {"message": msg, "bad_input": True}
        bad_input = BadInput(msg)
    except KeyboardInterrupt:
        res.status = "interrupted"
    except Exception as exc:  # noqa: BLE001 - whatever happens, run.json says so
        res.status, res.error = "failed", {"message": f"internal error: {type(exc).__name__}: {exc}"}
    finally:
        gc.unfreeze()
        if old_handler is not None:
            signal.signal(signal.SIGTERM, old_handler)
        for h in hosts:
            try:
                h.stop()
            except Exception:  # noqa: BLE001 - a host that cannot stop must not lose the rows
                pass
        if session is not None:
            try:
                run["carrier_stats"] = session.stats().get("carrier")
            except Exception:  # noqa: BLE001 - statistics must not lose the rows
                pass
            session.close()
        for p in plants:
            p.stop()
        rec.close()
    run["status"] = res.status
    run["error"] = res.error
    run["ticks_done"] = res.ticks_done
    run["time_reached"] = plan.start_time + plan.clock.time(res.ticks_done)
    run["rows"] = rec.rows
    run["plant_steps"] = res.plant_steps
    run["loop_wall_s"] = res.loop_wall_s
    run["host_stats"] = {h.name: h.stats() for h in hosts if h.stats()}
    run["metrics"] = _metrics(plan, out_dir, run)
    run["wall_s"] = time.perf_counter() - t_start
    (out_dir / "run.json").write_text(json.dumps(_jsonable(run), indent=2, default=str))
    if bad_input is not None:
        raise bad_input
    if plots:
        _plots(plan, out_dir)
    return RunResult(res.status, out_dir, run)


def _install_sigterm(master: Master):
    """SIGTERM stops the loop like Ctrl-C: rows kept, run marked interrupted."""
    def handler(signum, frame):
        master.stop_requested = True
    try:
        return signal.signal(signal.SIGTERM, handler)
    except ValueError:      # not the main thread
        return None


METRIC_ROWS = 200_000
LEDGER_FILE = "energy.parquet"


def _write_ledger(path: Path, columns: dict) -> None:
    """The law's Lyapunov function and each of its terms over the (decimated) record."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    pq.write_table(pa.table({k: np.ascontiguousarray(v, dtype=float) for k, v in columns.items()}), path)


def _metrics(plan: Plan, out_dir: Path, run: dict) -> dict:
    try:
        from .metrics import compute_metrics, controller_infos, info_from_plan, plain_metrics
    except ImportError:
        return {}
    try:
        from .recorder import load_results
        # long runs are decimated for the metrics: memory stays bounded by METRIC_ROWS
        table = load_results(out_dir, None, METRIC_ROWS)
        ledger: dict = {}
        info = info_from_plan(plan)
        if info is None:      # a plain [[controller]] run: the laws that opt in answer
            metrics = plain_metrics(table, controller_infos(plan), ledger, run["status"])
        else:
            metrics = compute_metrics(table, info, run["status"], run["time_reached"], ledger)
        if ledger:
            _write_ledger(out_dir / LEDGER_FILE, ledger)
        return metrics
    except Exception as exc:  # noqa: BLE001 - metrics must never lose a run's results
        return {"error": f"metrics failed: {type(exc).__name__}: {exc}"}


def _plots(plan: Plan, out_dir: Path) -> None:
    try:
        from .plots import plot_run
        plot_run(plan, out_dir)
    except Exception as exc:  # noqa: BLE001 - a plot must never fail a run
        print(f"cosim: plotting failed: {exc}", file=sys.stderr)


def run_scenario(path: str | Path, out_dir: str | Path, overrides=(), carrier: str | None = None,
                 progress: Callable[[int], None] | None = None, all_processes: bool = False,
                 plots: bool = True) -> RunResult:
    """Load, resolve and run one scenario; the library entry point behind `cosim orchestrate`."""
    scenario, raw = load_scenario(path, list(overrides))
    if carrier is not None:
        scenario.network.carrier = carrier
    plan = resolve(scenario, path, raw)
    return run_plan(plan, Path(out_dir), raw, scenario.network.carrier, progress, all_processes, plots)
