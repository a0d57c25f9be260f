"""A rosbag2 directory bag (``metadata.yaml`` + ``name_0.mcap`` ...) read as one recording:
its files in recording order (:func:`bag_files`), each read by a
:class:`~pwl_identifier.io.bag.file_reader.BagReader`."""
from __future__ import annotations

import heapq
import os
import re
import time
from dataclasses import replace
from typing import Iterable, Iterator, Sequence

import numpy as np

from pwl_identifier.io.bag.file_reader import BagReader
from pwl_identifier.io.bag.format import SAMPLE_TOPICS, TRAJECTORY_TYPE, BagError
from pwl_identifier.io.bag.mcap_records import Channel
from pwl_identifier.io.bag.samples import BagSamples, SampleChunk, TopicSamples

__all__ = ['BagDirectoryReader', 'bag_files']

_SPLIT_RE = re.compile(r'_(\d+)\.mcap$')


def _listed_files(path: str) -> list[str]:
    """The files ``path/metadata.yaml`` lists (``relative_file_paths``), none without one.

    Raises
    ------
    BagError
        An unreadable ``metadata.yaml``, a storage other than mcap, a listed file missing.
    """
    meta = os.path.join(path, 'metadata.yaml')
    if not os.path.exists(meta):
        return []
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
    return files


def _split_key(name: str) -> tuple:
    """Sort key of a file name by the split index rosbag2 appends (``name_1.mcap``)."""
    m = _SPLIT_RE.search(name)
    return (int(m.group(1)) if m else -1, name)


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
    files = _listed_files(path)
    listed = {os.path.realpath(f) for f in files}
    names = [n for n in os.listdir(path) if n.endswith('.mcap')
             and os.path.realpath(os.path.join(path, n)) not in listed]
    files += [os.path.join(path, n) for n in sorted(names, key=_split_key)]
    if not files:
        raise BagError(f'{path} is a directory without a rosbag2 bag (no metadata.yaml listing '
                       'files, no .mcap file)')
    return files


def _concatenate_by_time(parts: list) -> tuple:
    """``(times, values)`` of the :class:`TopicSamples` ``parts`` concatenated, sorted by time
    (stable) when they are not already."""
    if parts:
        times = np.concatenate([h.times_ns for h in parts])
        values = np.concatenate([h.values for h in parts])
    else:
        times, values = np.empty(0, np.int64), np.empty((0, 0))
    if times.size > 1 and (times[1:] < times[:-1]).any():
        order = np.argsort(times, kind='stable')
        times, values = times[order], values[order]
    return times, values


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
        """The samples of the sample topics as arrays (see
        :func:`pwl_identifier.io.bag.reader.read_samples`)."""
        t0 = time.perf_counter()
        required = list(topics) if required is None else list(required)
        got = [p.read_samples(topics, namespace=namespace, required=[], truth=False,
                              allow_empty=True) for p in self.parts]
        out = BagSamples(self.path)
        for name in topics:
            merged = self._merge_topic(name, [g[name] for g in got if name in g],
                                       name in required, allow_empty)
            if merged is not None:
                out.topics[name] = merged
        if truth:
            out.truth = self.read_truth(namespace=namespace)
        out.timing = {k: sum(g.timing.get(k, 0.0) for g in got)
                      for k in ('read_decompress_s', 'decode_s', 'concat_sort_s')}
        out.timing['total_s'] = time.perf_counter() - t0
        return out

    def _merge_topic(self, name: str, have: list, required: bool,
                     allow_empty: bool) -> TopicSamples | None:
        """One topic's :class:`TopicSamples` from those of the files that have it (``have``),
        concatenated and sorted by time; None when no file has it and it is not required."""
        if not self._one_topic(name, {h.topic for h in have}, required):
            return None
        full = [h for h in have if h.message_count]
        if not full and not allow_empty:
            raise BagError(f'topic {have[0].topic} in {self.path} has no messages')
        names = full[0].names if full else []
        for h in full[1:]:
            if h.names != names:
                raise BagError(f'joint_names on {h.topic} in {self.path} change from '
                               f'{names} to {h.names}')
        times, values = _concatenate_by_time(full)
        return TopicSamples(have[0].topic, list(names), times, values,
                            sum(h.message_count for h in have))

    def _one_topic(self, name: str, recorded: set, required: bool) -> bool:
        """Whether relative topic ``name`` is in the bag, as the ``recorded`` topic names of
        the files that have it; raise the one-file errors (naming the directory) when it is
        required and missing, or when the files name several topics."""
        if not recorded:
            if required:
                raise BagError(f"{self.path} has no '{name}' topic (topics in the bag: "
                               f"{', '.join(sorted(self.topics())) or 'none'})")
            return False
        if len(recorded) > 1:
            raise BagError(f"{self.path} has several '{name}' topics "
                           f"({', '.join(sorted(recorded))}): choose a namespace")
        return True

    def iter_samples(self, topics: Sequence[str] = SAMPLE_TOPICS, *,
                     namespace: str | None = None, required: Sequence[str] | None = None,
                     ) -> Iterator[SampleChunk]:
        """The samples of the sample topics chunk by chunk, file after file (see
        :meth:`BagReader.iter_samples`)."""
        required = list(topics) if required is None else list(required)
        for name in topics:           # the errors of read_samples, before any sample
            self._one_topic(name, {ch.topic for p in self.parts
                                   if (ch := p.find_channel(name, TRAJECTORY_TYPE, namespace,
                                                            required=False)) is not None},
                            name in required)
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
