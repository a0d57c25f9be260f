"""Read rosbag2 MCAP bags: raw messages, the sample topics as numpy arrays, the truth.

:func:`read_samples` is the fast path of offline identification: each chunk is decompressed
once, its messages are found through the MCAP message indexes and decoded in batches of one
layout (:func:`pwl_identifier.io.cdr.decode_joint_trajectory_batch`), so the time spent per
message is a few array operations, not a Python loop.
"""
from __future__ import annotations

import heapq
import os
import re
import time
from dataclasses import dataclass, field, replace
from typing import Iterable, Iterator, Sequence

import numpy as np

from pwl_identifier.io import cdr
from pwl_identifier.io.bag.format import (JOINT_STATE_TYPE, SAMPLE_TOPICS, TRAJECTORY_TYPE,
                                          BagError, parse_offered_qos)
from pwl_identifier.io.bag.mcap_io import (Channel, McapFile, Schema, locate_messages,
                                           read_loose_message, scan_chunk_messages)

__all__ = ['BagReader', 'BagDirectoryReader', 'open_bag', 'bag_files', 'TopicSamples',
           'BagSamples', 'SampleChunk', 'iter_messages', 'read_samples', 'read_truth',
           'match_topic']


def match_topic(topic: str, name: str, namespace: str | None = None) -> bool:
    """Whether recorded ``topic`` is the relative name ``name`` (in ``namespace`` if given).

    ``/velocity`` and ``/rig1/velocity`` both match ``velocity``; with ``namespace='/rig1'``
    only the second does. An absolute ``name`` must match exactly.
    """
    if name.startswith('/'):
        return topic == name
    if namespace is not None:
        ns = '/' + namespace.strip('/')
        return topic == (ns.rstrip('/') + '/' + name if ns != '/' else '/' + name)
    return topic == name or topic.endswith('/' + name)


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
    """What :func:`read_samples` found: per relative topic name, its :class:`TopicSamples`."""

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
    :meth:`BagReader.iter_samples`).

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


