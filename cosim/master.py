"""The master: integer-tick stepping of plants, network and controllers.

Per macro step k → k+1 (docs/theory.md §1, docs/scenario.md "Jacobi and Gauss-Seidel"):

  1. plants due at k step from t_k to t_k + period·h
       Jacobi: every plant steps from the inputs set at t_k; a plant→plant connection
               therefore carries a one-step coupling delay (the input over [t_k, t_k+1)
               is the neighbour's output at t_k).
       Gauss-Seidel: plants step in order; right after a plant steps, its outputs go
               over zero-delay plant→plant links to the plants after it, which then
               step with the neighbour's output at t_k+1 (no coupling delay).
  2. at t_k+1: plant outputs are sampled (NaN/Inf stops the run) and sent on their links;
     a multi-rate plant only at its own communication points (its outputs hold between)
  3. the network delivers what is due at k+1
  4. controllers due at k+1 get their inputs (all submitted first, then collected, so
     remote controllers compute in parallel) and their outputs are sent
  5. due messages are delivered again (zero-delay controller → plant links) and plant
     inputs are set; they are held over the next step (zero-order hold)
  6. the recorder appends a row every `record_every` steps

Tick 0 runs steps 2–6 once after initialization, so t = 0 is a recorded row.
"""

from __future__ import annotations

import copy
import time as _time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .errors import RunFailure
from .host import ControllerHost
from .link import is_zero_delay
from .network import Network
from .resolve import Plan
from .runtime import Delivery


@dataclass
class LoopResult:
    status: str = "complete"            # complete | failed | interrupted
    error: dict | None = None
    ticks_done: int = 0
    loop_wall_s: float = 0.0
    plant_steps: int = 0
    timings: dict = field(default_factory=dict)


