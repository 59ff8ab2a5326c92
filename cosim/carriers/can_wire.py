"""python-can-remote's wire protocol on a connected `can_remote.RemoteBus`, without its
per-frame Python.

`RemoteBus.send` masks a websocket frame byte by byte in Python and makes one `sendall`
(one wake-up of the server) per CAN frame; `RemoteBus.recv` makes a `select` and two or
three `recv_into` calls and a `can.Message` per frame. The lockstep sends a tick's frames
back to back and receives them the same way, so here:

* `RemoteWire.send(frames)` writes each frame exactly as `RemoteBus.send` would — a
  binary message (type 1, ``>dIBB`` timestamp 0, arbitration ID, DLC, flags, then the
  data) in a masked websocket frame with a fresh random mask — and all frames of one
  call in one `sendall`. TCP is a byte stream: the server reads the same bytes.
* `RemoteWire.recv(timeout)` reads whatever the socket holds in one call and parses every
  complete websocket frame: CAN messages become light `RxFrame`s, a PING is answered
  with a PONG; a server's ``error`` event raises `RemoteError` (as `RemoteBus.recv`
  does) and a CLOSE `WebsocketClosed`, each at the next call, after the frames before it.

The handshake (HTTP upgrade, bus_request/bus_response) and `shutdown` stay the
library's. Buses of other kinds (virtual, socketcan) keep python-can's own send/recv.
"""

from __future__ import annotations

import json
import random
import select
import struct

from can_remote.protocol import (BINARY_MESSAGE_TYPE, BINARY_MSG_STRUCT, IS_BRS,
                                 IS_ERROR_FRAME, IS_EXTENDED_ID, IS_FD, RemoteError)
from can_remote.websocket import WebsocketClosed

_OP_TEXT, _OP_BINARY, _OP_CLOSE, _OP_PING, _OP_PONG = 0x1, 0x2, 0x8, 0x9, 0xA
_getrandbits = random.getrandbits


def remote_head(arbitration_id: int, extended: bool, fd: bool, brs: bool, dlc: int) -> bytes:
    """The first 15 bytes of a CAN message in "can.binary+json.v1" (timestamp 0)."""
    flags = (IS_EXTENDED_ID if extended else 0) | (IS_FD if fd else 0) | (IS_BRS if brs else 0)
    return bytes([BINARY_MESSAGE_TYPE]) + BINARY_MSG_STRUCT.pack(0.0, arbitration_id, dlc, flags)


def _message_head(m) -> bytes:
    """`remote_head` of a can.Message (handshake and control frames)."""
    return remote_head(m.arbitration_id, m.is_extended_id, m.is_fd, m.bitrate_switch, m.dlc) \
        if not m.is_error_frame and not m.is_remote_frame else None


def frame_length(buf) -> tuple[int, int] | None:
    """(payload length, offset of the mask or payload) of the websocket frame `buf` starts
    with (RFC 6455 §5.2), or None while its length field is incomplete."""
    n = buf[1] & 0x7F
    if n == 126:
        return (int.from_bytes(buf[2:4], "big"), 4) if len(buf) >= 4 else None
    if n == 127:
        return (int.from_bytes(buf[2:10], "big"), 10) if len(buf) >= 10 else None
    return n, 2


