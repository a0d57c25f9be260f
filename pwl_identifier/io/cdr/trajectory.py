"""``trajectory_msgs/msg/JointTrajectory`` (the sample topics) in CDR, one message at a time.

Encoding writes only the one field of each point a topic carries (see
:data:`~pwl_identifier.contract.TOPIC_FIELD`); decoding reads any layout and is vectorised when
all points share one layout (the common case), so the cost does not grow with a Python loop
over points.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from pwl_identifier.contract import POINT_FIELDS, TOPIC_FIELD
from pwl_identifier.io.cdr.layout import POINT_MIN, field_layout, regular_points
from pwl_identifier.io.cdr.wire import INT32_MAX, NS, ORIGIN, U32, CdrReader, CdrWriter

__all__ = ['FIELDS', 'TrajectoryBlock', 'encode_joint_trajectory', 'decode_joint_trajectory']

#: The fields of a JointTrajectoryPoint: the contract's (:mod:`pwl_identifier.contract`).
FIELDS = POINT_FIELDS


# --------------------------------------------------------------------------------------------
# writing

def _fill_points(block: np.ndarray, layout, field: int, values: np.ndarray,
                 secs: np.ndarray, nsecs: np.ndarray) -> None:
    """Write points of one layout into ``block`` (uint8, shape (m, size)), vectorised."""
    counts, data, time, _ = layout
    m, n = values.shape
    for i, off in enumerate(counts):
        block[:, off:off + 4] = np.frombuffer(U32.pack(n if i == field else 0), np.uint8)
    if data is not None:
        raw = np.ascontiguousarray(values, '<f8').view(np.uint8)
        block[:, data:data + 8 * n] = raw.reshape(m, 8 * n)
    t = np.empty((m, 2), '<u4')
    t[:, 0] = secs.astype('<i4').view('<u4')
    t[:, 1] = nsecs
    block[:, time:time + 8] = t.view(np.uint8).reshape(m, 8)


def _check_points(n: int, offsets_ns, values):
    """Validate the points of :func:`encode_joint_trajectory`: ``(values (k, n) float64,
    seconds, nanoseconds)`` of each ``time_from_start``."""
    offsets = np.asarray(offsets_ns)
    if offsets.ndim != 1:
        raise ValueError(f'offsets_ns must be 1-D, got shape {offsets.shape}')
    if offsets.size and not np.issubdtype(offsets.dtype, np.integer):
        raise ValueError(f'offsets_ns must be integer nanoseconds, got dtype {offsets.dtype}')
    offsets = offsets.astype(np.int64)
    k = offsets.size
    vals = np.asarray(values, dtype=np.float64)
    if k == 0 and vals.size == 0:
        vals = vals.reshape(0, n)
    if vals.shape != (k, n):
        raise ValueError(f'values must have shape (k, n) = ({k}, {n}), got {vals.shape}')
    if k and offsets.min() < 0:
        raise ValueError('offsets_ns must be >= 0 (time_from_start of each point)')
    secs, nsecs = np.divmod(offsets, NS)
    if k and secs.max() > INT32_MAX:
        raise ValueError('offsets_ns too large for a builtin_interfaces Duration (int32 seconds)')
    return vals, secs, nsecs


def _write_points(head: bytes, f: int, vals: np.ndarray, secs: np.ndarray,
                  nsecs: np.ndarray) -> bytes:
    """``head`` (the message up to its points) followed by the ``k >= 1`` points, each filling
    field ``f``: point 0 in its own layout, the others in one strided block."""
    k, n = vals.shape
    start0 = len(head) - ORIGIN
    lay0 = field_layout(start0, f, n)
    lay1 = field_layout(start0 + lay0[3], f, n)
    size0, size1 = lay0[3], lay1[3]
    h = len(head)
    out = np.zeros(h + size0 + (k - 1) * size1, np.uint8)
    out[:h] = np.frombuffer(head, np.uint8)
    _fill_points(out[h:h + size0].reshape(1, -1), lay0, f, vals[:1], secs[:1], nsecs[:1])
    if k > 1:
        blk = out[h + size0:].reshape(k - 1, size1)
        _fill_points(blk, lay1, f, vals[1:], secs[1:], nsecs[1:])
    return out.tobytes()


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
    names = list(joint_names)
    vals, secs, nsecs = _check_points(len(names), offsets_ns, values)
    w = CdrWriter()
    w.header(stamp_ns, frame_id)
    w.strings(names)
    w.u32(vals.shape[0])
    if vals.shape[0] == 0:
        return bytes(w.buf)
    return _write_points(bytes(w.buf), FIELDS.index(field), vals, secs, nsecs)


# --------------------------------------------------------------------------------------------
# reading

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


def _read_point(r: CdrReader, j: int):
    """Read one point generally; returns (lengths, arrays, offset_ns)."""
    lens, arrs = [], []
    for name in FIELDS:
        a = r.f64seq(f'points[{j}].{name}')
        lens.append(a.size)
        arrs.append(a)
    t = r.time_ns(f'points[{j}].time_from_start')
    return lens, arrs, t


def _read_points(r: CdrReader, k: int, n: int):
    """The general path: ``k`` points of any layout, one by one (see :func:`regular_points`
    for what it returns)."""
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
    return offsets, out, lengths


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
    r = CdrReader(buf, 'JointTrajectory')
    stamp = r.time_ns('header.stamp')
    frame = r.string('header.frame_id')
    names = r.strings('joint_names')
    n = len(names)
    k = r.count('points', POINT_MIN)
    res = regular_points(r, k, n) if k else None
    if res is None:
        res = _read_points(r, k, n)
    offsets, f, lengths = res
    return TrajectoryBlock(stamp, frame, names, offsets, f[0], f[1], f[2], f[3], lengths)
