"""Faults of controller processes become a RunFailure naming the controller; processes
never outlive the orchestrator. Each test stops what it starts, bounded in time."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from cosim.controller import Context
from cosim.errors import RunFailure
from cosim.protocol import Timeouts
from cosim.remote_host import RemoteControllers
from cosim.runtime import Delivery, Slot
from plugins_for_tests import TESTS

SLOTS = [Slot("x", 1, "p1")]
CARRIERS = ["zenoh", "can"]
P = "plugins_for_tests:"


def remote(carrier, run_id, **kw) -> RemoteControllers:
    """RemoteControllers whose controller processes find the tests' plug-ins."""
    return RemoteControllers(carrier, run_id, plugin_path=[TESTS], **kw)


def fast(step=5.0, connect=30.0, idle=10.0):
    return Timeouts(step=step, connect=connect, setup=30.0, idle=idle, heartbeat=0.5, stop=2.0)


def run_ticks(h, n, dt=0.01):
    for k in range(n):
        h.submit(k, k * dt, Delivery([np.array([1.0])], [True]))
        h.collect()


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:                                   # a zombie child of ours is not alive
        done, _ = os.waitpid(pid, os.WNOHANG)
        return done == 0
    except ChildProcessError:
        return True


@pytest.mark.parametrize("carrier", CARRIERS)
def test_controller_process_killed_mid_run(carrier):
    with remote(carrier, "killed", timeouts=fast()) as rc:
        h = rc.add("c1", P + "Dies", {"at": 0.05}, SLOTS, Context("c1", 0.01, 0.0, 1))
        h.start()
        t0 = time.monotonic()
        with pytest.raises(RunFailure) as e:
            run_ticks(h, 100)
        assert time.monotonic() - t0 < 4.0                  # noticed before the step timeout
        assert e.value.component == "c1" and "'c1'" in str(e.value)
        assert "t = 0.05" in str(e.value)
    assert h.process.returncode == -signal.SIGKILL


@pytest.mark.parametrize("carrier", CARRIERS)
def test_controller_that_hangs_times_out(carrier):
    t_close = None
    with remote(carrier, "hangs", timeouts=fast(step=1.5)) as rc:
        h = rc.add("c1", P + "Hang", {"at": 0.03}, SLOTS, Context("c1", 0.01, 0.0, 1))
        h.start()
        t0 = time.monotonic()
        with pytest.raises(RunFailure, match=r"'c1' did not answer tick 3 .*within 1.5 s") as e:
            run_ticks(h, 10)
        assert 1.4 < time.monotonic() - t0 < 4.0
        assert e.value.component == "c1" and e.value.time == pytest.approx(0.03)
        t_close = time.monotonic()
    assert time.monotonic() - t_close < 8.0                 # stop: STOP unanswered → killed
    assert h.process.returncode is not None and not alive(h.process.pid)


@pytest.mark.parametrize("carrier", CARRIERS)
def test_controller_that_raises(carrier):
    with remote(carrier, "raises", timeouts=fast()) as rc:
        h = rc.add("c1", P + "Raises", {"at": 0.05}, SLOTS, Context("c1", 0.01, 0.0, 1))
        h.start()
        with pytest.raises(RunFailure, match="deliberate failure at t = 0.05") as e:
            run_ticks(h, 100)
        assert e.value.component == "c1" and e.value.time == pytest.approx(0.05)
    assert h.process.returncode == 1


def test_controller_that_raises_in_setup_or_cannot_be_imported():
    with remote("zenoh", "setup", timeouts=fast()) as rc:
        h = rc.add("c1", P + "RaisesInSetup", {}, SLOTS, Context("c1", 0.01, 0.0, 1))
        g = rc.add("c2", "no_such_module:Thing", {}, SLOTS, Context("c2", 0.01, 0.0, 1),
                   outputs={"y": 1})
        with pytest.raises(RunFailure, match="deliberate failure in setup") as e:
            h.start()
        assert e.value.component == "c1"
        with pytest.raises(RunFailure, match="cannot import module 'no_such_module'") as e:
            g.start()
        assert e.value.component == "c2"
    with remote("zenoh", "wrongsize", timeouts=fast()) as rc:
        h = rc.add("c1", P + "WrongSize", {}, SLOTS, Context("c1", 0.01, 0.0, 1))
        h.start()
        with pytest.raises(RunFailure, match="output 'y' has 2 values"):
            run_ticks(h, 1)


