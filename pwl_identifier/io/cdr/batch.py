"""Many ``JointTrajectory`` messages of one layout decoded together (bag reading): strided views
of the buffer that holds them, no loop over messages or points."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from pwl_identifier.contract import TOPIC_FIELD
from pwl_identifier.io.cdr.layout import POINT_MIN, point_layout, regular_points
from pwl_identifier.io.cdr.trajectory import FIELDS
from pwl_identifier.io.cdr.wire import NS, ORIGIN, CdrError, CdrReader

__all__ = ['TrajectoryBatch', 'decode_joint_trajectory_batch']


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

    def times_ns(self, offset: int, shape: tuple = (), strides: tuple = ()) -> np.ndarray:
        """A ``builtin_interfaces`` time at ``offset`` of every message, int64 ns."""
        return self.get('<i4', offset, shape, strides).astype(np.int64) * NS + \
            self.get('<u4', offset + 4, shape, strides)


class _Layout:
    """The layout of the first message of a batch: its header and, when it has points
    (``k >= 1``, all of one set of field lengths ``lens``), where point 0 (at ``p0``) and the
    later points (from ``p1``, every ``stride`` bytes) hold their counts, values and times."""

    def __init__(self, first: np.ndarray):
        r = CdrReader(first, 'JointTrajectory')
        r.time_ns('header.stamp')
        self.frame = r.string('header.frame_id')
        self.names = r.strings('joint_names')
        self.k = r.count('points', POINT_MIN)
        self.n = len(self.names)
        self.p0 = r.pos
        self.lens = [0, 0, 0, 0]
        self.regular = True
        if self.k:
            res = regular_points(r, self.k, self.n)
            if res is None:
                self.regular = False
                return
            self.lens = res[2][0].tolist()
            rel0 = self.p0 - ORIGIN
            self.c0, self.d0, self.t0, size0 = point_layout(rel0, self.lens)
            self.c1, self.d1, self.t1, self.stride = point_layout(rel0 + size0, self.lens)
            self.p1 = self.p0 + size0           # start of point 1 in the message

    def matches(self, rows: _Rows, first: np.ndarray) -> np.ndarray:
        """Rows with the first message's header bytes (not the stamp) and element counts."""
        k, p0 = self.k, self.p0
        ok = (rows.get('u1', 0, (4,), (1,)) == first[:4]).all(axis=1)
        if p0 > 12:
            ok &= (rows.get('u1', 12, (p0 - 12,), (1,)) == first[12:p0]).all(axis=1)
        for i in range(4) if k else ():
            ok &= rows.get('<u4', p0 + self.c0[i]) == self.lens[i]
            if k > 1:
                ok &= (rows.get('<u4', self.p1 + self.c1[i], (k - 1,), (self.stride,))
                       == self.lens[i]).all(axis=1)
        return ok

    def offsets(self, rows: _Rows) -> np.ndarray:
        """``time_from_start`` (m, k) of every point of every row."""
        k = self.k
        offsets = np.empty((rows.m, k), np.int64)
        if k:
            offsets[:, 0] = rows.times_ns(self.p0 + self.t0)
            if k > 1:
                offsets[:, 1:] = rows.times_ns(self.p1 + self.t1, (k - 1,), (self.stride,))
        return offsets

    def field(self, rows: _Rows, i: int) -> np.ndarray:
        """Field ``i`` (m, k, n) of every row (NaN when its length is not ``n``)."""
        m, k, n = rows.m, self.k, self.n
        if not (k and self.lens[i] == n and n > 0):
            return np.full((m, k, n), np.nan)
        a = np.empty((m, k, n))
        a[:, 0] = rows.get('<f8', self.p0 + self.d0[i], (n,), (8,))
        if k > 1:
            a[:, 1:] = rows.get('<f8', self.p1 + self.d1[i], (k - 1, n), (self.stride, 8))
        return a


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
        lengths (decode such messages one by one with
        :func:`~pwl_identifier.io.cdr.decode_joint_trajectory`).
    """
    starts = np.asarray(starts, np.int64)
    m = starts.shape[0]
    if m == 0 or length < 4 or starts.min() < 0 or starts.max() + length > data.shape[0]:
        return None
    first = data[starts[0]:starts[0] + length]
    try:
        lay = _Layout(first)
    except CdrError:
        return None
    if not lay.regular:
        return None
    rows = _Rows(data, starts)
    ok = lay.matches(rows, first)
    stamps = rows.times_ns(4)
    offsets = lay.offsets(rows)
    out = {}
    for i, name in enumerate(FIELDS):
        if name not in fields and TOPIC_FIELD.get(name) not in fields:
            out[name] = np.empty((m, lay.k, 0))
        else:
            out[name] = lay.field(rows, i)
    lengths = np.empty((lay.k, 4), np.int64)
    lengths[:] = lay.lens
    return TrajectoryBatch(stamps, lay.frame, lay.names, offsets, out['positions'],
                           out['velocities'], out['accelerations'], out['effort'], lengths, ok)