class BagReader:
    """An open MCAP bag (memory mapped).

    Parameters
    ----------
    path : str or os.PathLike
    allow_truncated : bool, optional
        Read an unfinished file (no summary) by scanning its complete chunks instead of
        raising :class:`BagError`.
    """

    def __init__(self, path, *, allow_truncated: bool = False):
        self.file = McapFile(path, allow_truncated=allow_truncated)
        self.path = self.file.path
        c = self.file.contents
        self.schemas: dict[int, Schema] = dict(c.schemas)
        self.channels: dict[int, Channel] = dict(c.channels)
        self._scanned: dict[int, tuple] = {}
        if not c.has_summary:
            self._scan_chunks()

    def close(self):
        self._scanned.clear()
        self.file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------------ metadata
    @property
    def contents(self):
        return self.file.contents

    @property
    def parts(self) -> list:
        """The files of the bag (this one): see :class:`BagDirectoryReader`."""
        return [self]

    def type_of(self, channel_id: int) -> str:
        ch = self.channels[channel_id]
        sc = self.schemas.get(ch.schema_id)
        return sc.name if sc else ''

    def topics(self) -> dict[str, str]:
        """``{topic: type_name}``."""
        return {ch.topic: self.type_of(cid) for cid, ch in self.channels.items()}

    def qos(self, topic: str):
        """The offered QoS profiles recorded for ``topic`` (list of QosProfile)."""
        for ch in self.channels.values():
            if ch.topic == topic:
                return parse_offered_qos(ch.metadata.get('offered_qos_profiles', ''))
        raise BagError(f"{self.path} has no topic '{topic}'")

    def message_counts(self) -> dict[str, int]:
        """``{topic: count}`` (from Statistics when present, else by counting)."""
        st = self.file.contents.statistics
        if st is not None and st.channel_message_counts:
            return {ch.topic: int(st.channel_message_counts.get(cid, 0))
                    for cid, ch in self.channels.items()}
        counts = {ch.topic: 0 for ch in self.channels.values()}
        for topic, _t, _lt, _d in self.iter_messages():
            counts[topic] += 1
        return counts

    def find_channel(self, name: str, type_name: str | None, namespace: str | None = None,
                     required: bool = True) -> Channel | None:
        """The one channel whose topic matches relative ``name`` (see :func:`match_topic`).

        Raises
        ------
        BagError
            No such topic (when ``required``), several candidates, or another type.
        """
        cands = [ch for ch in self.channels.values() if match_topic(ch.topic, name, namespace)]
        if not cands:
            if not required:
                return None
            have = ', '.join(sorted(self.topics())) or 'none'
            raise BagError(f"{self.path} has no '{name}' topic (topics in the bag: {have})")
        if len(cands) > 1:
            raise BagError(f"{self.path} has several '{name}' topics "
                           f"({', '.join(sorted(c.topic for c in cands))}): choose a namespace")
        ch = cands[0]
        if type_name is not None and self.type_of(ch.id) != type_name:
            raise BagError(f"topic {ch.topic} in {self.path} has type "
                           f"{self.type_of(ch.id) or 'unknown'}, expected {type_name}")
        if ch.message_encoding != 'cdr':
            raise BagError(f"topic {ch.topic} in {self.path} has message encoding "
                           f"'{ch.message_encoding}', expected cdr")
        return ch

    # ------------------------------------------------------------------ chunks
    def _scan_chunks(self):
        """No summary: open every chunk once for its schemas, channels and message positions."""
        good = []
        for ch in self.file.contents.chunks:
            try:
                data = self.file.chunk_records(ch)
                schemas, channels, msgs = scan_chunk_messages(data)
            except BagError as e:
                self.file.contents.problems.append(str(e))
                continue
            for s in schemas:
                self.schemas.setdefault(s.id, s)
            for c in channels:
                self.channels.setdefault(c.id, c)
            good.append(ch)
        self.file.contents.chunks = good

    def _chunk_messages(self, ch, data: np.ndarray, channel_ids: set) -> dict:
        """``{channel_id: (log_times, starts, lengths)}`` of one chunk's messages, file order."""
        out = {}
        if ch.message_index_offsets:
            for cid in channel_ids:
                idx = self.file.message_index(ch, cid)
                if idx is None or idx.shape[0] == 0:
                    continue
                order = np.argsort(idx[:, 1], kind='stable')
                lt, st, ln = locate_messages(data, idx[order, 1], cid,
                                             f'{self.path}: chunk at offset {ch.offset}')
                out[cid] = (lt, st, ln)
            return out
        _s, _c, msgs = scan_chunk_messages(data)
        per: dict[int, list] = {}
        for cid, lt, _pt, _seq, s, e in msgs:
            if cid in channel_ids:
                per.setdefault(cid, []).append((lt, s, e - s))
        for cid, rows in per.items():
            a = np.array(rows, np.int64).reshape(-1, 3)
            out[cid] = (a[:, 0], a[:, 1], a[:, 2])
        return out

    # ------------------------------------------------------------------ messages
    def iter_messages(self, topics: Iterable[str] | None = None
                      ) -> Iterator[tuple[str, str, int, bytes]]:
        """``(topic, type_name, log_time_ns, data)`` in log-time order.

        Parameters
        ----------
        topics : iterable of str, optional
            Recorded topic names (exact) or relative names (see :func:`match_topic`).
        """
        want = self._select(topics)
        if not want:
            return
        chunks = self.file.contents.chunks
        loose = self.file.contents.loose_messages
        overlapping = loose or any(b.start_time < a.end_time for a, b in zip(chunks, chunks[1:]))
        if overlapping:
            yield from sorted(self._iter_file_order(want), key=lambda r: r[2])
        else:
            yield from self._iter_file_order(want, sort_chunk=True)

    def _select(self, topics) -> set:
        if topics is None:
            return set(self.channels)
        names = list(topics)
        want = {cid for cid, ch in self.channels.items()
                if any(match_topic(ch.topic, n) for n in names)}
        return want

    def _iter_file_order(self, want: set, sort_chunk: bool = False):
        types = {cid: self.type_of(cid) for cid in want}
        for ch in self.file.contents.chunks:
            if ch.message_index_offsets and want.isdisjoint(ch.message_index_offsets):
                continue           # its message indexes say it holds none of these topics
            data = self.file.chunk_records(ch)
            found = self._chunk_messages(ch, data, want)
            rows = []
            for cid, (lt, st, ln) in found.items():
                rows.extend(zip(lt.tolist(), st.tolist(), ln.tolist(), [cid] * lt.shape[0]))
            if sort_chunk:
                rows.sort(key=lambda r: (r[0], r[1]))
            for lt, s, n, cid in rows:
                yield self.channels[cid].topic, types[cid], lt, data[s:s + n].tobytes()
        for off in self.file.contents.loose_messages:
            cid, lt, _pt, _seq, d = read_loose_message(self.file.mv, off)
            if cid in want:
                yield self.channels[cid].topic, types[cid], lt, d

    # ------------------------------------------------------------------ samples
    def read_samples(self, topics: Sequence[str] = SAMPLE_TOPICS, *,
                     namespace: str | None = None, required: Sequence[str] | None = None,
                     truth: bool = True, allow_empty: bool = False) -> BagSamples:
        """The samples of the sample topics as arrays (see :func:`read_samples`).

        ``allow_empty``: a topic without messages gives empty arrays instead of raising (a
        part of a split recording may hold none).
        """
        t0 = time.perf_counter()
        chans, fields = self._sample_channels(topics, namespace, required)
        totals = self._message_totals(set(chans))
        parts: dict[int, _Samples] = {cid: _Samples(totals.get(cid, 0)) for cid in chans}
        names: dict[int, list] = {}
        counts = {cid: 0 for cid in chans}
        t_read = t_decode = 0.0
        for ch in self.file.contents.chunks:
            ta = time.perf_counter()
            data = self.file.chunk_records(ch)
            found = self._chunk_messages(ch, data, set(chans))
            tb = time.perf_counter()
            t_read += tb - ta
            for cid, (lt, st, ln) in found.items():
                topic = self.channels[cid].topic
                fld = fields[cid]
                counts[cid] += lt.shape[0]
                for L in np.unique(ln):
                    sel = st[ln == L]
                    self._decode_group(data, sel, int(L), fld, topic, names, cid, parts[cid])
            t_decode += time.perf_counter() - tb
        for off in self.file.contents.loose_messages:
            cid, _lt, _pt, _seq, d = read_loose_message(self.file.mv, off)
            if cid in chans:
                counts[cid] += 1
                self._decode_one(d, fields[cid], self.channels[cid].topic,
                                 names, cid, parts[cid])
        tc = time.perf_counter()
        out = BagSamples(self.path)
        for cid, name in chans.items():
            topic = self.channels[cid].topic
            if not parts[cid].count and not allow_empty:
                raise BagError(f'topic {topic} in {self.path} has no messages')
            times, values = parts[cid].result(len(names.get(cid, ())))
            if times.size > 1 and (times[1:] < times[:-1]).any():
                order = np.argsort(times, kind='stable')
                times, values = times[order], values[order]
            out.topics[name] = TopicSamples(topic, list(names.get(cid, ())), times, values,
                                            counts[cid])
        t_sort = time.perf_counter() - tc
        if truth:
            out.truth = self.read_truth(namespace=namespace)
        out.timing = {'read_decompress_s': t_read, 'decode_s': t_decode, 'concat_sort_s': t_sort,
                      'total_s': time.perf_counter() - t0}
        return out

    def _sample_channels(self, topics, namespace, required):
        """``({channel id: name}, {channel id: field})`` of the sample topics ``topics``."""
        required = list(topics) if required is None else list(required)
        chans, fields = {}, {}
        for name in topics:
            fld = cdr.TOPIC_FIELD.get(name.rstrip('/').rsplit('/', 1)[-1])
            if fld is None:
                raise BagError(f"'{name}' is not a sample topic (one of "
                               f"{', '.join(SAMPLE_TOPICS)}): no known field holds its samples")
            ch = self.find_channel(name, TRAJECTORY_TYPE, namespace, required=name in required)
            if ch is not None:
                chans[ch.id] = name
                fields[ch.id] = fld
        return chans, fields

    def iter_samples(self, topics: Sequence[str] = SAMPLE_TOPICS, *,
                     namespace: str | None = None, required: Sequence[str] | None = None,
                     ) -> Iterator[SampleChunk]:
        """The samples of the sample topics, one :class:`SampleChunk` per MCAP chunk, in
        log-time order, with bounded memory (the streaming counterpart of
        :meth:`read_samples`).

        Chunks are taken in the order of their first log time; the messages of chunks whose
        log times overlap are merged by log time (a message is given once no chunk still
        unread can hold an earlier one). Each topic's samples come in the order of their
        messages' log times, not sorted by sample time (the order a live subscriber sees;
        :meth:`read_samples` sorts each whole topic). The pages of the file read so far are
        dropped from the process's memory as it goes (:meth:`McapFile.drop_pages`).

        Raises
        ------
        BagError
            Missing topic, wrong type, malformed message, joint names changing.
        """
        chans, fields = self._sample_channels(topics, namespace, required)
        want = set(chans)
        names: dict[int, list] = {}
        held: dict[int, list] = {cid: [] for cid in chans}     # [(log times, t, values)]
        order = sorted(self.file.contents.chunks, key=lambda c: (c.start_time, c.offset))
        for k, ch in enumerate(order):
            data = self.file.chunk_records(ch)
            found = self._chunk_messages(ch, data, want)
            for cid, (lt, st, ln) in found.items():
                part = _Samples(lt.shape[0], logged=True)
                topic = self.channels[cid].topic
                for L in np.unique(ln):
                    sel = ln == L
                    self._decode_group(data, st[sel], int(L), fields[cid], topic, names, cid,
                                       part, lt[sel])
                held[cid].append(part.logged_result(len(names.get(cid, ()))))
            del data, found
            self.file.drop_pages(ch.offset, ch.offset + ch.length + ch.message_index_length)
            edge = order[k + 1].start_time if k + 1 < len(order) else None
            yield self._release(held, chans, names, edge, ch.end_time)
        loose = self.file.contents.loose_messages
        if loose:          # an unchunked file (rare): its messages in one stretch
            part = {cid: _Samples(0, logged=True) for cid in chans}
            for off in loose:
                cid, lt, _pt, _seq, d = read_loose_message(self.file.mv, off)
                if cid in want:
                    self._decode_one(d, fields[cid], self.channels[cid].topic, names, cid,
                                     part[cid], lt)
            for cid in chans:
                held[cid].append(part[cid].logged_result(len(names.get(cid, ()))))
            yield self._release(held, chans, names, None, 0)

    def _release(self, held, chans, names, edge, end_time) -> SampleChunk:
        """What of ``held`` no later chunk can precede (log time <= ``edge``; all if None)."""
        out = SampleChunk({}, end_time if edge is None else min(edge, end_time))
        for cid, parts in held.items():
            if not parts:
                continue
            lt = np.concatenate([p[0] for p in parts])
            t = np.concatenate([p[1] for p in parts])
            v = np.concatenate([p[2] for p in parts])
            msgs = np.concatenate([p[3] for p in parts])
            if lt.size > 1 and (lt[1:] < lt[:-1]).any():
                o = np.argsort(lt, kind='stable')
                lt, t, v, msgs = lt[o], t[o], v[o], msgs[o]
            n = lt.shape[0] if edge is None else int(np.searchsorted(lt, edge, side='right'))
            held[cid] = [(lt[n:], t[n:], v[n:], msgs[n:])] if n < lt.shape[0] else []
            if n:
                out.log_time_ns = max(out.log_time_ns, int(lt[n - 1]))
                # a message's samples share its log time: count the messages by their starts
                out.topics[chans[cid]] = TopicSamples(
                    self.channels[cid].topic, list(names.get(cid, ())), t[:n], v[:n],
                    int(msgs[:n].sum()))
        return out

    def _message_totals(self, channel_ids: set) -> dict:
        """Messages per channel (Statistics, else 0: then the sample buffers grow)."""
        st = self.file.contents.statistics
        if st is None or not self.file.contents.has_summary:
            return {}
        return {cid: int(st.channel_message_counts.get(cid, 0)) for cid in channel_ids}

    def _check_names(self, names, cid, got, topic):
        have = names.setdefault(cid, list(got))
        if have != list(got):
            raise BagError(f'joint_names on {topic} in {self.path} change from {have} to '
                           f'{list(got)}')

    def _decode_group(self, data, starts, L, fld, topic, names, cid, out, log_times=None):
        b = cdr.decode_joint_trajectory_batch(data, starts, L, fields=(fld,))
        bad = np.arange(starts.shape[0])
        if b is not None:
            self._check_names(names, cid, b.joint_names, topic)
            ok = b.ok
            if ok.all():
                t = (b.stamps_ns[:, None] + b.offsets_ns).reshape(-1)
                out.add(t, b.field(fld), ok.shape[0], log_times)
                return
            if ok.any():
                t = (b.stamps_ns[ok, None] + b.offsets_ns[ok]).reshape(-1)
                out.add(t, b.field(fld)[ok], int(ok.sum()),
                        None if log_times is None else log_times[ok])
            bad = bad[~ok]
        for i in bad.tolist():
            s = int(starts[i])
            self._decode_one(data[s:s + L], fld, topic, names, cid, out,
                             None if log_times is None else log_times[i])

    def _decode_one(self, buf, fld, topic, names, cid, out, log_time=None):
        try:
            blk = cdr.decode_joint_trajectory(buf)
        except cdr.CdrError as e:
            raise BagError(f'a message on {topic} in {self.path} is malformed: {e}') from None
        self._check_names(names, cid, blk.joint_names, topic)
        out.add(blk.stamp_ns + blk.offsets_ns, blk.field(fld), 1,
                None if log_time is None else np.array([log_time], np.int64))

    # ------------------------------------------------------------------ truth
    def read_truth(self, name: str = 'truth', namespace: str | None = None) -> dict | None:
        """The simulator's ``~/truth`` (last message) as ``{parameter: value}``, or None."""
        ch = self.find_channel(name, JOINT_STATE_TYPE, namespace, required=False)
        if ch is None:
            return None
        last = None
        for _topic, _type, _lt, d in self.iter_messages([ch.topic]):
            last = d
        if last is None:
            return None
        try:
            return cdr.decode_joint_state(last).as_dict()
        except cdr.CdrError as e:
            raise BagError(f'the message on {ch.topic} in {self.path} is malformed: {e}') from None


