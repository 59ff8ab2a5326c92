"""cosim's own CAN frame codec and python-can-remote wire against cantools and the library:
the same payload bytes for every message kind (commit, data, flag frames; classic and FD;
float64, float32 and scaled encodings; user DBCs), both ways, and the same websocket
messages as `RemoteBus` sends and reads."""

from __future__ import annotations

import random
import socket
import types

import can
import numpy as np
import pytest
from can_remote.protocol import RemoteProtocolBase
from can_remote.websocket import WebSocket, WebsocketClosed
from cantools.database.can import Database, Message, Signal
from cantools.database.conversion import BaseConversion

from cosim import dbc as D
from cosim.carriers.can import Frame, _Dir, node_of
from cosim.carriers.can_codec import FrameCodec
from cosim.carriers.can_wire import RemoteWire

GROUP = D.ControllerSignals("g-1", node_of("g-1"), [1, 3, 1, 1, 2, 1, 1, 1, 1, 1],
                            [(f"c{i}.u", 1 + i % 2) for i in range(9)])
ENCODINGS = [D.Encoding(), D.Encoding("float32"), D.Encoding("scaled", 16, 1e-3),
             D.Encoding("scaled", 12, 0.01, 0.5), D.Encoding("scaled", 8, 0.5),
             D.Encoding("scaled", 32, 1e-6)]


def _same(a: dict, b: dict) -> bool:
    """Equal decoded signals, a NaN equal to a NaN (random payloads hold some)."""
    key = lambda d: {n: ("nan" if v != v else v) for n, v in d.items()}   # noqa: E731
    return key(a) == key(b)


def _physical(sig: Signal, rng: random.Random):
    """A value cantools encodes losslessly through `sig` (an exact raw value)."""
    if sig.is_float:
        v = rng.uniform(-1e3, 1e3)
        return float(np.float32(v)) if sig.length == 32 else v
    lo = -(1 << (sig.length - 1)) if sig.is_signed else 0
    hi = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
    return sig.conversion.raw_to_scaled(rng.randint(lo, hi), False)


def _messages():
    for fd in (False, True):
        for enc in ENCODINGS:
            for ext in (False, True):
                db = D.generate([GROUP], fd=fd, encoding=enc, extended_ids=ext)
                for m in db.messages:
                    yield f"{'fd' if fd else 'classic'}-{enc.kind}{enc.bits}-{'ext' if ext else 'std'}-{m.name}", m


MESSAGES = list(_messages())


@pytest.mark.parametrize("name,m", MESSAGES, ids=[n for n, _ in MESSAGES])
def test_codec_bytes_are_cantools_bytes_both_ways(name, m):
    rng = random.Random(name)
    codec = FrameCodec(m)
    assert codec.kind in ("struct", "bits")            # never cantools for a generated DBC
    sigs = {s.name: s for s in m.signals}
    for _ in range(20):
        phys = {n: _physical(sigs[n], rng) for n in codec.names}
        ours = codec.encode([phys[n] for n in codec.names])
        theirs = m.encode(phys, scaling=True, padding=False, strict=False)
        assert ours == theirs and len(ours) == m.length
        back = dict(zip(codec.names, codec.decode(ours)))
        assert back == m.decode(theirs, decode_choices=False, scaling=True)
        # a payload of random bytes decodes to what cantools reads from it
        junk = rng.randbytes(m.length)
        assert _same(dict(zip(codec.names, codec.decode(junk))),
                     m.decode(junk, decode_choices=False, scaling=True))


def test_generated_layouts_take_the_struct_path_where_whole_bytes_allow():
    db = D.generate([GROUP], fd=True)
    kinds = {m.name: FrameCodec(m).kind for m in db.messages}
    assert {k for n, k in kinds.items() if "__flags" not in n} == {"struct"}
    assert {k for n, k in kinds.items() if "__flags" in n} == {"bits"}      # 1-bit flags
    db = D.generate([GROUP], encoding=D.Encoding("scaled", 12, 0.01))
    assert {FrameCodec(m).kind for m in db.messages if m.name.startswith("g_1__up")} == {"struct", "bits"}


