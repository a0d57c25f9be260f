"""One MCAP file of a bag read: raw messages, the sample topics as numpy arrays, the truth.

:meth:`BagReader.read_samples` is the fast path of offline identification: each chunk is
decompressed once, its messages are found through the MCAP message indexes and decoded in
batches of one layout (:func:`pwl_identifier.io.cdr.decode_joint_trajectory_batch`), so the time
spent per message is a few array operations, not a Python loop.
"""
from __future__ import annotations

import time
from typing import Iterable, Iterator, Sequence

import numpy as np

from pwl_identifier.io import cdr
from pwl_identifier.io.bag.format import (JOINT_STATE_TYPE, SAMPLE_TOPICS, TRAJECTORY_TYPE,
                                          BagError, parse_offered_qos)
from pwl_identifier.io.bag.mcap_io import McapFile
from pwl_identifier.io.bag.mcap_records import (Channel, Schema, locate_messages,
                                                read_loose_message, scan_chunk_messages)
from pwl_identifier.io.bag.samples import BagSamples, SampleBuffer, SampleChunk, TopicSamples

__all__ = ['BagReader', 'match_topic']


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
        """The samples of the sample topics as arrays (see
        :func:`pwl_identifier.io.bag.reader.read_samples`).

        ``allow_empty``: a topic without messages gives empty arrays instead of raising (a
        part of a split recording may hold none).
        """
        t0 = time.perf_counter()
        chans, fields = self._sample_channels(topics, namespace, required)
        totals = self._message_totals(set(chans))
        parts: dict[int, SampleBuffer] = {cid: SampleBuffer(totals.get(cid, 0)) for cid in chans}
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
                part = SampleBuffer(lt.shape[0], logged=True)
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
            part = {cid: SampleBuffer(0, logged=True) for cid in chans}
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
