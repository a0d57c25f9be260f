"""Salvage an unfinished (hard-killed, truncated) MCAP recording into a complete bag.

Every chunk that is complete on disk and passes its checks (decompresses to its stated size,
CRC when present) is kept with all its messages; schemas and channels are taken from wherever
they are (inside chunks or top level); a partial record at the end of the file (the chunk that
was being written) is dropped and reported. The output is written by :class:`.BagWriter`, so it
has the summary, Statistics and the ``rosbag2`` metadata record.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field

from pwl_identifier.io.bag.format import BagError, bag_metadata
from pwl_identifier.io.bag.mcap_io import McapFile
from pwl_identifier.io.bag.mcap_records import read_loose_message, scan_chunk_messages
from pwl_identifier.io.bag.directory import bag_files
from pwl_identifier.io.bag.file_reader import BagReader
from pwl_identifier.io.bag.writer import BagWriter, write_metadata_file

__all__ = ['RecoverReport', 'recover']


@dataclass
class RecoverReport:
    """What :func:`recover` kept and dropped."""

    source: str
    output: str
    was_complete: bool
    chunks_kept: int = 0
    chunks_dropped: int = 0
    messages: dict = field(default_factory=dict)      # topic -> count
    bytes_dropped: int = 0                            # unreadable tail of the source
    problems: list = field(default_factory=list)

    @property
    def message_count(self) -> int:
        return sum(self.messages.values())

    def summary(self) -> str:
        tail = (f'; dropped {self.chunks_dropped} bad chunk(s) and an incomplete tail of '
                f'{self.bytes_dropped} bytes' if (self.chunks_dropped or self.bytes_dropped)
                else '')
        state = 'complete' if self.was_complete else 'unfinished'
        return (f'recovered {self.message_count} messages on {len(self.messages)} topic(s) from '
                f'{self.chunks_kept} chunk(s) of the {state} file {self.source} into '
                f'{self.output}{tail}')


def recover(source, output, *, compression: str = 'zstd') -> RecoverReport:
    """Copy every readable message of ``source`` into a new, complete bag ``output``.

    Parameters
    ----------
    source : str or os.PathLike
        An MCAP file, possibly truncated; or a rosbag2 directory (an unfinished recording's
        newest file included): then each file is recovered into ``output``, a new directory
        (``OUTPUT_0.mcap`` ...), with a ``metadata.yaml`` of what was kept.
    output : str or os.PathLike
        The bag to write (must differ from ``source``).

    Raises
    ------
    BagError
        ``source`` is missing or not an MCAP file, or ``output`` is ``source``.
    """
    source, output = os.fspath(source), os.fspath(output)
    if os.path.exists(output) and os.path.exists(source) and os.path.samefile(source, output):
        raise BagError('recover: the output must not be the input file')
    if os.path.isdir(source):
        return _recover_directory(source, output, compression)
    f = McapFile(source, allow_truncated=True)
    c = f.contents
    rep = RecoverReport(source, output, was_complete=c.complete)
    rep.bytes_dropped = max(0, f.size - c.data_end) if not c.complete else 0
    try:
        with BagWriter(output, compression=compression) as w:
            copy = _Salvage(w, c, rep)
            for chunk in c.chunks:
                copy.chunk(f, chunk)
            for off in c.loose_messages:
                copy.loose_message(f.mv, off)
            # channels without messages are kept too (an empty topic is still a topic)
            copy.all_channels()
    finally:
        f.close()
    return rep


class _Salvage:
    """Copies the readable messages of one file into ``writer``, adding each channel to it
    the first time it is needed, and tells ``rep`` what it kept and dropped."""

    def __init__(self, writer: BagWriter, contents, rep: RecoverReport):
        self.w, self.rep = writer, rep
        self.schemas = dict(contents.schemas)
        self.channels = dict(contents.channels)
        self.added: dict[int, str | None] = {}

    def topic_of(self, cid: int) -> str | None:
        """The output topic of channel ``cid`` (added on first use), None to skip it."""
        if cid in self.added:
            return self.added[cid]
        ch = self.channels.get(cid)
        if ch is None:
            return None
        sc = self.schemas.get(ch.schema_id)
        type_name = sc.name if sc else ''
        if not type_name:
            self.rep.problems.append(f'channel {ch.topic} has no schema: skipped')
            self.added[cid] = None
            return None
        self.w.add_channel(ch.topic, type_name,
                           qos=ch.metadata.get('offered_qos_profiles', ''),
                           definition=sc.data)
        self.added[cid] = ch.topic
        return ch.topic

    def _write(self, topic: str, data: bytes, log_time: int, publish_time: int) -> None:
        self.w.write(topic, data, log_time, publish_time)
        self.rep.messages[topic] = self.rep.messages.get(topic, 0) + 1

    def chunk(self, f: McapFile, chunk) -> None:
        """Copy a chunk's messages in log-time order, or count it dropped when it does not
        decompress or check."""
        try:
            data = f.chunk_records(chunk)
            sch, chans, msgs = scan_chunk_messages(data)
        except BagError as e:
            self.rep.chunks_dropped += 1
            self.rep.problems.append(str(e))
            return
        self.rep.chunks_kept += 1
        for s in sch:
            self.schemas.setdefault(s.id, s)
        for ch in chans:
            self.channels.setdefault(ch.id, ch)
        for cid, lt, pt, _seq, s, e in sorted(msgs, key=lambda m: (m[1], m[4])):
            topic = self.topic_of(cid)
            if topic is not None:
                self._write(topic, data[s:e].tobytes(), lt, pt)

    def loose_message(self, mv, off: int) -> None:
        """Copy a Message record outside chunks."""
        cid, lt, pt, _seq, d = read_loose_message(mv, off)
        topic = self.topic_of(cid)
        if topic is not None:
            self._write(topic, d, lt, pt)

    def all_channels(self) -> None:
        """Add every channel not added yet."""
        for cid in list(self.channels):
            self.topic_of(cid)


def _recover_directory(source: str, output: str, compression: str) -> RecoverReport:
    files = bag_files(source)
    output = os.path.abspath(output).rstrip(os.sep)
    if os.path.exists(output) and (not os.path.isdir(output) or os.listdir(output)):
        raise BagError(f'recover: {output} exists and is not an empty directory')
    os.makedirs(output, exist_ok=True)
    name = os.path.basename(output)
    rep = RecoverReport(source, output, was_complete=True)
    parts, topics = [], {}
    for i, f in enumerate(files):
        out = os.path.join(output, f'{name}_{i}.mcap')
        r = recover(f, out, compression=compression)
        rep.was_complete &= r.was_complete
        rep.chunks_kept += r.chunks_kept
        rep.chunks_dropped += r.chunks_dropped
        rep.bytes_dropped += r.bytes_dropped
        rep.problems += [f'{os.path.basename(f)}: {p}' for p in r.problems]
        for t, n in r.messages.items():
            rep.messages[t] = rep.messages.get(t, 0) + n
        with BagReader(out) as b:
            st = b.contents.statistics
            counts = b.message_counts()
            for cid, ch in b.channels.items():
                t = topics.setdefault(ch.topic, {
                    'name': ch.topic, 'type': b.type_of(cid),
                    'offered_qos_profiles': ch.metadata.get('offered_qos_profiles', ''),
                    'type_description_hash': ch.metadata.get('topic_type_hash', ''),
                    'message_count': 0})
                t['message_count'] += counts.get(ch.topic, 0)
            n = int(st.message_count) if st else 0
            parts.append({'path': os.path.basename(out), 'message_count': n,
                          'start_ns': st.message_start_time if n else None,
                          'end_ns': st.message_end_time if n else None})
    write_metadata_file(output, bag_metadata(parts, list(topics.values())))
    return rep