def unmask(data, mask: bytes) -> bytes:
    """`data` XOR the repeated 4-byte `mask` (one integer operation, not a byte loop)."""
    n = len(data)
    k = (mask * (n // 4 + 1))[:n]
    return (int.from_bytes(data, "big") ^ int.from_bytes(k, "big")).to_bytes(n, "big")


def _masked(opcode: int, payload: bytes) -> bytes:
    """One client→server websocket frame (RFC 6455 §5.2: FIN, masked)."""
    n = len(payload)
    if n <= 125:
        head = bytes((0x80 | opcode, 0x80 | n))
    elif n <= 0xFFFF:
        head = bytes((0x80 | opcode, 0x80 | 126)) + n.to_bytes(2, "big")
    else:
        head = bytes((0x80 | opcode, 0x80 | 127)) + n.to_bytes(8, "big")
    mask = _getrandbits(32).to_bytes(4, "big")
    return head + mask + unmask(payload, mask)


class RxFrame:
    """A received CAN frame: the attributes of can.Message the carrier reads."""

    __slots__ = ("arbitration_id", "is_extended_id", "is_fd", "is_error_frame", "data")

    def __init__(self, arbitration_id, is_extended_id, is_fd, is_error_frame, data):
        self.arbitration_id, self.is_extended_id = arbitration_id, is_extended_id
        self.is_fd, self.is_error_frame, self.data = is_fd, is_error_frame, data


class RemoteWire:
    """Batched send and receive on a RemoteBus that negotiated the binary protocol."""

    def __init__(self, bus):
        self.bus = bus
        self.ws = bus.remote_protocol._ws
        self.sock = self.ws.socket
        self._in = bytearray()
        self._fault: Exception | None = None     # raised after the frames before it

    @staticmethod
    def usable(bus) -> bool:
        proto = getattr(bus, "remote_protocol", None)
        return getattr(proto, "_use_binary", False) and getattr(proto, "_ws", None) is not None

    # -- send ------------------------------------------------------------------------------
    def send(self, frames) -> None:
        """`frames`: carrier Frames (spec.remote_head) or can.Messages, in order."""
        out = []
        for f in frames:
            head = getattr(getattr(f, "spec", None), "remote_head", None)
            if head is None:
                head = _message_head(f)
                if head is None:                     # never sent by the carrier; keep exact
                    self._flush(out)
                    out = []
                    self.bus.send(f)
                    continue
            out.append(_masked(_OP_BINARY, head + bytes(f.data)))
        self._flush(out)

    def _flush(self, parts) -> None:
        if not parts:
            return
        ws = self.ws
        with ws._send_lock:
            if not ws.closed:
                self.sock.sendall(b"".join(parts))

    # -- receive ---------------------------------------------------------------------------
    def recv(self, timeout: float) -> list:
        """The frames that arrived within `timeout` s (all that are there once one is).
        Raises RemoteError for the server's error event and WebsocketClosed once it closed,
        each when no frame that came before it is left to return."""
        out: list = []
        self._parse(out)
        if not out and self._fault is None and select.select([self.sock], [], [], timeout)[0]:
            while True:
                data = self.sock.recv(1 << 16)
                if not data:
                    self._fault = WebsocketClosed(1006, "Socket closed unexpectedly")
                    break
                self._in += data
                self._parse(out)
                if out or self._fault is not None or not select.select([self.sock], [], [], 0)[0]:
                    break
        if not out and self._fault is not None:
            fault = self._fault
            if not isinstance(fault, WebsocketClosed):
                self._fault = None                   # an error event is reported once
            raise fault
        return out

    def _parse(self, out: list) -> None:
        buf = self._in
        while len(buf) >= 2 and self._fault is None:
            length = frame_length(buf)
            if length is None:
                return
            (n, pos), b1, masked = length, buf[0], buf[1] & 0x80
            end = pos + (4 if masked else 0) + n
            if len(buf) < end:
                return
            if masked:                               # servers do not mask; accept it anyway
                payload = unmask(buf[pos + 4:end], bytes(buf[pos:pos + 4]))
            else:
                payload = bytes(buf[pos:end])
            del buf[:end]
            self._frame(b1 & 0x0F, payload, out)

    def _frame(self, op: int, payload: bytes, out: list) -> None:
        if op == _OP_BINARY:
            if payload[:1] == b"\x01" and len(payload) >= 15:
                _, arb, _, flags = BINARY_MSG_STRUCT.unpack_from(payload, 1)
                out.append(RxFrame(arb, bool(flags & IS_EXTENDED_ID), bool(flags & IS_FD),
                                   bool(flags & IS_ERROR_FRAME), payload[15:]))
        elif op == _OP_TEXT:
            try:
                event = json.loads(payload)
            except ValueError:
                return
            if isinstance(event, dict) and event.get("type") == "error":
                self._fault = RemoteError(event.get("payload"))
        elif op == _OP_PING:
            self._flush([_masked(_OP_PONG, payload)])
        elif op == _OP_CLOSE:
            status = struct.unpack_from(">H", payload)[0] if len(payload) >= 2 else 1000
            reason = payload[2:].decode("utf-8", "replace")
            self.ws.close(status, reason)             # as RemoteBus: answer, then close
            self.sock.close()
            self._fault = WebsocketClosed(status, reason)
