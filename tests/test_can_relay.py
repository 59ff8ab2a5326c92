"""The lean CAN relay's websocket reader: fragmented messages reassembled, frames and
messages over the limits closed with 1009, protocol violations with 1002 — and the relay
keeps serving its other clients. Raw sockets on 127.0.0.1 play the misbehaving client;
python-can-remote's own RemoteBus plays the well-behaved one."""

from __future__ import annotations

import os
import socket
import struct
import threading

import can
import pytest
from can_remote import RemoteBus

from cosim.carriers import can_server as cs


@pytest.fixture
def relay():
    srv = cs.Relay("127.0.0.1", 0)
    t = threading.Thread(target=srv.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    t.start()
    try:
        yield srv
    finally:
        srv.shutdown()
        t.join(5.0)
        srv.server_close()
    assert not t.is_alive()


def frame(op: int, payload: bytes, fin: bool = True, mask: bool = True, rsv: int = 0,
          length: int | None = None) -> bytes:
    """A client frame; `length` overrides the declared payload length."""
    n = len(payload) if length is None else length
    b1 = (0x80 if fin else 0) | rsv | op
    if n <= 125:
        head = bytes((b1, (0x80 if mask else 0) | n))
    elif n <= 0xFFFF:
        head = bytes((b1, (0x80 if mask else 0) | 126)) + n.to_bytes(2, "big")
    else:
        head = bytes((b1, (0x80 if mask else 0) | 127)) + n.to_bytes(8, "big")
    if not mask:
        return head + payload
    key = os.urandom(4)
    return head + key + bytes(b ^ key[i % 4] for i, b in enumerate(payload))


class RawClient:
    def __init__(self, port: int, path: str = "bus"):
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=5.0)
        self.sock.sendall((f"GET /{path} HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                           "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
                           "Sec-WebSocket-Protocol: can.binary+json.v1\r\n\r\n").encode())
        self.buf = b""
        while b"\r\n\r\n" not in self.buf:
            self.buf += self._recv()
        head, self.buf = self.buf.split(b"\r\n\r\n", 1)
        assert head.startswith(b"HTTP/1.1 101")

    def _recv(self) -> bytes:
        data = self.sock.recv(65536)
        if not data:
            raise ConnectionError("closed by the relay")
        return data

    def read_frame(self) -> tuple[int, bytes]:
        """(opcode, payload) of the next (unmasked) server frame."""
        while len(self.buf) < 2:
            self.buf += self._recv()
        n, pos = self.buf[1] & 0x7F, 2
        if n == 126:
            while len(self.buf) < 4:
                self.buf += self._recv()
            n, pos = int.from_bytes(self.buf[2:4], "big"), 4
        while len(self.buf) < pos + n:
            self.buf += self._recv()
        op, payload, self.buf = self.buf[0] & 0x0F, self.buf[pos:pos + n], self.buf[pos + n:]
        return op, payload

    def expect_close(self, code: int) -> str:
        op, payload = self.read_frame()
        assert op == 0x8, (op, payload)
        assert struct.unpack(">H", payload[:2])[0] == code, payload
        self.sock.settimeout(5.0)
        assert self.sock.recv(100) == b""             # and the connection is closed
        return payload[2:].decode()

    def close(self):
        self.sock.close()


def can_payload(arb_id: int, data: bytes) -> bytes:
    """A CAN message as python-can-remote's binary protocol frames it (type 1, ">dIBB")."""
    return b"\x01" + struct.pack(">dIBB", 0.0, arb_id, len(data), 0) + data


@pytest.fixture
def clients(relay):
    """Two stock python-can-remote clients and one raw client on the relay's bus "bus"."""
    a = RemoteBus(f"ws://127.0.0.1:{relay.port}/bus")
    b = RemoteBus(f"ws://127.0.0.1:{relay.port}/bus")
    raw = RawClient(relay.port)
    try:
        yield a, b, raw
    finally:
        raw.close()
        a.shutdown()
        b.shutdown()


def test_fragmented_message_is_reassembled_and_forwarded(clients):
    sender, listener, raw = clients
    data = b"\x01\x02\x03\x04\x05\x06\x07\x08"
    payload = can_payload(0x123, data)
    # three fragments with a ping in between (control frames may interleave)
    raw.sock.sendall(frame(0x2, payload[:3], fin=False) + frame(0x9, b"hi")
                     + frame(0x0, payload[3:7], fin=False) + frame(0x0, payload[7:]))
    assert raw.read_frame() == (0xA, b"hi")
    got = listener.recv(5.0)
    assert got is not None and got.arbitration_id == 0x123 and bytes(got.data) == data
    # and an unfragmented one still flows afterwards, also from the stock client
    sender.send(can.Message(arbitration_id=0x124, data=b"\x09", is_extended_id=False))
    got = listener.recv(5.0)
    assert got is not None and got.arbitration_id == 0x124


@pytest.mark.parametrize("frames,code,needle", [
    ([frame(0x2, b"", length=cs.MAX_FRAME + 1)], 1009, "exceeds"),               # declared too big
    ([frame(0x2, b"\x01" * 60000, fin=False)]
     + [frame(0x0, b"\x01" * 60000, fin=False)] * (cs.MAX_MESSAGE // 60000), 1009, "exceeds"),
    ([bytes((0x8F, 0x80)) + os.urandom(4)], 1002, "opcode"),                        # garbage opcode
    ([frame(0x2, b"\x01", rsv=0x40)], 1002, "reserved"),
    ([frame(0x2, b"\x01\x02", mask=False)], 1002, "unmasked"),
    ([frame(0x0, b"\x01\x02")], 1002, "continuation"),
    ([frame(0x9, b"x" * 126)], 1002, "control frame"),
    ([frame(0x2, b"\x01", fin=False), frame(0x2, b"\x01")], 1002, "inside a fragmented"),
])
def test_oversize_and_garbage_frames_close_that_client_only(relay, clients, frames, code, needle):
    good_a, good_b, bad = clients
    try:
        for f in frames:
            bad.sock.sendall(f)
    except (BrokenPipeError, ConnectionResetError):
        pass                                   # closed while we were still sending: fine
    assert needle in bad.expect_close(code)
    assert all(len(c.out) < 1 << 16 and len(c.buf) <= cs.MAX_FRAME + 65536 + 14
               for chans in relay.channels.values() for c in chans)
    good_a.send(can.Message(arbitration_id=0x55, data=b"\x07", is_extended_id=False))
    got = good_b.recv(5.0)
    assert got is not None and got.arbitration_id == 0x55