@pytest.mark.parametrize("carrier", CARRIERS)
def test_controller_that_never_connects(carrier):
    with remote(carrier, "absent", timeouts=fast(connect=1.0)) as rc:
        h = rc.add("c1", P + "Echo", {}, SLOTS, Context("c1", 0.01, 0.0, 1), spawn="none")
        t0 = time.monotonic()
        with pytest.raises(RunFailure, match=r"'c1' did not connect within 1 s .*start it with: "
                                             r"cosim controller --carrier " + carrier) as e:
            h.start()
        assert time.monotonic() - t0 < 3.0 and e.value.component == "c1"


def test_spawned_process_that_dies_before_connecting_is_reported():
    with remote("zenoh", "noboot", timeouts=fast(), python="/bin/false") as rc:
        h = rc.add("c1", P + "Echo", {}, SLOTS, Context("c1", 0.01, 0.0, 1))
        with pytest.raises(RunFailure, match="process exited with exit code 1"):
            h.start()


def _stand_in(carrier, spawn="process", n=2, idle=3.0):
    return subprocess.Popen([sys.executable, str(TESTS / "carrier_tools.py"), "orchestrate",
                             "--carrier", carrier, "--n", str(n), "--idle", str(idle), "--spawn", spawn],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)


def _line(p, timeout=60.0):
    import selectors
    sel = selectors.DefaultSelector()
    sel.register(p.stdout, selectors.EVENT_READ)
    if not sel.select(timeout):
        raise TimeoutError("the stand-in orchestrator said nothing")
    return json.loads(p.stdout.readline())


@pytest.mark.parametrize("carrier", CARRIERS)
def test_orchestrator_killed_its_controllers_exit(carrier):
    orch = _stand_in(carrier)
    pids = []
    try:
        _line(orch)
        pids = _line(orch)["pids"]
        assert len(pids) == 2 and all(alive(p) for p in pids)
        orch.kill()                                          # SIGKILL: no clean-up at all
        orch.wait(10)
        end = time.monotonic() + 5.0                         # well within the idle timeout
        while time.monotonic() < end and any(alive(p) for p in pids):
            time.sleep(0.05)
        assert not any(alive(p) for p in pids)
    finally:
        if orch.poll() is None:
            orch.kill()
            orch.wait()
        for p in pids:
            if alive(p):
                os.kill(p, signal.SIGKILL)


@pytest.mark.parametrize("carrier", CARRIERS)
def test_orchestrator_killed_a_hand_started_controller_leaves_within_the_timeout(carrier):
    orch = _stand_in(carrier, spawn="none", n=1, idle=3.0)
    ctl = None
    try:
        args = _line(orch)["args"]
        ctl = subprocess.Popen([sys.executable, "-m", "cosim", "controller", *args])
        _line(orch)                                          # it connected and answered a tick
        orch.kill()
        orch.wait(10)
        t0 = time.monotonic()
        rc = ctl.wait(3.0 + 4.0)                             # idle timeout 3 s (+ margin)
        assert rc == 4                                       # EXIT_ORPHANED
        assert time.monotonic() - t0 < 7.0
    finally:
        for p in (orch, ctl):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()


def test_carrier_tables_are_checked_before_anything_opens():
    """The schema checks [network.zenoh] / [network.can]; the DBC file is loaded by
    check_options — all before any session or process opens."""
    from types import SimpleNamespace
    from cosim.errors import BadInput
    from cosim.remote_host import check_options
    from cosim.scenario import validate
    sim = {"stop_time": 1.0, "step": 0.1}
    ok = {"zenoh": {"spawn": False, "run_id": "lab", "connect_timeout": 5},
          "can": {"fd": True, "encoding": "scaled", "bits": 12, "scale": 0.01}}
    check_options(validate({"simulation": sim, "network": ok}).network)
    for bad, match in [({"zenoh": {"mode": "router"}}, "peer"), ({"can": {"interface": "pcan"}}, "remote"),
                       ({"can": {"encoding": "int"}}, "float64"), ({"zenoh": {"idle_timeout": -1}}, "idle_timeout"),
                       ({"can": {"segmnts": 1}}, "did you mean")]:
        with pytest.raises(BadInput, match=match):
            validate({"simulation": sim, "network": bad})
    with pytest.raises(BadInput, match="no such file"):
        check_options(SimpleNamespace(timeout=10.0, zenoh={}, can={"dbc": "/no/such.dbc"}))
