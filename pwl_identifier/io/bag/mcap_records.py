"""MCAP records: opcodes, the record structures and their parsers, the walk over top-level
records, and the Message records inside a decompressed chunk (located vectorised through a
MessageIndex, or by a walk when there is none).

Format reference: the MCAP specification (https://mcap.dev/spec).
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from pwl_identifier.io.bag.format import BagError

__all__ = ['MAGIC', 'REC', 'U16', 'U32', 'U64', 'MSG_HEAD', 'MSG_HEAD_SIZE', 'Schema', 'Channel',
           'ChunkInfo', 'Statistics', 'McapContents', 'RecordReader', 'parse_schema',
           'parse_channel', 'parse_chunk_index', 'parse_statistics', 'parse_metadata',
           'parse_header', 'iter_records', 'locate_messages', 'scan_chunk_messages',
           'read_loose_message']

MAGIC = b'\x89MCAP0\r\n'

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = \
    0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 0x07, 0x08, 0x09, 0x0A
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = \
    0x0B, 0x0C, 0x0D, 0x0E, 0x0F

REC = struct.Struct('<BQ')            # opcode, content length
U16, U32, U64 = struct.Struct('<H'), struct.Struct('<I'), struct.Struct('<Q')
MSG_HEAD = struct.Struct('<HIQQ')    # channel id, sequence, log time, publish time
MSG_HEAD_SIZE = 22


@dataclass
class Schema:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass
class Channel:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict


@dataclass
class ChunkInfo:
    """Where a chunk is and what its message indexes say (from a ChunkIndex or a scan)."""

    offset: int                       # of the Chunk record
    length: int                       # of the Chunk record (opcode and length included)
    start_time: int
    end_time: int
    message_index_offsets: dict = field(default_factory=dict)   # channel id -> file offset
    message_index_length: int = 0


@dataclass
class Statistics:
    message_count: int
    schema_count: int
    channel_count: int
    attachment_count: int
    metadata_count: int
    chunk_count: int
    message_start_time: int
    message_end_time: int
    channel_message_counts: dict


@dataclass
class McapContents:
    """What the summary (or a scan) tells about a file."""

    profile: str = ''
    library: str = ''
    schemas: dict = field(default_factory=dict)      # id -> Schema
    channels: dict = field(default_factory=dict)     # id -> Channel
    chunks: list = field(default_factory=list)       # ChunkInfo, file order
    statistics: Statistics | None = None
    metadata: list = field(default_factory=list)     # (name, dict)
    has_summary: bool = False
    complete: bool = True          # False: truncated (no footer / incomplete record)
    finished: bool = True          # False: no footer and magic at the end (cut in the summary)
    problems: list = field(default_factory=list)     # what a scan had to skip
    loose_messages: list = field(default_factory=list)   # file offsets of un-chunked messages
    data_end: int = 0              # end of the data section that was read


class RecordReader:
    """Bounds-checked little-endian field reader over a memoryview."""

    __slots__ = ('mv', 'pos', 'end', 'what')

    def __init__(self, mv, pos: int, end: int, what: str):
        self.mv, self.pos, self.end, self.what = mv, pos, end, what

    def _need(self, n):
        if self.pos + n > self.end:
            raise BagError(f'malformed {self.what} record at offset {self.pos}')

    def u16(self):
        self._need(2)
        v = U16.unpack_from(self.mv, self.pos)[0]
        self.pos += 2
        return v

    def u32(self):
        self._need(4)
        v = U32.unpack_from(self.mv, self.pos)[0]
        self.pos += 4
        return v

    def u64(self):
        self._need(8)
        v = U64.unpack_from(self.mv, self.pos)[0]
        self.pos += 8
        return v

    def bytes_(self, n):
        self._need(n)
        v = bytes(self.mv[self.pos:self.pos + n])
        self.pos += n
        return v

    def string(self):
        try:
            return self.bytes_(self.u32()).decode('utf-8')
        except UnicodeDecodeError:
            raise BagError(f'malformed {self.what} record: a string is not UTF-8') from None

    def str_map(self):
        n = self.u32()
        end = self.pos + n
        if end > self.end:
            raise BagError(f'malformed {self.what} record at offset {self.pos}')
        out = {}
        while self.pos < end:
            k = self.string()
            out[k] = self.string()
        return out


def parse_schema(mv, pos, end) -> Schema:
    b = RecordReader(mv, pos, end, 'Schema')
    sid = b.u16()
    name, enc = b.string(), b.string()
    return Schema(sid, name, enc, b.bytes_(b.u32()))


def parse_channel(mv, pos, end) -> Channel:
    b = RecordReader(mv, pos, end, 'Channel')
    cid, sid = b.u16(), b.u16()
    topic, enc = b.string(), b.string()
    return Channel(cid, sid, topic, enc, b.str_map())


def parse_chunk_index(mv, pos, end) -> ChunkInfo:
    b = RecordReader(mv, pos, end, 'ChunkIndex')
    start, stop, off, length = b.u64(), b.u64(), b.u64(), b.u64()
    n = b.u32()
    offs = {}
    for _ in range(n // 10):
        cid = b.u16()
        offs[cid] = b.u64()
    return ChunkInfo(off, length, start, stop, offs, b.u64())


def parse_statistics(mv, pos, end) -> Statistics:
    b = RecordReader(mv, pos, end, 'Statistics')
    mc, sc, cc, ac, mdc, chc = b.u64(), b.u16(), b.u32(), b.u32(), b.u32(), b.u32()
    st, et = b.u64(), b.u64()
    n = b.u32()
    counts = {}
    for _ in range(n // 10):
        cid = b.u16()
        counts[cid] = b.u64()
    return Statistics(mc, sc, cc, ac, mdc, chc, st, et, counts)


def parse_metadata(mv, pos, end):
    b = RecordReader(mv, pos, end, 'Metadata')
    return b.string(), b.str_map()


def parse_header(mv, pos, end):
    b = RecordReader(mv, pos, end, 'Header')
    return b.string(), b.string()


def iter_records(mv, pos: int, end: int) -> Iterator[tuple[int, int, int]]:
    """Top-level records from ``pos``: ``(opcode, content_start, content_end)``.

    Stops before a record that does not fit in ``end`` (a truncated file) and after a Footer.
    """
    while pos + 9 <= end:
        op, n = REC.unpack_from(mv, pos)
        start = pos + 9
        if n > end - start:
            return
        yield op, start, start + n
        pos = start + n
        if op == OP_FOOTER:
            return


def locate_messages(data: np.ndarray, offsets: np.ndarray, channel_id: int, what: str):
    """Vectorised: message record offsets in a chunk -> (log times, data starts, data lengths).

    Raises
    ------
    BagError
        If an offset does not point at a Message record of ``channel_id``.
    """
    offsets = offsets.astype(np.int64)
    if offsets.size == 0:
        e = np.empty(0, np.int64)
        return e, e, e
    n = data.shape[0]
    if offsets.min() < 0 or offsets.max() + 9 + MSG_HEAD_SIZE > n:
        raise BagError(f'{what}: message index points outside its chunk')
    if not (data[offsets] == OP_MESSAGE).all():
        raise BagError(f'{what}: message index does not point at messages')
    lens = _gather_u64(data, offsets + 1)
    cids = _gather(data, offsets + 9, 2).view('<u2')[:, 0]
    if not (cids == channel_id).all():
        raise BagError(f'{what}: message index lists messages of another channel')
    log_times = _gather_u64(data, offsets + 9 + 6)
    starts = offsets + 9 + MSG_HEAD_SIZE
    dlen = lens.astype(np.int64) - MSG_HEAD_SIZE
    if (dlen < 0).any() or (starts + dlen > n).any():
        raise BagError(f'{what}: a message record runs past the end of its chunk')
    return log_times.astype(np.int64), starts, dlen


def _gather(data: np.ndarray, pos: np.ndarray, width: int) -> np.ndarray:
    return data[pos[:, None] + np.arange(width)]


def _gather_u64(data: np.ndarray, pos: np.ndarray) -> np.ndarray:
    return _gather(data, pos, 8).view('<u8')[:, 0]


def scan_chunk_messages(data: np.ndarray):
    """Walk a chunk's records (no index): schemas, channels and message positions.

    Returns ``(schemas, channels, messages)`` with messages as a list of
    ``(channel_id, log_time, publish_time, sequence, data_start, data_end)``.
    """
    mv = memoryview(data)
    schemas, channels, msgs = [], [], []
    for op, s, e in iter_records(mv, 0, len(data)):
        if op == OP_MESSAGE:
            if e - s < MSG_HEAD_SIZE:
                raise BagError(f'malformed Message record at chunk offset {s - 9}')
            cid, seq, lt, pt = MSG_HEAD.unpack_from(mv, s)
            msgs.append((cid, lt, pt, seq, s + MSG_HEAD_SIZE, e))
        elif op == OP_SCHEMA:
            schemas.append(parse_schema(mv, s, e))
        elif op == OP_CHANNEL:
            channels.append(parse_channel(mv, s, e))
    return schemas, channels, msgs


def read_loose_message(mv, off: int):
    """A Message record outside chunks: ``(channel_id, log_time, publish_time, seq, data)``."""
    op, n = REC.unpack_from(mv, off)
    cid, seq, lt, pt = MSG_HEAD.unpack_from(mv, off + 9)
    return cid, lt, pt, seq, bytes(mv[off + 9 + MSG_HEAD_SIZE:off + 9 + n])
