"""Byte layout of ``trajectory_msgs/msg/JointTrajectoryPoint`` in CDR, and the strided decoding
of points that share one layout (no Python loop over points)."""
from __future__ import annotations

import numpy as np

from pwl_identifier.io.cdr.wire import NS, ORIGIN, TIME, U32

__all__ = ['POINT_MIN', 'point_layout', 'field_layout', 'strided', 'point_lengths',
           'regular_points']

#: The smallest JointTrajectoryPoint: four empty sequences and a Duration.
POINT_MIN = 4 * 4 + 8


def point_layout(start: int, lens) -> tuple:
    """Byte layout of one JointTrajectoryPoint with field lengths ``lens``.

    Parameters
    ----------
    start : int
        Offset of the point relative to the CDR origin (only ``start % 8`` matters).
    lens : sequence of 4 int
        Number of values in each field (:data:`~pwl_identifier.io.cdr.FIELDS` order).

    Returns
    -------
    counts : list of int
        Offsets (from the point's start) of the four ``uint32`` element counts.
    datas : list of int or None
        Offset of each field's first value, ``None`` for an empty field.
    time : int
        Offset of ``time_from_start``.
    size : int
        Size of the point in bytes.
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


def field_layout(start: int, field: int, n: int) -> tuple:
    """:func:`point_layout` of a point whose only non-empty field is ``field`` (``n`` values):
    ``(counts, data offset or None when n == 0, time offset, size)``."""
    lens = [n if i == field else 0 for i in range(4)]
    counts, datas, time, size = point_layout(start, lens)
    return counts, datas[field], time, size


def strided(mv, dtype: str, shape: tuple, offset: int, strides: tuple) -> np.ndarray:
    """A view of ``mv`` (no copy)."""
    return np.ndarray(shape=shape, dtype=dtype, buffer=mv, offset=offset, strides=strides)


def point_lengths(mv, pos: int, end: int) -> list | None:
    """The four field lengths of the point at buffer offset ``pos``, walking its counts; None
    when the buffer ends first."""
    lens = []
    for _ in range(4):
        pos += (-(pos - ORIGIN)) % 4
        if pos + 4 > end:
            return None
        L = U32.unpack_from(mv, pos)[0]
        pos += 4
        if L:
            pos += (-(pos - ORIGIN)) % 8
            pos += 8 * L
        lens.append(L)
    return lens


def regular_points(r, k: int, n: int):
    """Decode ``k >= 1`` points as strided blocks if they all share point 0's field lengths.

    Point 0 may be laid out differently from the others (its alignment phase depends on what
    precedes it); every later point starts at one fixed phase, so with equal lengths they share one
    layout and one stride.

    Parameters
    ----------
    r : CdrReader
        Positioned at point 0; moved past the points on success.
    k, n : int
        Number of points and of joints.

    Returns
    -------
    (offsets, fields, lengths) or None
        ``time_from_start`` (k,) int64 ns, the four ``(k, n)`` field arrays (NaN where a
        field's length is not ``n``) and the ``(k, 4)`` field lengths; None (reader unmoved)
        when the points are not regular or the buffer is too short (the general path then
        reports where).
    """
    mv, p0, end = r.mv, r.pos, r.end
    lens = point_lengths(mv, p0, end)
    if lens is None:
        return None
    rel0 = p0 - ORIGIN
    c0, d0, t0, size0 = point_layout(rel0, lens)
    c1, d1, t1, stride = point_layout(rel0 + size0, lens)
    m = k - 1
    if p0 + size0 + m * stride > end:
        return None
    p1 = p0 + size0
    if m:
        for off, L in zip(c1, lens):
            if not (strided(mv, '<u4', (m,), p1 + off, (stride,)) == L).all():
                return None
    fields = []
    for i, L in enumerate(lens):
        if L == n and n > 0:
            a = np.empty((k, n))
            a[0] = strided(mv, '<f8', (n,), p0 + d0[i], (8,))
            if m:
                a[1:] = strided(mv, '<f8', (m, n), p1 + d1[i], (stride, 8))
        else:
            a = np.full((k, n), np.nan)
        fields.append(a)
    offsets = np.empty(k, np.int64)
    sec, nsec = TIME.unpack_from(mv, p0 + t0)
    offsets[0] = sec * NS + nsec
    if m:
        secs = strided(mv, '<i4', (m,), p1 + t1, (stride,)).astype(np.int64)
        nsecs = strided(mv, '<u4', (m,), p1 + t1 + 4, (stride,))
        offsets[1:] = secs * NS + nsecs
    lengths = np.empty((k, 4), np.int64)
    lengths[:] = lens
    r.pos = p1 + m * stride
    return offsets, fields, lengths