def _user_db():
    """A user DBC of other layouts: big-endian, a float off byte boundaries, integers with
    an integer scale, gaps and padding, odd widths."""
    c = BaseConversion.factory
    return Database([
        Message(0x321, "to_c", 8, [
            Signal("c__i0_0", 7, 16, "big_endian", True, conversion=c(scale=0.01)),
            Signal("c__i1_0", 23, 12, "big_endian", False, conversion=c(scale=2, offset=-100))]),
        Message(0x322, "from_c", 8, [
            Signal("c__o_y_0", 3, 32, "little_endian", False, conversion=c(is_float=True))]),
        Message(0x323, "gaps", 8, [
            Signal("c__o_z_0", 8, 16, "little_endian", True, conversion=c(scale=3, offset=7)),
            Signal("c__o_z_1", 40, 8, "little_endian", False)]),
        Message(0x324, "odd", 8, [
            Signal("c__o_w_0", 2, 9, "little_endian", True, conversion=c(scale=0.5)),
            Signal("c__o_w_1", 20, 30, "little_endian", False, conversion=c(scale=1e-3, offset=1))]),
    ], strict=True)


@pytest.mark.parametrize("name", ["to_c", "from_c", "gaps", "odd"])
def test_user_layouts_equal_cantools(name):
    m = _user_db().get_message_by_name(name)
    codec = FrameCodec(m)
    assert codec.kind == {"to_c": "cantools", "from_c": "bits", "gaps": "struct",
                          "odd": "bits"}[name]
    rng = random.Random(name)
    sigs = {s.name: s for s in m.signals}
    for _ in range(50):
        phys = {n: _physical(sigs[n], rng) for n in codec.names}
        ours = codec.encode([phys[n] for n in codec.names])
        assert ours == m.encode(phys, scaling=True, padding=False, strict=False)
        assert dict(zip(codec.names, codec.decode(ours))) == \
            m.decode(ours, decode_choices=False, scaling=True)


def test_bits_codec_refuses_a_raw_value_its_signal_cannot_hold():
    codec = FrameCodec(_user_db().get_message_by_name("odd"))
    with pytest.raises(ValueError, match="9-bit"):
        codec.encode([1000.0, 2.0])


@pytest.mark.parametrize("fd", [False, True])
@pytest.mark.parametrize("enc", ENCODINGS[:3], ids=lambda e: f"{e.kind}{e.bits}")
def test_lockstep_frames_are_what_the_dbc_describes(fd, enc):
    """Frames of the new codec decoded with cantools through the exported DBC give the
    values; frames made with cantools from the DBC decode to them in the carrier."""
    db = D.loads(D.dumps(D.generate([GROUP], fd=fd, encoding=enc)))
    rng = random.Random(7)
    for down in (True, False):
        tx, rx = _Dir(db, GROUP, down, True), _Dir(db, GROUP, down, True)
        q = (lambda v: v) if enc.kind == "float64" else \
            (lambda v: float(np.float32(v))) if enc.kind == "float32" else \
            (lambda v: round(v / enc.scale) * enc.scale)
        values = [rng.uniform(-30, 30) for _ in range(tx.nvals)]
        if down:
            values[0] = 0.125                                # the time: always float64
        slots = len(GROUP.slot_sizes)
        flags = [(j % 3 != 0, j % 2 == 0) for j in range(slots)] if down else None
        frames = tx.encode(0xBEEF, 41, values, flags)
        by_id = {m.frame_id: m for m in db.messages}
        decoded = {}
        for f in frames:
            decoded.update(by_id[f.arbitration_id].decode(f.data, decode_choices=False))
        commit = tx.commit.name
        assert (decoded[f"{commit}_session"], decoded[f"{commit}_seq"]) == (0xBEEF, 41)
        assert decoded[f"{commit}_frames"] == len(frames) - 1
        for n, v in zip(tx.names, values):
            want = v if n.endswith("__t") else q(v)
            assert decoded[n] == pytest.approx(want, rel=1e-12, abs=1e-12)
        if down:
            for j, (p, a) in enumerate(flags):
                assert (decoded[f"g_1__p{j}"], decoded[f"g_1__a{j}"]) == (int(p), int(a))
        # the reverse: cantools builds the payloads from the decoded signals
        for f in frames:
            m = by_id[f.arbitration_id]
            payload = m.encode({s.name: decoded[s.name] for s in m.signals}, padding=False,
                               strict=False)
            if f is frames[-1]:
                session, seq, got, fl = rx.decode_commit(payload)
            else:
                rx.feed((f.arbitration_id, f.is_extended_id), payload)
        assert (session, seq) == (0xBEEF, 41)
        assert got == [decoded[n] for n in tx.names]
        if down:
            assert fl == [[p, a] for p, a in flags]


