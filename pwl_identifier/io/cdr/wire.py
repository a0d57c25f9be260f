"""CDR primitives: the encapsulation header, alignment, times, a writer and a bounds-checked
reader (XCDR1 little endian; see :mod:`pwl_identifier.io.cdr`)."""
from __future__ import annotations

import struct
from typing import Sequence

import numpy as np

__all__ = ['ENCAPSULATION', 'ORIGIN', 'NS', 'INT32_MAX', 'U32', 'TIME', 'CdrError',
           'CdrWriter', 'CdrReader', 'ns_to_time', 'time_to_ns', 'header_stamp_ns']

#: The encapsulation header of XCDR1 little endian (CDR_LE), options 0.
ENCAPSULATION = b'\x00\x01\x00\x00'
#: Alignment is relative to the first byte after the encapsulation header.
ORIGIN = 4
NS = 1_000_000_000
INT32_MIN, INT32_MAX = -2**31, 2**31 - 1
U32 = struct.Struct('<I')
#: A ``builtin_interfaces`` Time or Duration: ``int32 sec``, ``uint32 nanosec``.
TIME = struct.Struct('<iI')


class CdrError(ValueError):
    """A truncated or malformed CDR buffer; the message says what and at which byte offset."""


# --------------------------------------------------------------------------------------------
# times

def ns_to_time(t_ns: int, what: str = 'time') -> tuple[int, int]:
    """Split integer nanoseconds into ``(sec, nanosec)`` of a ``builtin_interfaces`` time.

    Raises
    ------
    ValueError
        If ``sec`` does not fit in an ``int32``.
    """
    sec, nsec = divmod(int(t_ns), NS)
    if not INT32_MIN <= sec <= INT32_MAX:
        raise ValueError(f'{what} {t_ns} ns does not fit a builtin_interfaces time '
                         '(int32 seconds)')
    return sec, nsec


def time_to_ns(sec: int, nanosec: int) -> int:
    """Integer nanoseconds of a ``builtin_interfaces`` time ``(sec, nanosec)``."""
    return int(sec) * NS + int(nanosec)


def header_stamp_ns(buf) -> int | None:
    """``header.stamp`` (ns) of a serialised message that starts with a ``std_msgs/Header``
    (XCDR1 little endian), without decoding the rest; None for any other buffer."""
    if len(buf) < 12 or bytes(buf[:2]) != ENCAPSULATION[:2]:
        return None
    sec, nsec = TIME.unpack_from(buf, 4)
    return sec * NS + nsec


# --------------------------------------------------------------------------------------------
# writing

class CdrWriter:
    """Append-only CDR writer (little endian, alignment relative to the header's end)."""

    __slots__ = ('buf',)

    def __init__(self) -> None:
        self.buf = bytearray(ENCAPSULATION)

    def align(self, n: int) -> None:
        pad = (-(len(self.buf) - ORIGIN)) % n
        if pad:
            self.buf += b'\x00' * pad

    def u32(self, v: int) -> None:
        self.align(4)
        self.buf += U32.pack(v)

    def time(self, t_ns: int, what: str) -> None:
        self.align(4)
        self.buf += TIME.pack(*ns_to_time(t_ns, what))

    def string(self, s: str) -> None:
        if not isinstance(s, str):
            raise TypeError(f'expected a str, got {type(s).__name__}')
        b = s.encode('utf-8')
        if b'\x00' in b:
            raise ValueError(f'string {s!r} contains a NUL character, CDR cannot carry it')
        self.u32(len(b) + 1)
        self.buf += b
        self.buf += b'\x00'

    def strings(self, seq: Sequence[str]) -> None:
        self.u32(len(seq))
        for s in seq:
            self.string(s)

    def header(self, stamp_ns: int, frame_id: str) -> None:
        self.time(stamp_ns, 'header.stamp')
        self.string(frame_id)

    def f64seq(self, values) -> None:
        a = np.ascontiguousarray(values, dtype='<f8')
        if a.ndim != 1:
            raise ValueError(f'expected a 1-D float64 sequence, got shape {a.shape}')
        self.u32(a.size)
        if a.size:
            self.align(8)
            self.buf += a.tobytes()


# --------------------------------------------------------------------------------------------
# reading

class CdrReader:
    """Bounds-checked CDR reader over a contiguous byte buffer."""

    __slots__ = ('mv', 'pos', 'end', 'what')

    def __init__(self, buf, what: str) -> None:
        try:
            mv = memoryview(buf)
        except TypeError:
            raise CdrError(f'{what}: expected bytes-like data, got {type(buf).__name__}') from None
        if mv.ndim != 1 or mv.itemsize != 1:
            mv = mv.cast('B')
        self.mv = mv
        self.end = len(mv)
        self.what = what
        if self.end < 4:
            raise CdrError(f'{what}: truncated buffer of {self.end} bytes, no encapsulation '
                           'header')
        if mv[0] != 0 or mv[1] != 1:
            raise CdrError(f'{what}: unsupported encapsulation {bytes(mv[:2]).hex()} at offset 0 '
                           '(expected 0001, XCDR1 little endian)')
        self.pos = 4

    def fail(self, msg: str, pos: int | None = None):
        raise CdrError(f'{self.what}: {msg} at offset {self.pos if pos is None else pos}')

    def need(self, nbytes: int, what: str) -> None:
        if self.pos + nbytes > self.end:
            self.fail(f'truncated buffer ({self.end} bytes) reading {what}, needs {nbytes} bytes')

    def align(self, n: int) -> None:
        self.pos += (-(self.pos - ORIGIN)) % n

    def u32(self, what: str) -> int:
        self.align(4)
        self.need(4, what)
        v = U32.unpack_from(self.mv, self.pos)[0]
        self.pos += 4
        return v

    def time_ns(self, what: str) -> int:
        self.align(4)
        self.need(8, what)
        sec, nsec = TIME.unpack_from(self.mv, self.pos)
        self.pos += 8
        return sec * NS + nsec

    def count(self, what: str, min_size: int) -> int:
        self.align(4)
        at = self.pos
        c = self.u32(what + ' length')
        if c * min_size > self.end - self.pos:
            self.fail(f'{what} length {c} exceeds the {self.end - self.pos} bytes left', at)
        return c

    def string(self, what: str) -> str:
        self.align(4)
        at = self.pos
        n = self.u32(what + ' length')
        self.need(n, what)
        raw = bytes(self.mv[self.pos:self.pos + n])
        self.pos += n
        if raw.endswith(b'\x00'):
            raw = raw[:-1]
        try:
            return raw.decode('utf-8')
        except UnicodeDecodeError as e:
            self.fail(f'{what} is not valid UTF-8 ({e.reason})', at)

    def strings(self, what: str) -> list[str]:
        c = self.count(what, 4)
        return [self.string(f'{what}[{i}]') for i in range(c)]

    def f64seq(self, what: str) -> np.ndarray:
        c = self.count(what, 8)
        if c == 0:
            return np.empty(0)
        self.align(8)
        self.need(8 * c, what)
        a = np.frombuffer(self.mv, '<f8', count=c, offset=self.pos).astype(np.float64)
        self.pos += 8 * c
        return a