class _Samples:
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


_SPLIT_RE = re.compile(r'_(\d+)\.mcap$')


def bag_files(path) -> list[str]:
    """The MCAP files of a bag, in recording order.

    ``path`` is an ``.mcap`` file (itself), or a rosbag2 directory: the files its
    ``metadata.yaml`` lists (``relative_file_paths``), then any other ``*.mcap`` file in it (an
    unfinished recording's newest files, which its ``metadata.yaml`` may not list yet), ordered
    by the split index rosbag2 appends (``name_0.mcap``, ``name_1.mcap``, ...).

    Raises
    ------
    BagError
        No such path, an unreadable ``metadata.yaml``, a listed file missing, no MCAP file.
    """
    path = os.fspath(path)
    if not os.path.isdir(path):
        return [path]
    meta = os.path.join(path, 'metadata.yaml')
    if os.path.exists(meta):
        import yaml
        try:
            with open(meta, encoding='utf-8') as f:     # libyaml's loader when present
                info = yaml.load(f, Loader=getattr(yaml, 'CSafeLoader', yaml.SafeLoader))[
                    'rosbag2_bagfile_information']
            rel = [str(r) for r in info['relative_file_paths']]
            storage = str(info.get('storage_identifier', 'mcap'))
        except (OSError, yaml.YAMLError, TypeError, KeyError) as e:
            raise BagError(f'{meta} is not a rosbag2 metadata file ({e.__class__.__name__}: '
                           f'{e})') from None
        if storage != 'mcap':
            raise BagError(f"{path} is a rosbag2 bag with storage '{storage}'; only mcap is "
                           'read here (convert it with `ros2 bag convert`)')
        files = []
        for r in rel:
            f = r if os.path.isabs(r) else os.path.join(path, r)
            if not os.path.exists(f) and os.path.exists(os.path.join(path, os.path.basename(r))):
                f = os.path.join(path, os.path.basename(r))    # a moved bag: paths of its day
            if not os.path.exists(f):
                raise BagError(f'{path}: file {r} listed in metadata.yaml is missing')
            files.append(f)
    else:
        files = []
    listed = {os.path.realpath(f) for f in files}
    names = [n for n in os.listdir(path) if n.endswith('.mcap')
             and os.path.realpath(os.path.join(path, n)) not in listed]

    def key(n):
        m = _SPLIT_RE.search(n)
        return (int(m.group(1)) if m else -1, n)

    files += [os.path.join(path, n) for n in sorted(names, key=key)]
    if not files:
        raise BagError(f'{path} is a directory without a rosbag2 bag (no metadata.yaml listing '
                       'files, no .mcap file)')
    return files