# -- the python-can-remote wire -------------------------------------------------------------

def _pair():
    a, b = socket.socketpair()
    a.settimeout(5)
    b.settimeout(5)
    return a, b


def _client_ws(sock):
    ws = WebSocket(None, "can.binary+json.v1", sock=sock)
    ws.mask = True                                       # a client masks what it sends
    return ws


def _wire(sock):
    bus = types.SimpleNamespace(remote_protocol=RemoteProtocolBase(_client_ws(sock)))
    bus.send = lambda m: bus.remote_protocol.send_msg(m)
    return RemoteWire(bus)


def _sample_frames():
    db = D.generate([GROUP], fd=True, extended_ids=True)
    tx = _Dir(db, GROUP, True, False)
    frames = tx.encode(3, 4, [0.5] * tx.nvals, [(False, True)] * len(GROUP.slot_sizes))
    up = _Dir(D.generate([GROUP]), GROUP, False, True)
    classic = up.encode(1, 2, [1.5] * up.nvals, None)
    ctl = can.Message(arbitration_id=0x1E040001, is_extended_id=True, data=bytes(8), check=False)
    return frames + classic + [ctl]


def test_wire_sends_what_remote_bus_sends_in_one_write():
    frames = _sample_frames()
    a, b = _pair()
    ref_a, ref_b = _pair()
    try:
        _wire(a).send(frames)
        lib = RemoteProtocolBase(_client_ws(ref_a))
        for f in frames:
            lib.send_msg(f.message() if isinstance(f, Frame) else f)
        server, ref_server = WebSocket(None, "x", sock=b), WebSocket(None, "x", sock=ref_b)
        for _ in frames:                # the server's reader unmasks both the same way
            assert server.read_frame() == ref_server.read_frame()
    finally:
        for s in (a, b, ref_a, ref_b):
            s.close()


def test_wire_reads_what_remote_bus_reads():
    """A server's frames in one burst, a PING, an error event and a CLOSE: the same CAN
    frames as RemoteBus.recv, a PONG back, RemoteError and WebsocketClosed after the
    frames before them."""
    from can_remote.protocol import RemoteError
    frames = _sample_frames()
    srv_sock, cli_sock = _pair()
    ref_srv_sock, ref_cli_sock = _pair()
    try:
        for s in (srv_sock, ref_srv_sock):
            srv = RemoteProtocolBase(WebSocket(None, "can.binary+json.v1", sock=s))
            for f in frames:
                srv.send_msg(f.message() if isinstance(f, Frame) else f)
            srv._ws.send_frame(0x9, b"hi")
            srv.send_error("bus exploded")
            srv.send_msg(frames[0].message())
        ref = RemoteProtocolBase(WebSocket(None, "can.binary+json.v1", sock=ref_cli_sock))
        want = [ref.recv(1) for _ in frames]
        wire = _wire(cli_sock)
        got = []
        while len(got) < len(frames):
            got += wire.recv(1)
        assert [(g.arbitration_id, g.is_extended_id, g.is_fd, g.is_error_frame, bytes(g.data))
                for g in got] == \
               [(w.arbitration_id, w.is_extended_id, w.is_fd, w.is_error_frame, bytes(w.data))
                for w in want]
        pong = WebSocket(None, "x", sock=srv_sock).read_frame()
        assert pong == (0xA, bytearray(b"hi"))
        with pytest.raises(RemoteError, match="bus exploded"):
            wire.recv(1)
        assert [f.arbitration_id for f in wire.recv(1)] == [frames[0].arbitration_id]
        WebSocket(None, "x", sock=srv_sock).close(1000, "bye")
        for _ in range(2):                                 # and stays closed
            with pytest.raises(WebsocketClosed):
                wire.recv(1)
    finally:
        for s in (srv_sock, cli_sock, ref_srv_sock, ref_cli_sock):
            s.close()
