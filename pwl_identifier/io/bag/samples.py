"""The samples of a bag's sample topics as numpy arrays: per topic (:class:`TopicSamples`), per
bag (:class:`BagSamples`) or per stretch of a bag (:class:`SampleChunk`), and the buffer that
gathers decoded blocks into them (:class:`SampleBuffer`)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ['TopicSamples', 'BagSamples', 'SampleChunk', 'SampleBuffer']


@dataclass
class TopicSamples:
    """The samples of one sample topic, concatenated over the bag, sorted by time.

    Attributes
    ----------
    topic : str
        The recorded topic name.
    names : list of str
        ``joint_names`` (the DOF names).
    times_ns : ndarray, shape (N,), int64
        Sample times ``header.stamp + time_from_start``.
    values : ndarray, shape (N, len(names)), float64
        The topic's field (SI units); NaN rows where a point lacked it.
    message_count : int
    """

    topic: str
    names: list
    times_ns: np.ndarray
    values: np.ndarray
    message_count: int


@dataclass
class BagSamples:
    """What :func:`~pwl_identifier.io.bag.reader.read_samples` found: per relative topic name,
    its :class:`TopicSamples`."""

    path: str
    topics: dict = field(default_factory=dict)
    truth: dict | None = None
    timing: dict = field(default_factory=dict)     # seconds spent: read/decode/sort

    def __getitem__(self, name: str) -> TopicSamples:
        return self.topics[name]

    def __contains__(self, name: str) -> bool:
        return name in self.topics


@dataclass
class SampleChunk:
    """The samples of the sample topics logged in one stretch of a bag (see
    :meth:`~pwl_identifier.io.bag.file_reader.BagReader.iter_samples`).

    Attributes
    ----------
    topics : dict
        Per relative topic name present in this stretch, its :class:`TopicSamples` (the
        samples of this stretch only, in log-time order; ``message_count`` its messages).
    log_time_ns : int
        Every message logged up to this time (inclusive) has been given, in this chunk or
        before it.
    """

    topics: dict
    log_time_ns: int

    def __getitem__(self, name: str) -> TopicSamples:
        return self.topics[name]

    def __contains__(self, name: str) -> bool:
        return name in self.topics


class SampleBuffer:
    """Accumulates (times, values) blocks into one preallocated pair of arrays.

    Capacity is ``messages x samples per message`` of the first block (fresh memory is slow to
    touch the first time, so the samples are copied once, not kept as parts and concatenated);
    a block that does not fit grows the arrays.
    """

    def __init__(self, messages: int, logged: bool = False):
        self.messages = messages
        self.t = None
        self.v = None
        self.count = 0
        #: with ``logged``: per sample, its message's log time and 1 on a message's first one
        self.lt: list | None = [] if logged else None
        self.first: list = []

    def add(self, t: np.ndarray, v: np.ndarray, messages: int,
            log_times: np.ndarray | None = None) -> None:
        """Append the samples ``t`` (k,) and ``v`` (k, n) (any shape of k*n) of ``messages``
        (their log times ``log_times``, one per message, when logged)."""
        k = t.shape[0]
        v = v.reshape(k, -1)
        if self.lt is not None:
            per = k // max(1, messages)
            lt = np.asarray(log_times, np.int64)
            self.lt.append(np.repeat(lt, per) if per * messages == k else
                           np.full(k, lt[-1] if lt.size else 0, np.int64))
            first = np.zeros(k, np.int64)
            first[::max(1, per)] = 1
            self.first.append(first)
        if self.t is None:
            per = -(-k // max(1, messages))
            cap = max(k, self.messages * per)
            self.t = np.empty(cap, np.int64)
            self.v = np.empty((cap, v.shape[1]))
        if self.count + k > self.t.shape[0]:
            cap = max(self.count + k, 2 * self.t.shape[0])
            t_new, v_new = np.empty(cap, np.int64), np.empty((cap, self.v.shape[1]))
            t_new[:self.count], v_new[:self.count] = self.t[:self.count], self.v[:self.count]
            self.t, self.v = t_new, v_new
        self.t[self.count:self.count + k] = t
        self.v[self.count:self.count + k] = v
        self.count += k

    def result(self, n: int):
        if self.t is None:
            return np.empty(0, np.int64), np.empty((0, n))
        return self.t[:self.count], self.v[:self.count]

    def logged_result(self, n: int):
        """``(log times, times, values, first-of-message flags)`` (``logged`` only)."""
        t, v = self.result(n)
        if not self.lt:
            e = np.empty(0, np.int64)
            return e, t, v, e
        return np.concatenate(self.lt), t, v, np.concatenate(self.first)