class BagDirectoryReader:
    """A rosbag2 directory bag (``metadata.yaml`` + ``name_0.mcap`` ...) read as one recording.

    The files are read in recording order (:func:`bag_files`); the methods are those of
    :class:`BagReader` and give what one file holding all the messages would: samples
    concatenated per topic (sorted by time), messages merged in log-time order, counts summed.
    Channel ids are this reader's own (one per topic), ``parts`` the per-file readers.
    """

    def __init__(self, path, *, allow_truncated: bool = False):
        self.path = os.fspath(path)
        self.parts: list[BagReader] = []
        try:
            for f in bag_files(self.path):
                self.parts.append(BagReader(f, allow_truncated=allow_truncated))
        except BagError:
            self.close()
            raise
        self.channels: dict[int, Channel] = {}
        self._types: dict[int, str] = {}
        seen: dict[str, int] = {}
        for part in self.parts:
            for cid, ch in sorted(part.channels.items()):
                t = part.type_of(cid)
                if ch.topic in seen:
                    if self._types[seen[ch.topic]] != t:
                        raise BagError(f'{self.path}: topic {ch.topic} changes type between '
                                       f'files ({self._types[seen[ch.topic]]}, {t})')
                    continue
                new = len(seen) + 1
                seen[ch.topic] = new
                self.channels[new] = replace(ch, id=new)
                self._types[new] = t

    def close(self):
        for part in self.parts:
            part.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def type_of(self, channel_id: int) -> str:
        return self._types.get(channel_id, '')

    def topics(self) -> dict[str, str]:
        """``{topic: type_name}``."""
        return {ch.topic: self._types[cid] for cid, ch in self.channels.items()}

    def qos(self, topic: str):
        """The offered QoS profiles recorded for ``topic`` (first file that has it)."""
        for part in self.parts:
            if topic in part.topics():
                return part.qos(topic)
        raise BagError(f"{self.path} has no topic '{topic}'")

    def message_counts(self) -> dict[str, int]:
        """``{topic: count}`` over all files."""
        out = {t: 0 for t in self.topics()}
        for part in self.parts:
            for t, n in part.message_counts().items():
                out[t] += n
        return out

    def iter_messages(self, topics: Iterable[str] | None = None
                      ) -> Iterator[tuple[str, str, int, bytes]]:
        """``(topic, type_name, log_time_ns, data)`` in log-time order over all files."""
        its = [p.iter_messages(None if topics is None else list(topics)) for p in self.parts]
        yield from heapq.merge(*its, key=lambda r: r[2])

    def read_samples(self, topics: Sequence[str] = SAMPLE_TOPICS, *,
                     namespace: str | None = None, required: Sequence[str] | None = None,
                     truth: bool = True, allow_empty: bool = False) -> BagSamples:
        """The samples of the sample topics as arrays (see :func:`read_samples`)."""
        t0 = time.perf_counter()
        required = list(topics) if required is None else list(required)
        got = [p.read_samples(topics, namespace=namespace, required=[], truth=False,
                              allow_empty=True) for p in self.parts]
        out = BagSamples(self.path)
        for name in topics:
            have = [g[name] for g in got if name in g]
            if not have:
                if name in required:        # the one-file error, naming the directory
                    raise BagError(f"{self.path} has no '{name}' topic (topics in the bag: "
                                   f"{', '.join(sorted(self.topics())) or 'none'})")
                continue
            if len({h.topic for h in have}) > 1:
                raise BagError(f"{self.path} has several '{name}' topics "
                               f"({', '.join(sorted({h.topic for h in have}))}): choose a "
                               'namespace')
            full = [h for h in have if h.message_count]
            if not full and not allow_empty:
                raise BagError(f'topic {have[0].topic} in {self.path} has no messages')
            names = full[0].names if full else []
            for h in full[1:]:
                if h.names != names:
                    raise BagError(f'joint_names on {h.topic} in {self.path} change from '
                                   f'{names} to {h.names}')
            if full:
                times = np.concatenate([h.times_ns for h in full])
                values = np.concatenate([h.values for h in full])
            else:
                times, values = np.empty(0, np.int64), np.empty((0, 0))
            if times.size > 1 and (times[1:] < times[:-1]).any():
                order = np.argsort(times, kind='stable')
                times, values = times[order], values[order]
            out.topics[name] = TopicSamples(have[0].topic, list(names), times, values,
                                            sum(h.message_count for h in have))
        if truth:
            out.truth = self.read_truth(namespace=namespace)
        out.timing = {k: sum(g.timing.get(k, 0.0) for g in got)
                      for k in ('read_decompress_s', 'decode_s', 'concat_sort_s')}
        out.timing['total_s'] = time.perf_counter() - t0
        return out

    def iter_samples(self, topics: Sequence[str] = SAMPLE_TOPICS, *,
                     namespace: str | None = None, required: Sequence[str] | None = None,
                     ) -> Iterator[SampleChunk]:
        """The samples of the sample topics chunk by chunk, file after file (see
        :meth:`BagReader.iter_samples`)."""
        required = list(topics) if required is None else list(required)
        for name in topics:           # the errors of read_samples, before any sample
            have = {ch.topic for p in self.parts
                    if (ch := p.find_channel(name, TRAJECTORY_TYPE, namespace,
                                             required=False)) is not None}
            if not have and name in required:
                raise BagError(f"{self.path} has no '{name}' topic (topics in the bag: "
                               f"{', '.join(sorted(self.topics())) or 'none'})")
            if len(have) > 1:
                raise BagError(f"{self.path} has several '{name}' topics "
                               f"({', '.join(sorted(have))}): choose a namespace")
        names: dict = {}
        for part in self.parts:
            for chunk in part.iter_samples(topics, namespace=namespace, required=[]):
                for name, ts in chunk.topics.items():
                    have = names.setdefault(name, ts.names)
                    if ts.names != have:
                        raise BagError(f'joint_names on {ts.topic} in {self.path} change from '
                                       f'{have} to {ts.names}')
                yield chunk

    def read_truth(self, name: str = 'truth', namespace: str | None = None) -> dict | None:
        """The simulator's ``~/truth`` (the last message over all files), or None."""
        for part in reversed(self.parts):
            t = part.read_truth(name, namespace)
            if t is not None:
                return t
        return None


