"""RemoteHost over CAN against InProcessHost: bit-identical with the lossless float64
encoding (classic and FD frames, python-can-remote between processes, the virtual bus in
one process), the documented quantization with scaled integers, and corrupt or unknown
frames counted, never delivered."""

from __future__ import annotations

import os

import can
import numpy as np
import pytest

from carrier_tools import bit_identical, deliveries, mixer_case, wait_until
from cosim.carriers.can import node_of
from cosim.controller import Context
from cosim.protocol import Timeouts
from cosim.remote_host import RemoteControllers
from cosim.runtime import Delivery, Slot
from plugins_for_tests import TESTS

from test_remote_zenoh import inproc_outputs

TIMEOUTS = Timeouts(step=10.0, connect=60.0, setup=60.0, idle=20.0, heartbeat=0.5, stop=5.0)


def run_case(options, spawn="process", names=("c1",), n=80):
    case = mixer_case()
    plugin, params, slots, ctx, sizes = case
    ds = {nm: deliveries(slots, n, seed=i + 10) for i, nm in enumerate(names)}
    with RemoteControllers("can", f"eq-{len(names)}", options=options, timeouts=TIMEOUTS,
                           plugin_path=[TESTS]) as rc:
        hosts = {nm: rc.add(nm, plugin, params, slots, Context(**{**ctx.__dict__, "name": nm}),
                            sizes=sizes, spawn=spawn) for nm in names}
        for h in hosts.values():
            h.start()
        got = {nm: [] for nm in names}
        for k in range(n):
            for nm, h in hosts.items():
                h.submit(k, k * 0.01, ds[nm][k])
            for nm, h in hosts.items():
                got[nm].append(h.collect())
        counters = rc.carrier.counters.as_dict()
    for nm in names:
        ref = inproc_outputs(case, ds[nm], nm)
        assert all(bit_identical(a, b) for a, b in zip(ref, got[nm])), nm
    assert not any(counters.values()), counters
    return hosts


@pytest.mark.parametrize("fd", [False, True])
def test_can_remote_processes_equal_in_process_bit_for_bit(fd):
    hosts = run_case({"fd": fd}, names=("c1", "c2"))
    assert all(h.process.returncode == 0 for h in hosts.values())


def test_can_virtual_bus_in_one_process_and_a_shared_remote_bus():
    run_case({"interface": "virtual"}, spawn="thread", n=40)
    run_case({"segments": "shared", "fd": True}, names=("c1", "c2"), n=40)


@pytest.mark.parametrize("opts", [{"server_impl": "relay"},
                                  {"server_impl": "relay", "fd": True, "segments": "shared"}])
def test_can_through_the_lean_relay(opts):
    run_case(opts, names=("c1", "c2"), n=40)


def test_scaled_integer_encoding_quantizes_by_the_scale():
    slots = [Slot("x", 1, "p1")]
    opts = {"encoding": "scaled", "bits": 16, "scale": 1e-3}
    rng = np.random.default_rng(5)
    xs = rng.uniform(-20, 20, 60)
    with RemoteControllers("can", "scaled", options=opts, timeouts=TIMEOUTS, plugin_path=[TESTS]) as rc:
        h = rc.add("c1", "plugins_for_tests:Passthrough", {}, slots, Context("c1", 0.01, 0.0, 1))
        h.start()
        err = []
        for k, x in enumerate(xs):
            h.submit(k, k * 0.01, Delivery([np.array([x])], [True]))
            y = h.collect()["y"][0]
            err.append(abs(y - x))
    # input and output are both quantized to 1e-3: |y − x| ≤ 2 · scale/2, and not lossless
    assert max(err) <= 1e-3 + 1e-12 and max(err) > 1e-5
    dbc = rc.carrier.dbc_text()
    assert "c1__i0_0 : 0|16@1- (0.001,0" in dbc


@pytest.mark.parametrize("impl", ["python-can-remote", "relay"])
def test_corrupt_and_unknown_frames_are_counted_not_delivered(impl):
    from can_remote import RemoteBus
    slots = [Slot("x", 1, "p1")]
    with RemoteControllers("can", "hostile", options={"server_impl": impl}, timeouts=TIMEOUTS,
                           plugin_path=[TESTS]) as rc:
        h = rc.add("c1", "plugins_for_tests:Passthrough", {}, slots, Context("c1", 0.01, 0.0, 1))
        h.start()
        seg = f"{rc.carrier.server_url}/{rc.carrier.prefix}.c1"     # the controller's segment
        intruder = RemoteBus(seg)
        try:
            db = rc.carrier._peers[1].db
            up1 = db.get_message_by_name("c1__up1")                   # a data frame of the reply
            down1 = db.get_message_by_name("c1__down2")               # an input value frame
            for k in range(40):
                h.submit(k, k * 0.01, Delivery([np.array([float(k)])], [True]))
                if k == 5:
                    intruder.send(can.Message(arbitration_id=0x7A5, data=b"\x01\x02", is_extended_id=False))
                    intruder.send(can.Message(arbitration_id=up1.frame_id, data=b"\x00\x01", is_extended_id=False))
                if k == 12:          # a forged payload on a known ID: CRC mismatch → NACK → resend
                    intruder.send(can.Message(arbitration_id=up1.frame_id, data=bytes(8), is_extended_id=False))
                if k == 20:          # … and towards the controller
                    intruder.send(can.Message(arbitration_id=down1.frame_id, data=bytes(8), is_extended_id=False))
                if k == 25:          # an unknown node in the run's control range
                    intruder.send(can.Message(arbitration_id=0x1E010000 | (node_of("c1") ^ 0x5555),
                                              data=bytes(8), is_extended_id=True))
                assert h.collect()["y"].tolist() == [float(k)]
            counted = lambda: (lambda c: c["unknown_frame"] >= 1 and c["corrupt_frame"] >= 1
                               and c["corrupt_message"] >= 1 and c["unknown_sender"] >= 1)(
                rc.carrier.counters.as_dict())
            wait_until(counted, 10.0, "the orchestrator counting the intruder's frames")
            h.submit(40, 0.4, Delivery([np.array([1.0])], [True]))
            assert h.collect()["y"].tolist() == [1.0]
        finally:
            intruder.shutdown()
        c = rc.carrier.counters.as_dict()
    assert c["unknown_frame"] >= 1 and c["corrupt_frame"] >= 1 and c["corrupt_message"] >= 1
    assert c["unknown_sender"] >= 1


def _vcan() -> str | None:
    """The first SocketCAN interface present; opening it must then work (or the test fails)."""
    return next((ch for ch in ("vcan0", "can0") if os.path.exists(f"/sys/class/net/{ch}")), None)


@pytest.mark.skipif(_vcan() is None, reason="no vcan0/can0 interface on this machine "
                                            "(create one: ip link add dev vcan0 type vcan)")
def test_socketcan_channel():
    hosts = run_case({"interface": "socketcan", "channel": _vcan()}, n=30)
    assert all(h.process.returncode == 0 for h in hosts.values())