class Master:
    def __init__(self, plan: Plan, plants: list, hosts: list[ControllerHost], network: Network,
                 recorder, progress: Callable[[int], None] | None = None):
        self.plan = plan
        self.plants = plants
        self.hosts = hosts
        self.net = network
        self.rec = recorder
        self.progress = progress
        self.clock = plan.clock
        self.t0 = plan.start_time
        self.gauss_seidel = plan.scenario.simulation.algorithm == "gauss-seidel"
        self.record_every = plan.scenario.simulation.record_every * plan.step
        self.stop_requested = False
        from .kernel import eligible
        self.use_kernel, self.engine_note = eligible(plan, hosts, network)
        if plan.scenario.simulation.engine == "compiled" and not self.use_kernel:
            from .errors import BadInput
            raise BadInput(f"simulation.engine = \"compiled\" is not possible here: {self.engine_note}")
        self._index_links()
        self._index_record()
        from .inputs import bind_inputs
        self.feeds = bind_inputs(plan)     # [[input]] tables into plant inputs
        from .algebraic import LoopSolver
        self.loops = [LoopSolver(self, l) for l in plan.loops]
        self.loop_of = {s.idx[0]: s for s in self.loops}              # first plant → its loop
        self.in_loop = {i for s in self.loops for i in s.idx[1:]}     # stepped by the loop

    def loop_stats(self) -> list[dict]:
        """run.json "algebraic_loops": iterations spent on each loop."""
        return [{"loop": l.loop.name, "plants": l.loop.plants, "iterations": l.iterations}
                for l in self.loops]

    # -- static wiring ---------------------------------------------------------------------
    def _index_links(self) -> None:
        plan = self.plan
        pidx = {p.name: i for i, p in enumerate(plan.plants)}
        cidx = {c.name: i for i, c in enumerate(plan.controllers)}
        self.pidx, self.cidx = pidx, cidx
        # links out of each plant: (link index, positions of its variables in plant.outputs)
        self.plant_out: list[list[tuple[int, np.ndarray]]] = [[] for _ in plan.plants]
        self.ctrl_out: list[list[tuple[int, str]]] = [[] for _ in plan.controllers]
        # links into each plant: (link index, positions in plant.inputs)
        self.plant_in: dict[int, tuple[int, np.ndarray]] = {}
        self.slot_links: list[list[int]] = [[0] * len(c.slots) for c in plan.controllers]
        self.gs_links: list[list[int]] = [[] for _ in plan.plants]
        for l in plan.links:
            if l.src.kind == "plant":
                p = plan.plants[pidx[l.src.component]]
                pos = np.array([p.outputs.index(v) for v in l.src.names], dtype=int)
                self.plant_out[pidx[l.src.component]].append((l.index, pos))
            else:
                self.ctrl_out[cidx[l.src.component]].append((l.index, l.src.names[0]))
            if l.dst.kind == "plant":
                p = plan.plants[pidx[l.dst.component]]
                pos = np.array([p.inputs.index(n) for n in l.dst.names], dtype=int)
                self.plant_in[l.index] = (pidx[l.dst.component], pos)
                if l.src.kind == "plant" and is_zero_delay(l.delay) and l.loss is None:
                    self.gs_links[pidx[l.src.component]].append(l.index)
            else:
                self.slot_links[cidx[l.dst.component]][l.dst.slot] = l.index
        order = {n: i for i, n in enumerate(plan.order)}
        self.step_order = sorted(range(len(plan.plants)), key=lambda i: order[plan.plants[i].name])

    def _index_record(self) -> None:
        plan = self.plan
        self.rec_plant: list[tuple[int, int, int]] = []   # (column, plant, output position)
        self.rec_ctrl: list[tuple[int, int, str, int]] = []
        self.rec_text: list[tuple[int, int, int]] = []    # (text column, plant, position)
        for col, sig in enumerate(plan.record, start=1):
            comp, _, var = sig.partition(".")
            if comp in self.pidx:
                p = self.pidx[comp]
                spec = plan.plants[p]
                if var in spec.text_outputs:
                    self.rec_text.append((len(self.rec_text), p, spec.text_outputs.index(var)))
                    continue
                self.rec_plant.append((col, p, spec.outputs.index(var)))
            else:
                port, _, rest = var.partition("[")
                elem = int(rest[:-1]) if rest else 0
                self.rec_ctrl.append((col, self.cidx[comp], port, elem))
        self.row = np.zeros(1 + len(plan.record))
        self.text_row: list = [None] * len(self.rec_text)

    # -- the loop --------------------------------------------------------------------------
    def initialize(self) -> None:
        """Tick 0: sample, exchange and record once after the FMUs initialized."""
        self.outputs = [None] * len(self.plants)
        self.ctrl_values: list[dict[str, np.ndarray]] = [{} for _ in self.hosts]
        self.tick = 0
        self.result = LoopResult()
        for loop in self.loops:          # consistent initial values of algebraic loops
            loop.step(self.at(0), None)
        self._exchange(0, sent=set())

    def advance(self, until: int) -> None:
        """Step (in Python) until tick `until`, or until a stop is requested."""
        res = self.result
        step = self.plan.step
        while self.tick < until:
            if self.stop_requested:
                res.status = "interrupted"
                return
            sent = self._step_plants(self.tick, res)
            self.tick += step
            self._exchange(self.tick, sent)
            res.ticks_done = self.tick
            if self.progress is not None:
                self.progress(self.tick)

    def run(self) -> LoopResult:
        plan = self.plan
        t_loop = _time.perf_counter()
        self.result = res = LoopResult()
        try:
            self.initialize()
            res = self.result
            if self.use_kernel:
                from .kernel import CompiledLoop
                loop = CompiledLoop(self)
                try:
                    self.tick, res.plant_steps = loop.run(0, plan.stop // plan.step,
                                                          plan.scenario.simulation.flush_rows, self.progress)
                finally:
                    res.ticks_done = loop.ticks_done
                if res.ticks_done < plan.stop:
                    res.status = "interrupted"
            else:
                self.advance(plan.stop)
        except RunFailure as exc:
            res.status = "failed"
            res.error = exc.as_dict()
        except KeyboardInterrupt:
            res.status = "interrupted"
        except Exception as exc:  # noqa: BLE001 - a defect must still leave the rows and run.json
            t = self.at(getattr(self, "tick", 0))
            res.status = "failed"
            res.error = {"message": f"internal error at t = {t:g} s: {type(exc).__name__}: {exc}",
                         "time": t}
        res.loop_wall_s = _time.perf_counter() - t_loop
        return res

    # -- checkpoints -----------------------------------------------------------------------
    def checkpoint(self) -> dict:
        """The whole co-simulation state at the current tick: FMU states (where the FMUs
        can save them), the network's queues, held values, statistics and random streams,
        and the controllers' state (plug-ins that define `get_state`/`set_state`)."""
        states = []
        for p in self.plants:
            s = p.save()
            if s is None:
                raise RunFailure(f"plant {p.name!r} cannot save its FMU state (canGetAndSetFMUstate "
                                 "is false)", component=p.name)
            states.append(s)
        ctrls = []
        for h in self.hosts:
            try:
                ctrls.append(h.get_state())
            except NotImplementedError as exc:
                raise RunFailure(f"{exc} (checkpoints take in-process plug-ins with "
                                 "get_state/set_state)", component=h.name) from None
        return {"tick": self.tick, "plants": states, "network": self.net.snapshot(),
                "controllers": ctrls, "outputs": [None if o is None else o.copy() for o in self.outputs],
                "ctrl_values": copy.deepcopy(self.ctrl_values)}

    def rollback(self, cp: dict) -> None:
        """Return to a checkpoint; stepping on from it repeats the same numbers."""
        for p, s in zip(self.plants, cp["plants"]):
            p.restore(s)
        for h, s in zip(self.hosts, cp["controllers"]):
            h.set_state(s)
        self.net.restore(cp["network"])
        self.tick = cp["tick"]
        self.outputs = [None if o is None else o.copy() for o in cp["outputs"]]
        self.ctrl_values = copy.deepcopy(cp["ctrl_values"])
        for li in range(len(self.net.links)):
            self._apply(li)

    def at(self, tick: int) -> float:
        """The model time of a tick: start_time + tick·tick_s, from the integer."""
        return self.t0 + self.clock.time(tick)

    def _step_plants(self, k: int, res: LoopResult) -> set[int]:
        t = self.at(k)
        sent: set[int] = set()
        for i in self.step_order:
            spec = self.plan.plants[i]
            if k % spec.period or i in self.in_loop:
                continue
            loop = self.loop_of.get(i)
            if loop is not None:
                loop.step(t, self.clock.time(spec.period))
                res.plant_steps += len(loop.idx)
                for j in loop.idx:
                    self._hand_on(j, k, sent)
                continue
            self.plants[i].do_step(t, self.clock.time(spec.period))
            res.plant_steps += 1
            # a multi-rate plant is at its next communication point only after `period`:
            # its fresh outputs must wait for it (the exchange samples it then)
            if self.gauss_seidel and self.gs_links[i] and spec.period == self.plan.step:
                self._hand_on(i, k, sent)
        return sent

    def _hand_on(self, i: int, k: int, sent: set[int]) -> None:
        """Gauss-Seidel: the fresh outputs of plant i go to the plants after it, within
        this step."""
        self._sample(i, k + self.plan.step)
        sent.add(i)
        for li in self.gs_links[i]:
            self.net.deliver(k + self.plan.step, only=li)
            self._apply(li)

    def _sample(self, i: int, tick: int) -> None:
        y = self.plants[i].read()
        self.plants[i].check_outputs(y, self.at(tick))
        self.outputs[i] = y
        for li, pos in self.plant_out[i]:
            self.net.send(li, tick, y[pos])

    def _apply(self, li: int) -> None:
        target = self.plant_in.get(li)
        if target is None:
            return
        held = self.net.links[li].held
        if held is not None:
            self.plants[target[0]].write(target[1], held)

    def _exchange(self, tick: int, sent: set[int]) -> None:
        t = self.at(tick)
        for i, spec in enumerate(self.plan.plants):
            # a plant is sampled at its own communication points only; between them its
            # FMU is already at the end of its step, which must not leak out early
            if i not in sent and tick % spec.period == 0:
                self._sample(i, tick)
        changed = self.net.deliver(tick)
        due = [j for j, c in enumerate(self.plan.controllers) if tick % c.period == 0]
        links = self.net.links
        for j in due:
            host = self.hosts[j]
            if host.reads_links:        # a batch member (cosim.batch): no Delivery per agent
                host.submit(tick, t, None)
                continue
            slot_links = self.slot_links[j]
            host.submit(tick, t, Delivery([links[li].held for li in slot_links],
                                          [links[li].active(tick) for li in slot_links]))
        for j in due:
            out = self.hosts[j].collect()
            self.ctrl_values[j] = out
            for li, port in self.ctrl_out[j]:
                self.net.send(li, tick, out[port])
        changed += self.net.deliver(tick)
        for li in (changed if tick else range(len(links))):
            self._apply(li)
        for f in self.feeds:
            if tick % self.plan.plants[f.plant].period == 0:
                self.plants[f.plant].write(f.positions, f.at(t))
        if tick % self.record_every == 0:
            self._record(t)

    def _record(self, t: float) -> None:
        row = self.row
        row[0] = t
        outs = self.outputs
        for col, p, pos in self.rec_plant:
            row[col] = outs[p][pos]
        for col, j, port, elem in self.rec_ctrl:
            v = self.ctrl_values[j].get(port)
            row[col] = v[elem] if v is not None else np.nan
        if self.rec_text:
            texts = {}
            for k, p, pos in self.rec_text:
                if p not in texts:
                    texts[p] = self.plants[p].read_text()
                self.text_row[k] = texts[p][pos]
            self.rec.append(row, self.text_row)
        else:
            self.rec.append(row)
