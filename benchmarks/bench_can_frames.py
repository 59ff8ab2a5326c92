"""CPU per CAN lockstep message, side by side in one run: cantools' codec against cosim's
(`cosim.carriers.can_codec`), and python-can-remote's `RemoteBus` send/recv against
cosim's batched wire (`cosim.carriers.can_wire`) on a socket pair (no server, no other
process: only the Python each side spends per message).

    python benchmarks/bench_can_frames.py [--n 1,16] [--reps 3000]

A message is one direction of one tick of a process group of N scalar controllers (the
DBC `cosim.dbc.generate` lays out: classic 8-byte or FD frames, float64).
"""

from __future__ import annotations

import argparse
import socket
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from can_remote.protocol import RemoteProtocolBase  # noqa: E402
from can_remote.websocket import WebSocket  # noqa: E402

from cosim import dbc as D  # noqa: E402
from cosim.carriers.can import _Dir  # noqa: E402
from cosim.carriers.can_wire import RemoteWire  # noqa: E402


def _cpu(fn, reps: int) -> float:
    for _ in range(reps // 10):
        fn()
    t = time.process_time()
    for _ in range(reps):
        fn()
    return (time.process_time() - t) / reps


def cantools_codec(d: _Dir, values):
    """The per-message work of the carrier before the compiled codec: cantools' encode and
    decode of every frame by signal names."""
    msgs = d.data + [d.commit]
    names = [[s.name for s in m.signals] for m in msgs]
    index = {n: i for i, n in enumerate(d.names)}

    def once():
        for m, ns in zip(msgs, names):
            p = m.encode({n: values[index[n]] if n in index else 0 for n in ns}, scaling=True,
                         padding=False, strict=False)
            m.decode(p, decode_choices=False, scaling=True)
    return once


def cosim_codec(d: _Dir, values):
    """The same frames through the compiled codecs (what replaced cantools' calls)."""
    plans = d.data_plan + [d.commit_plan]
    src = [0, 0, 0, 0, 0, 0.0] + list(values)

    def once():
        for _, codec, at in plans:
            codec.decode(codec.encode([src[k] for k in at]))
    return once


def cosim_message(d: _Dir, values):
    """A whole message in the carrier: encode, buffer, check the commit, decode."""
    def once():
        frames = d.encode(1, 2, values, None)
        for f in frames[:-1]:
            d.feed((f.arbitration_id, f.is_extended_id), f.data)
        d.decode_commit(frames[-1].data)
    return once


def _pair():
    a, b = socket.socketpair()
    client = WebSocket(None, "can.binary+json.v1", sock=a)
    client.mask = True
    return a, b, RemoteProtocolBase(client), RemoteProtocolBase(WebSocket(None, "can.binary+json.v1", sock=b))


def library_wire(frames):
    """RemoteBus.send per frame on one end, RemoteBus.recv per frame on the other."""
    a, b, tx, rx = _pair()
    msgs = [f.message() for f in frames]

    def once():
        for m in msgs:
            tx.send_msg(m)
        for _ in msgs:
            rx.recv(1)
    return once, (a, b)


def cosim_wire(frames):
    """RemoteWire.send of the message on one end, RemoteWire.recv on the other (the server
    side of a socket pair does not mask, as a server does not)."""
    import types
    a, b, tx, rx = _pair()
    out = RemoteWire(types.SimpleNamespace(remote_protocol=tx))
    into = RemoteWire(types.SimpleNamespace(remote_protocol=rx))
    n = len(frames)

    def once():
        out.send(frames)
        got = 0
        while got < n:
            got += len(into.recv(1))
    return once, (a, b)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", default="1,16")
    ap.add_argument("--reps", type=int, default=3000)
    a = ap.parse_args(argv)
    print("| frames | N | frames per message | codec: cantools | codec: cosim | "
          "whole message in the carrier (codec, CRC, checks) | wire: RemoteBus send + recv | "
          "wire: cosim |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for fd in (False, True):
        for n in (int(x) for x in a.n.split(",")):
            cs = D.ControllerSignals("g", 1, [1] * n, [(f"c{i}.u", 1) for i in range(n)])
            d = _Dir(D.generate([cs], fd=fd), cs, True, True)
            values = [0.001 * i for i in range(d.nvals)]
            frames = d.encode(1, 2, values, None)
            row = [_cpu(f(d, values), a.reps) for f in (cantools_codec, cosim_codec, cosim_message)]
            for make in (library_wire, cosim_wire):
                once, socks = make(frames)
                try:
                    row.append(_cpu(once, a.reps))
                finally:
                    for s in socks:
                        s.close()
            print(f"| {'FD' if fd else 'classic'} | {n} | {len(frames)} | "
                  + " | ".join(f"{x * 1e6:.1f}" for x in row) + " |")
    print("\n(µs of CPU per message, this process: encode + decode, send + receive.)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
