"""A numpy CDR codec for the project's hot-path messages (no ROS import).

The wire format is XCDR1 little endian ("plain CDR"), exactly what rclpy / Fast DDS produce: a
four-byte encapsulation header ``00 01 00 00`` followed by the message, every primitive aligned
to its own size (at most 8) relative to the first byte after the header; a string is a
``uint32`` length that counts the terminating NUL, the UTF-8 bytes and the NUL; a sequence is a
``uint32`` element count followed by the elements (an empty sequence adds no alignment).

Two message types are handled:

* ``trajectory_msgs/msg/JointTrajectory`` (the sample topics). Encoding writes only the one field
  of each point a topic carries (see :data:`TOPIC_FIELD`); decoding reads any layout and is
  vectorised when all points share one layout (the common case), so the cost does not grow with a
  Python loop over points.
* ``sensor_msgs/msg/JointState`` (the truth and the estimates).

Times are integer nanoseconds. A ``builtin_interfaces`` time is ``int32 sec`` plus
``uint32 nanosec`` with ``0 <= nanosec < 1e9``; negative times have a negative ``sec``.

Note: rclpy's ``serialize_message`` (rmw_fastrtps) returns a buffer sized by its size *estimate*
and leaves alignment padding uninitialised, so its bytes can carry garbage in padding and after
the end of the message. This encoder writes zero padding and no trailing bytes; the decoder
ignores bytes after the end of the message.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from pwl_identifier.contract import POINT_FIELDS, TOPIC_FIELD

__all__ = [
    'FIELDS', 'TOPIC_FIELD', 'CdrError', 'TrajectoryBlock', 'JointStateData',
    'encode_joint_trajectory', 'decode_joint_trajectory', 'encode_joint_state',
    'decode_joint_state', 'ns_to_time', 'time_to_ns', 'TrajectoryBatch',
    'decode_joint_trajectory_batch', 'header_stamp_ns',
]

#: The fields of a JointTrajectoryPoint and the field of each sample topic: the contract's
#: (:mod:`pwl_identifier.contract`).
FIELDS = POINT_FIELDS

#: The encapsulation header of XCDR1 little endian (CDR_LE), options 0.
ENCAPSULATION = b'\x00\x01\x00\x00'
_ORIGIN = 4          # alignment is relative to the first byte after the encapsulation header
_NS = 1_000_000_000
_INT32_MIN, _INT32_MAX = -2**31, 2**31 - 1
_U32 = struct.Struct('<I')
_TIME = struct.Struct('<iI')
_POINT_MIN = 4 * 4 + 8   # four empty sequences and a Duration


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
    sec, nsec = divmod(int(t_ns), _NS)
    if not _INT32_MIN <= sec <= _INT32_MAX:
        raise ValueError(f'{what} {t_ns} ns does not fit a builtin_interfaces time '
                         '(int32 seconds)')
    return sec, nsec


def time_to_ns(sec: int, nanosec: int) -> int:
    """Integer nanoseconds of a ``builtin_interfaces`` time ``(sec, nanosec)``."""
    return int(sec) * _NS + int(nanosec)


def header_stamp_ns(buf) -> int | None:
    """``header.stamp`` (ns) of a serialised message that starts with a ``std_msgs/Header``
    (XCDR1 little endian), without decoding the rest; None for any other buffer."""
    if len(buf) < 12 or bytes(buf[:2]) != ENCAPSULATION[:2]:
        return None
    sec, nsec = _TIME.unpack_from(buf, 4)
    return sec * _NS + nsec


# --------------------------------------------------------------------------------------------
# writing

class _Writer:
    """Append-only CDR writer (little endian, alignment relative to the header's end)."""

    __slots__ = ('buf',)

    def __init__(self) -> None:
        self.buf = bytearray(ENCAPSULATION)

    def align(self, n: int) -> None:
        pad = (-(len(self.buf) - _ORIGIN)) % n
        if pad:
            self.buf += b'\x00' * pad

    def u32(self, v: int) -> None:
        self.align(4)
        self.buf += _U32.pack(v)

    def time(self, t_ns: int, what: str) -> None:
        self.align(4)
        self.buf += _TIME.pack(*ns_to_time(t_ns, what))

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


def _point_layout(start: int, field: int, n: int):
    """Byte layout of one JointTrajectoryPoint whose only non-empty field is ``field``.

    Parameters
    ----------
    start : int
        Offset of the point relative to the CDR origin (only ``start % 8`` matters).
    field : int
        Index into :data:`FIELDS` of the field that holds ``n`` values.
    n : int
        Number of values in that field.

    Returns
    -------
    counts : list of int
        Offsets (from the point's start) of the four ``uint32`` element counts.
    data : int or None
        Offset of the first value, ``None`` when ``n == 0``.
    time : int
        Offset of ``time_from_start``.
    size : int
        Size of the point in bytes.
    """
    pos = start
    counts, data = [], None
    for i in range(4):
        pos += (-pos) % 4
        counts.append(pos - start)
        pos += 4
        if i == field and n > 0:
            pos += (-pos) % 8
            data = pos - start
            pos += 8 * n
    pos += (-pos) % 4
    time = pos - start
    pos += 8
    return counts, data, time, pos - start


def _fill_points(block: np.ndarray, layout, field: int, values: np.ndarray,
                 secs: np.ndarray, nsecs: np.ndarray) -> None:
    """Write points of one layout into ``block`` (uint8, shape (m, size)), vectorised."""
    counts, data, time, _ = layout
    m, n = values.shape
    for i, off in enumerate(counts):
        block[:, off:off + 4] = np.frombuffer(_U32.pack(n if i == field else 0), np.uint8)
    if data is not None:
        raw = np.ascontiguousarray(values, '<f8').view(np.uint8)
        block[:, data:data + 8 * n] = raw.reshape(m, 8 * n)
    t = np.empty((m, 2), '<u4')
    t[:, 0] = secs.astype('<i4').view('<u4')
    t[:, 1] = nsecs
    block[:, time:time + 8] = t.view(np.uint8).reshape(m, 8)


def encode_joint_trajectory(stamp_ns: int, joint_names: Sequence[str], offsets_ns: np.ndarray,
                            field: str, values: np.ndarray, frame_id: str = '') -> bytes:
    """Serialise a ``trajectory_msgs/msg/JointTrajectory`` whose points fill one field.

    Parameters
    ----------
    stamp_ns : int
        ``header.stamp`` in ns (the time of the first sample; may be negative).
    joint_names : sequence of str
        ``joint_names`` (``n`` names).
    offsets_ns : array_like, shape (k,)
        ``points[j].time_from_start`` in ns, each ``>= 0``.
    field : str
        One of :data:`FIELDS`: the field each point fills; the other three stay empty.
    values : array_like, shape (k, n)
        The values, float64 in SI units (m, m/s, m/s^2 or N).
    frame_id : str, optional
        ``header.frame_id``.

    Returns
    -------
    bytes
        CDR with the ``00 01 00 00`` encapsulation header, ready for ``Publisher.publish``.
    """
    if field not in FIELDS:
        raise ValueError(f'field must be one of {FIELDS}, got {field!r}')
    f = FIELDS.index(field)
    names = list(joint_names)
    offsets = np.asarray(offsets_ns)
    if offsets.ndim != 1:
        raise ValueError(f'offsets_ns must be 1-D, got shape {offsets.shape}')
    if offsets.size and not np.issubdtype(offsets.dtype, np.integer):
        raise ValueError(f'offsets_ns must be integer nanoseconds, got dtype {offsets.dtype}')
    offsets = offsets.astype(np.int64)
    k = offsets.size
    vals = np.asarray(values, dtype=np.float64)
    if k == 0 and vals.size == 0:
        vals = vals.reshape(0, len(names))
    if vals.shape != (k, len(names)):
        raise ValueError(f'values must have shape (k, n) = ({k}, {len(names)}), got {vals.shape}')
    if k and offsets.min() < 0:
        raise ValueError('offsets_ns must be >= 0 (time_from_start of each point)')
    secs, nsecs = np.divmod(offsets, _NS)
    if k and secs.max() > _INT32_MAX:
        raise ValueError('offsets_ns too large for a builtin_interfaces Duration (int32 seconds)')

    w = _Writer()
    w.header(stamp_ns, frame_id)
    w.strings(names)
    w.u32(k)
    if k == 0:
        return bytes(w.buf)
    n = len(names)
    start0 = len(w.buf) - _ORIGIN
    lay0 = _point_layout(start0, f, n)
    lay1 = _point_layout(start0 + lay0[3], f, n)
    size1 = lay1[3]
    head = len(w.buf)
    total = head + lay0[3] + (k - 1) * size1
    out = np.zeros(total, np.uint8)
    out[:head] = np.frombuffer(bytes(w.buf), np.uint8)
    _fill_points(out[head:head + lay0[3]].reshape(1, -1), lay0, f, vals[:1], secs[:1], nsecs[:1])
    if k > 1:
        blk = out[head + lay0[3]:].reshape(k - 1, size1)
        _fill_points(blk, lay1, f, vals[1:], secs[1:], nsecs[1:])
    return out.tobytes()


def encode_joint_state(stamp_ns: int, names, position, velocity=(), effort=(),
                       frame_id: str = '') -> bytes:
    """Serialise a ``sensor_msgs/msg/JointState``.

    Parameters
    ----------
    stamp_ns : int
        ``header.stamp`` in ns.
    names : sequence of str
        ``name``.
    position, velocity, effort : array_like of float
        The three float64 sequences (any lengths, as the message allows).
    frame_id : str, optional
        ``header.frame_id``.
    """
    w = _Writer()
    w.header(stamp_ns, frame_id)
    w.strings(list(names))
    w.f64seq(position)
    w.f64seq(velocity)
    w.f64seq(effort)
    return bytes(w.buf)


# --------------------------------------------------------------------------------------------
# reading

class _Reader:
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
        self.pos += (-(self.pos - _ORIGIN)) % n

    def u32(self, what: str) -> int:
        self.align(4)
        self.need(4, what)
        v = _U32.unpack_from(self.mv, self.pos)[0]
        self.pos += 4
        return v

    def time_ns(self, what: str) -> int:
        self.align(4)
        self.need(8, what)
        sec, nsec = _TIME.unpack_from(self.mv, self.pos)
        self.pos += 8
        return sec * _NS + nsec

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


@dataclass
class TrajectoryBlock:
    """A decoded ``JointTrajectory`` as arrays.

    Attributes
    ----------
    stamp_ns : int
        ``header.stamp`` in ns.
    frame_id : str
        ``header.frame_id``.
    joint_names : list of str
        ``joint_names`` (``n`` names).
    offsets_ns : ndarray, shape (k,), int64
        ``time_from_start`` of each point in ns; the sample times are ``stamp_ns + offsets_ns``.
    positions, velocities, accelerations, effort : ndarray, shape (k, n), float64
        The point fields; a row is NaN where that point's field is empty or its length is
        not ``n``.
    lengths : ndarray, shape (k, 4), int64
        The raw length of each field (in :data:`FIELDS` order) of each point.
    """

    stamp_ns: int
    frame_id: str
    joint_names: list
    offsets_ns: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    effort: np.ndarray
    lengths: np.ndarray

    def field(self, name: str) -> np.ndarray:
        """The ``(k, n)`` array of field ``name`` (one of :data:`FIELDS` or a topic name)."""
        return getattr(self, TOPIC_FIELD.get(name, name))

    @property
    def times_ns(self) -> np.ndarray:
        """Sample times ``stamp_ns + offsets_ns`` (int64 ns)."""
        return self.stamp_ns + self.offsets_ns


def _read_point(r: _Reader, j: int):
    """Read one point generally; returns (lengths, arrays, offset_ns)."""
    lens, arrs = [], []
    for name in FIELDS:
        a = r.f64seq(f'points[{j}].{name}')
        lens.append(a.size)
        arrs.append(a)
    t = r.time_ns(f'points[{j}].time_from_start')
    return lens, arrs, t


def _layout(start: int, lens) -> tuple:
    """Layout of a point with field lengths ``lens`` starting at ``start`` (relative to origin).

    Returns (count offsets, data offsets (None for empty fields), time offset, size), offsets
    measured from the point's start.
    """
    pos = start
    counts, datas = [], []
    for L in lens:
        pos += (-pos) % 4
        counts.append(pos - start)
        pos += 4
        if L:
            pos += (-pos) % 8
            datas.append(pos - start)
            pos += 8 * L
        else:
            datas.append(None)
    pos += (-pos) % 4
    return counts, datas, pos - start, pos + 8 - start


def _strided(mv, dtype: str, shape: tuple, offset: int, strides: tuple) -> np.ndarray:
    return np.ndarray(shape=shape, dtype=dtype, buffer=mv, offset=offset, strides=strides)


def _regular_points(r: _Reader, k: int, n: int):
    """Decode ``k >= 1`` points as strided blocks if they all share point 0's field lengths.

    Point 0 may be laid out differently from the others (its alignment phase depends on what
    precedes it); every later point starts at one fixed phase, so with equal lengths they share one
    layout and one stride. Returns None (reader unmoved) when the points are not regular or the
    buffer is too short (the general path then reports where).
    """
    mv, p0, end = r.mv, r.pos, r.end
    # point 0's lengths, walking its counts
    lens, pos = [], p0
    for _ in range(4):
        pos += (-(pos - _ORIGIN)) % 4
        if pos + 4 > end:
            return None
        L = _U32.unpack_from(mv, pos)[0]
        pos += 4
        if L:
            pos += (-(pos - _ORIGIN)) % 8
            pos += 8 * L
        lens.append(L)
    rel0 = p0 - _ORIGIN
    c0, d0, t0, size0 = _layout(rel0, lens)
    c1, d1, t1, stride = _layout(rel0 + size0, lens)
    m = k - 1
    if p0 + size0 + m * stride > end:
        return None
    p1 = p0 + size0
    if m:
        for off, L in zip(c1, lens):
            if not (_strided(mv, '<u4', (m,), p1 + off, (stride,)) == L).all():
                return None
    fields = []
    for i, L in enumerate(lens):
        if L == n and n > 0:
            a = np.empty((k, n))
            a[0] = _strided(mv, '<f8', (n,), p0 + d0[i], (8,))
            if m:
                a[1:] = _strided(mv, '<f8', (m, n), p1 + d1[i], (stride, 8))
        else:
            a = np.full((k, n), np.nan)
        fields.append(a)
    offsets = np.empty(k, np.int64)
    sec, nsec = _TIME.unpack_from(mv, p0 + t0)
    offsets[0] = sec * _NS + nsec
    if m:
        secs = _strided(mv, '<i4', (m,), p1 + t1, (stride,)).astype(np.int64)
        nsecs = _strided(mv, '<u4', (m,), p1 + t1 + 4, (stride,))
        offsets[1:] = secs * _NS + nsecs
    lengths = np.empty((k, 4), np.int64)
    lengths[:] = lens
    r.pos = p1 + m * stride
    return offsets, fields, lengths


def decode_joint_trajectory(buf) -> TrajectoryBlock:
    """Deserialise a ``trajectory_msgs/msg/JointTrajectory`` (CDR with encapsulation header).

    Any layout is accepted (ragged points, several fields per point); when every point has the
    same field lengths the points are decoded as strided numpy views, without a loop over points.

    Parameters
    ----------
    buf : bytes-like
        The serialised message; bytes after its end are ignored.

    Raises
    ------
    CdrError
        If the buffer is truncated or malformed.
    """
    r = _Reader(buf, 'JointTrajectory')
    stamp = r.time_ns('header.stamp')
    frame = r.string('header.frame_id')
    names = r.strings('joint_names')
    n = len(names)
    k = r.count('points', _POINT_MIN)
    res = _regular_points(r, k, n) if k else None
    if res is not None:
        offsets, f, lengths = res
        return TrajectoryBlock(stamp, frame, names, offsets, f[0], f[1], f[2], f[3], lengths)

    lengths = np.zeros((k, 4), np.int64)
    offsets = np.zeros(k, np.int64)
    out = [np.full((k, n), np.nan) for _ in FIELDS]
    for j in range(k):
        lens, arrs, t = _read_point(r, j)
        lengths[j], offsets[j] = lens, t
        if n:
            for i, a in enumerate(arrs):
                if a.size == n:
                    out[i][j] = a
    return TrajectoryBlock(stamp, frame, names, offsets, out[0], out[1], out[2], out[3], lengths)


@dataclass
class JointStateData:
    """A decoded ``sensor_msgs/msg/JointState`` (arrays float64, times in ns)."""

    stamp_ns: int
    frame_id: str
    names: list
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray

    def as_dict(self) -> dict:
        """``{name[i]: position[i]}`` (the layout of the truth and the estimates)."""
        return {nm: float(v) for nm, v in zip(self.names, self.position)}


def decode_joint_state(buf) -> JointStateData:
    """Deserialise a ``sensor_msgs/msg/JointState`` (CDR with encapsulation header).

    Raises
    ------
    CdrError
        If the buffer is truncated or malformed.
    """
    r = _Reader(buf, 'JointState')
    stamp = r.time_ns('header.stamp')
    frame = r.string('header.frame_id')
    names = r.strings('name')
    pos = r.f64seq('position')
    vel = r.f64seq('velocity')
    eff = r.f64seq('effort')
    return JointStateData(stamp, frame, names, pos, vel, eff)


# --------------------------------------------------------------------------------------------
# many messages at once (bag reading)

@dataclass
class TrajectoryBatch:
    """``m`` JointTrajectory messages of one layout, decoded together.

    Attributes
    ----------
    stamps_ns : ndarray, shape (m,), int64
        ``header.stamp`` of each message.
    frame_id : str
    joint_names : list of str
        Shared by all rows.
    offsets_ns : ndarray, shape (m, k), int64
        ``time_from_start`` of each point.
    positions, velocities, accelerations, effort : ndarray, shape (m, k, n), float64
        NaN where the field's length is not ``n`` (the same for every row).
    lengths : ndarray, shape (k, 4), int64
        Field lengths of every point (shared by all rows).
    ok : ndarray, shape (m,), bool
        Rows that have this layout; the others hold garbage and must be decoded one by one.
    """

    stamps_ns: np.ndarray
    frame_id: str
    joint_names: list
    offsets_ns: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    effort: np.ndarray
    lengths: np.ndarray
    ok: np.ndarray

    def field(self, name: str) -> np.ndarray:
        """The ``(m, k, n)`` array of field ``name`` (one of :data:`FIELDS` or a topic name)."""
        return getattr(self, TOPIC_FIELD.get(name, name))


class _Rows:
    """Fields of ``m`` equally laid out messages in one buffer, as numpy arrays.

    With equally spaced messages (the common case: topics interleaved in a fixed order) a field
    is a strided view of the buffer, no index arrays; otherwise its bytes are gathered.
    """

    def __init__(self, data: np.ndarray, starts: np.ndarray):
        self.data, self.starts = data, starts
        m = starts.shape[0]
        self.m = m
        self.step = None
        if m == 1:
            self.step = 0
        elif m > 1:
            d = int(starts[1] - starts[0])
            if d > 0 and (np.diff(starts) == d).all():
                self.step = d

    def get(self, dtype: str, offset: int, shape: tuple = (), strides: tuple = ()) -> np.ndarray:
        """Array (m, *shape) of ``dtype`` at ``offset`` (in each message) with ``strides``."""
        dt = np.dtype(dtype)
        if self.step is not None:
            return np.ndarray(shape=(self.m,) + shape, dtype=dt, buffer=self.data,
                              offset=int(self.starts[0]) + offset,
                              strides=(self.step,) + strides)
        rel = np.full(shape, offset, np.int64)
        for ax, st in enumerate(strides):
            sh = [1] * len(shape)
            sh[ax] = shape[ax]
            rel = rel + (np.arange(shape[ax]) * st).reshape(sh)
        idx = (rel.reshape(-1)[:, None] + np.arange(dt.itemsize)).reshape(-1)
        g = self.data[self.starts[:, None] + idx]
        return g.view(dt).reshape((self.m,) + shape)


def decode_joint_trajectory_batch(data: np.ndarray, starts: np.ndarray, length: int,
                                  fields: Sequence[str] = FIELDS) -> TrajectoryBatch | None:
    """Decode the ``JointTrajectory`` messages ``data[s:s + length]`` for ``s`` in ``starts``.

    The first message fixes the layout (frame_id, joint names, number of points, field lengths
    of each point, all points of one field length set); every message of the same byte length
    whose header bytes (all but the stamp) and element counts equal the first one's has that
    layout and is decoded by strided views (or fancy indexing when the messages are not equally
    spaced), with no loop over messages or points.

    Parameters
    ----------
    data : ndarray of uint8, 1-D
        A buffer holding the messages (e.g. a decompressed MCAP chunk).
    starts : ndarray of int, shape (m,)
        Offset of each message in ``data``; each message is ``length`` bytes long.
    length : int
        The common byte length.
    fields : sequence of str, optional
        The point fields to decode (others come back as empty ``(m, k, 0)`` arrays).

    Returns
    -------
    TrajectoryBatch or None
        None when the first message is malformed or its points do not share one set of field
        lengths (decode such messages one by one with :func:`decode_joint_trajectory`).
    """
    starts = np.asarray(starts, np.int64)
    m = starts.shape[0]
    if m == 0 or length < 4 or starts.min() < 0 or starts.max() + length > data.shape[0]:
        return None
    first = data[starts[0]:starts[0] + length]
    try:
        r = _Reader(first, 'JointTrajectory')
        r.time_ns('header.stamp')
        frame = r.string('header.frame_id')
        names = r.strings('joint_names')
        k = r.count('points', _POINT_MIN)
    except CdrError:
        return None
    n = len(names)
    p0 = r.pos
    lens = [0, 0, 0, 0]
    if k:
        if _regular_points(r, k, n) is None:
            return None
        pos = p0
        for i in range(4):   # point 0's lengths (valid: _regular_points accepted them)
            pos += (-(pos - _ORIGIN)) % 4
            lens[i] = _U32.unpack_from(first, pos)[0]
            pos += 4
            if lens[i]:
                pos += (-(pos - _ORIGIN)) % 8 + 8 * lens[i]
        c0, d0, t0, size0 = _layout(p0 - _ORIGIN, lens)
        c1, d1, t1, stride = _layout(p0 - _ORIGIN + size0, lens)
        p1 = p0 + size0                          # start of point 1 in the message
    rows = _Rows(data, starts)
    # rows with the same header bytes (not the stamp) and the same element counts
    ok = (rows.get('u1', 0, (4,), (1,)) == first[:4]).all(axis=1)
    if p0 > 12:
        ok &= (rows.get('u1', 12, (p0 - 12,), (1,)) == first[12:p0]).all(axis=1)
    for i in range(4) if k else ():
        ok &= rows.get('<u4', p0 + c0[i]) == lens[i]
        if k > 1:
            ok &= (rows.get('<u4', p1 + c1[i], (k - 1,), (stride,)) == lens[i]).all(axis=1)
    stamps = rows.get('<i4', 4).astype(np.int64) * _NS + rows.get('<u4', 8)
    offsets = np.empty((m, k), np.int64)
    out = {}
    if k:
        offsets[:, 0] = rows.get('<i4', p0 + t0).astype(np.int64) * _NS + \
            rows.get('<u4', p0 + t0 + 4)
        if k > 1:
            offsets[:, 1:] = rows.get('<i4', p1 + t1, (k - 1,), (stride,)).astype(np.int64) \
                * _NS + rows.get('<u4', p1 + t1 + 4, (k - 1,), (stride,))
    for i, name in enumerate(FIELDS):
        if name not in fields and TOPIC_FIELD.get(name) not in fields:
            out[name] = np.empty((m, k, 0))
        elif k and lens[i] == n and n > 0:
            a = np.empty((m, k, n))
            a[:, 0] = rows.get('<f8', p0 + d0[i], (n,), (8,))
            if k > 1:
                a[:, 1:] = rows.get('<f8', p1 + d1[i], (k - 1, n), (stride, 8))
            out[name] = a
        else:
            out[name] = np.full((m, k, n), np.nan)
    lengths = np.empty((k, 4), np.int64)
    lengths[:] = lens
    return TrajectoryBatch(stamps, frame, names, offsets, out['positions'], out['velocities'],
                           out['accelerations'], out['effort'], lengths, ok)