def open_bag(path, *, allow_truncated: bool = False):
    """Open a bag: a :class:`BagReader` for an ``.mcap`` file, a :class:`BagDirectoryReader`
    for a rosbag2 directory (``metadata.yaml`` + ``*.mcap``, split files read in order)."""
    if os.path.isdir(os.fspath(path)):
        return BagDirectoryReader(path, allow_truncated=allow_truncated)
    return BagReader(path, allow_truncated=allow_truncated)


def iter_messages(path, topics: Iterable[str] | None = None
                  ) -> Iterator[tuple[str, str, int, bytes]]:
    """``(topic, type_name, log_time_ns, data)`` of every message of ``path`` (an ``.mcap`` file
    or a rosbag2 directory), log-time order.

    Raises
    ------
    BagError
        Missing, truncated or non-MCAP file.
    """
    with open_bag(path) as r:
        yield from r.iter_messages(topics)


def read_samples(path, topics: Sequence[str] = SAMPLE_TOPICS, *, namespace: str | None = None,
                 required: Sequence[str] | None = None, truth: bool = True) -> BagSamples:
    """Read the sample topics of a bag into numpy arrays, fast.

    Parameters
    ----------
    path : str or os.PathLike
        An ``.mcap`` file or a rosbag2 directory (its files read in order, as one recording).
    topics : sequence of str, optional
        Relative topic names (default the four sample topics); each must be a
        ``trajectory_msgs/msg/JointTrajectory`` topic.
    namespace : str, optional
        Only topics in this namespace (when a bag holds several rigs).
    required : sequence of str, optional
        Topics that must be present (default: all of ``topics``).
    truth : bool, optional
        Also read ``~/truth`` (``sensor_msgs/msg/JointState``) into ``BagSamples.truth``.

    Returns
    -------
    BagSamples
        ``samples['velocity'].times_ns`` (int64 ns), ``.values`` (N, n) and ``.names``.

    Raises
    ------
    BagError
        Missing/truncated/non-MCAP file, missing topic, wrong type, malformed message.
    """
    with open_bag(path) as r:
        return r.read_samples(topics, namespace=namespace, required=required, truth=truth)


def read_truth(path, namespace: str | None = None) -> dict | None:
    """``{parameter: true value}`` from the bag's ``~/truth`` topic, or None without one."""
    with open_bag(path) as r:
        return r.read_truth(namespace=namespace)
