"""CAN frame payloads packed by cosim itself, bit for bit what the DBC describes.

cantools' `Message.encode`/`decode` build a dict of signal names and run bitstruct for
every frame (5–10 µs a frame); the lockstep sends and receives a frame per eight values
(FD) or per value (classic) and tick on both sides. A `FrameCodec` compiles one DBC
message's layout once:

* every signal little-endian, byte-aligned and 8, 16, 32 or 64 bits wide (what
  `cosim.dbc.generate` lays out for float64, float32 and 8/16/32/64-bit scaled values and
  the commit header): one precompiled `struct.Struct`, unused bytes as pad bytes;
* little-endian signals of any width and position (the 1-bit slot flags, scaled values of
  other widths, float32/float64 beside them): the payload as one little-endian integer, a
  shift and a mask per signal;
* anything else a user DBC may hold (big-endian signals, multiplexing, value tables):
  cantools, as before.

Physical ⇄ raw goes through the signal's own cantools conversion object, so rounding and
scaling are exactly cantools' (`tests/test_can_codec.py` compares both ways, every kind
of message, classic and FD). cantools stays the DBC's reader, writer and checker.
"""

from __future__ import annotations

import struct
from typing import Sequence

from cantools.database.conversion import IdentityConversion

_INT_CODES = {8: "b", 16: "h", 32: "i", 64: "q"}
_FLOAT_CODES = {32: "f", 64: "d"}
# a float's bits as an unsigned integer and back: (float struct, integer struct)
_FLOAT_BITS = {32: (struct.Struct("<f"), struct.Struct("<I")), 64: (struct.Struct("<d"), struct.Struct("<Q"))}


class FrameCodec:
    """One DBC message: physical values in `names` order ⇄ its payload bytes."""

    __slots__ = ("message", "length", "names", "kind", "_struct", "_convs", "_plain",
                 "_bits")

    def __init__(self, message):
        self.message = message
        self.length = message.length
        signals = sorted(message.signals, key=lambda s: s.start)
        self.names = [s.name for s in signals]
        # None: a float signal whose raw value is its physical value (no call per frame)
        self._convs = [None if isinstance(s.conversion, IdentityConversion) and s.is_float
                       else s.conversion for s in signals]
        self._plain = all(c is None for c in self._convs)
        self._struct = self._bits = None
        if _cantools_only(message):
            self.kind = "cantools"
        elif (fmt := _struct_format(signals, message.length)) is not None:
            self.kind, self._struct = "struct", struct.Struct(fmt)
        elif all(not s.is_float or s.length in _FLOAT_CODES for s in signals):
            self.kind = "bits"
            self._bits = [(s.start, (1 << s.length) - 1, s.length if s.is_signed else 0,
                           _FLOAT_BITS[s.length] if s.is_float else None) for s in signals]
        else:
            self.kind = "cantools"

    # -- physical ⇄ raw (cantools' own conversions) -----------------------------------------
    def _raw(self, values: Sequence) -> Sequence:
        if self._plain:
            return values
        return [v if c is None else c.numeric_scaled_to_raw(v) for v, c in zip(values, self._convs)]

    def _physical(self, raws: Sequence) -> list:
        if self._plain:
            return list(raws)
        return [r if c is None else c.raw_to_scaled(r, False) for r, c in zip(raws, self._convs)]

    # -- payloads ------------------------------------------------------------------------------
    def encode(self, values: Sequence) -> bytes:
        """The payload of physical `values` (in `names` order); unused bits are 0."""
        if self._struct is not None:
            return self._struct.pack(*self._raw(values))
        if self._bits is not None:
            word = 0
            for raw, (start, mask, signed, fl) in zip(self._raw(values), self._bits):
                if fl is not None:
                    raw = fl[1].unpack(fl[0].pack(raw))[0]
                elif signed and raw < 0:
                    raw += 1 << signed
                if not 0 <= raw <= mask:
                    raise ValueError(f"{raw} does not fit its {mask.bit_length()}-bit signal")
                word |= raw << start
            return word.to_bytes(self.length, "little")
        return self.message.encode(dict(zip(self.names, values)), scaling=True, padding=False,
                                   strict=False)

    def decode(self, data: bytes) -> list:
        """The physical values (in `names` order) of a payload of the message's length."""
        if self._struct is not None:
            return self._physical(self._struct.unpack(data))
        if self._bits is not None:
            word = int.from_bytes(data, "little")
            raws = []
            for start, mask, signed, fl in self._bits:
                raw = (word >> start) & mask
                if fl is not None:
                    raw = fl[0].unpack(fl[1].pack(raw))[0]
                elif signed and raw >> (signed - 1):
                    raw -= 1 << signed
                raws.append(raw)
            return self._physical(raws)
        d = self.message.decode(bytes(data), decode_choices=False, scaling=True)
        return [d[n] for n in self.names]


def _cantools_only(message) -> bool:
    return message.is_multiplexed() or any(
        s.byte_order != "little_endian" or s.choices or s.multiplexer_ids
        for s in message.signals)


def _struct_format(signals, length: int) -> str | None:
    """'<…' covering the payload when every signal is whole bytes of a struct width."""
    fmt, pos = ["<"], 0
    for s in signals:
        codes = _FLOAT_CODES if s.is_float else _INT_CODES
        if s.start % 8 or s.length not in codes or s.start < pos * 8:
            return None
        code = codes[s.length]
        if not s.is_float and not s.is_signed:
            code = code.upper()
        gap = s.start // 8 - pos
        fmt.append(f"{gap}x" if gap else "")
        fmt.append(code)
        pos = (s.start + s.length) // 8
    if pos > length:
        return None
    fmt.append(f"{length - pos}x" if length > pos else "")
    return "".join(fmt)
