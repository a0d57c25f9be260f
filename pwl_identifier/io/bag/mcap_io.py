"""Low-level MCAP reading: records, summary, chunks; vectorised where the volume is.

The reader maps the file and parses the summary section itself; each chunk is decompressed once
and its messages are located through the chunk's MessageIndex records (numpy arrays of
``(log_time, offset)``), so that no Python loop runs per message on the hot path. Files without a
summary (an unfinished recording) are read by a linear scan of the top-level records, which stops
at the first incomplete record: that is also how :mod:`.recover` salvages files.

Format reference: the MCAP specification (https://mcap.dev/spec).
"""
from __future__ import annotations

import mmap
import os
import stat
import struct
import zlib
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from pwl_identifier.io.bag.format import BagError

MAGIC = b'\x89MCAP0\r\n'

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = \
    0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 0x07, 0x08, 0x09, 0x0A
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = \
    0x0B, 0x0C, 0x0D, 0x0E, 0x0F

_REC = struct.Struct('<BQ')            # opcode, content length
_U16, _U32, _U64 = struct.Struct('<H'), struct.Struct('<I'), struct.Struct('<Q')
_MSG_HEAD = struct.Struct('<HIQQ')    # channel id, sequence, log time, publish time
_MSG_HEAD_SIZE = 22
_CHUNK_HEAD = struct.Struct('<QQQI')  # start, end, uncompressed size, uncompressed crc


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


class _Buf:
    """Bounds-checked little-endian field reader over a memoryview."""

    __slots__ = ('mv', 'pos', 'end', 'what')

    def __init__(self, mv, pos: int, end: int, what: str):
        self.mv, self.pos, self.end, self.what = mv, pos, end, what

    def _need(self, n):
        if self.pos + n > self.end:
            raise BagError(f'malformed {self.what} record at offset {self.pos}')

    def u16(self):
        self._need(2)
        v = _U16.unpack_from(self.mv, self.pos)[0]
        self.pos += 2
        return v

    def u32(self):
        self._need(4)
        v = _U32.unpack_from(self.mv, self.pos)[0]
        self.pos += 4
        return v

    def u64(self):
        self._need(8)
        v = _U64.unpack_from(self.mv, self.pos)[0]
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


def _parse_schema(mv, pos, end) -> Schema:
    b = _Buf(mv, pos, end, 'Schema')
    sid = b.u16()
    name, enc = b.string(), b.string()
    return Schema(sid, name, enc, b.bytes_(b.u32()))


def _parse_channel(mv, pos, end) -> Channel:
    b = _Buf(mv, pos, end, 'Channel')
    cid, sid = b.u16(), b.u16()
    topic, enc = b.string(), b.string()
    return Channel(cid, sid, topic, enc, b.str_map())


def _parse_chunk_index(mv, pos, end) -> ChunkInfo:
    b = _Buf(mv, pos, end, 'ChunkIndex')
    start, stop, off, length = b.u64(), b.u64(), b.u64(), b.u64()
    n = b.u32()
    offs = {}
    for _ in range(n // 10):
        cid = b.u16()
        offs[cid] = b.u64()
    return ChunkInfo(off, length, start, stop, offs, b.u64())


def _parse_statistics(mv, pos, end) -> Statistics:
    b = _Buf(mv, pos, end, 'Statistics')
    mc, sc, cc, ac, mdc, chc = b.u64(), b.u16(), b.u32(), b.u32(), b.u32(), b.u32()
    st, et = b.u64(), b.u64()
    n = b.u32()
    counts = {}
    for _ in range(n // 10):
        cid = b.u16()
        counts[cid] = b.u64()
    return Statistics(mc, sc, cc, ac, mdc, chc, st, et, counts)


def _parse_metadata(mv, pos, end):
    b = _Buf(mv, pos, end, 'Metadata')
    return b.string(), b.str_map()


def _parse_header(mv, pos, end):
    b = _Buf(mv, pos, end, 'Header')
    return b.string(), b.string()


def iter_records(mv, pos: int, end: int) -> Iterator[tuple[int, int, int]]:
    """Top-level records from ``pos``: ``(opcode, content_start, content_end)``.

    Stops before a record that does not fit in ``end`` (a truncated file) and after a Footer.
    """
    while pos + 9 <= end:
        op, n = _REC.unpack_from(mv, pos)
        start = pos + 9
        if n > end - start:
            return
        yield op, start, start + n
        pos = start + n
        if op == OP_FOOTER:
            return


def _require_regular_file(path: str) -> None:
    """Refuse a FIFO, a device or a socket before opening it (opening a FIFO blocks)."""
    try:
        st = os.stat(path)
    except OSError:
        return      # open() names the problem
    if stat.S_ISDIR(st.st_mode):
        raise BagError(f'{path} is a directory, not an MCAP file')
    if not stat.S_ISREG(st.st_mode):
        kind = 'a FIFO (named pipe)' if stat.S_ISFIFO(st.st_mode) else 'not a regular file'
        raise BagError(f'{path} is {kind}: a bag must be a regular file')


class McapFile:
    """A memory-mapped MCAP file with its summary (or what a scan found).

    Raises
    ------
    BagError
        Missing file, not an MCAP file; with ``allow_truncated=False`` also a truncated file.
    """

    def __init__(self, path, *, allow_truncated: bool = False):
        self.path = os.fspath(path)
        _require_regular_file(self.path)
        try:
            f = open(self.path, 'rb')
        except FileNotFoundError:
            raise BagError(f'{self.path}: no such file') from None
        except IsADirectoryError:
            raise BagError(f'{self.path} is a directory, not an MCAP file') from None
        except OSError as e:
            raise BagError(f'cannot open {self.path}: {e.strerror}') from None
        with f:
            size = os.fstat(f.fileno()).st_size
            if size < len(MAGIC) or f.read(len(MAGIC)) != MAGIC:
                raise BagError(f'{self.path} is not an MCAP file (no MCAP magic at its start)')
            self._mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        self.size = size
        self.mv = memoryview(self._mm)
        self.arr = np.frombuffer(self._mm, np.uint8)
        self.contents = self._read_summary()
        if self.contents is None:
            self.contents = self._scan()
            if not self.contents.complete and not allow_truncated:
                raise BagError(
                    f'{self.path} is truncated (the recording was not finished; '
                    f'`pwl_bag recover {self.path} OUT.mcap` salvages its complete chunks)')

    def drop_pages(self, start: int, end: int) -> None:
        """Let the kernel drop the mapped pages of bytes ``start .. end`` from this process's
        resident memory (they stay in the page cache; a later read maps them again). A reader
        streaming a large file calls this on what it has read, so its RSS does not grow with
        the file."""
        page = mmap.PAGESIZE
        lo = max(0, start) // page * page
        hi = min(self.size, end) // page * page
        if hi > lo and hasattr(self._mm, 'madvise') and hasattr(mmap, 'MADV_DONTNEED'):
            self._mm.madvise(mmap.MADV_DONTNEED, lo, hi - lo)

    def close(self):
        self.arr = None
        try:
            self.mv.release()
            self._mm.close()
        except BufferError:   # numpy views still alive: the map goes with the last of them
            pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------------ summary
    def _read_summary(self) -> McapContents | None:
        mv, size = self.mv, self.size
        foot = size - len(MAGIC) - 29
        if foot < len(MAGIC) or bytes(mv[size - len(MAGIC):]) != MAGIC:
            return None
        op, n = _REC.unpack_from(mv, foot)
        if op != OP_FOOTER or n != 20:
            return None
        summary_start = _U64.unpack_from(mv, foot + 9)[0]
        if summary_start == 0:
            return None   # valid, but no summary: scan
        if not len(MAGIC) <= summary_start <= foot:
            raise BagError(f'{self.path}: corrupt footer (summary offset {summary_start})')
        c = McapContents(has_summary=True)
        hdr = self._header()
        c.profile, c.library = hdr
        meta_offsets = []
        for op, s, e in iter_records(mv, summary_start, foot):
            if op == OP_SCHEMA:
                sc = _parse_schema(mv, s, e)
                c.schemas[sc.id] = sc
            elif op == OP_CHANNEL:
                ch = _parse_channel(mv, s, e)
                c.channels[ch.id] = ch
            elif op == OP_CHUNK_INDEX:
                c.chunks.append(_parse_chunk_index(mv, s, e))
            elif op == OP_STATISTICS:
                c.statistics = _parse_statistics(mv, s, e)
            elif op == OP_METADATA_INDEX:
                meta_offsets.append(_U64.unpack_from(mv, s)[0])
        for off in meta_offsets:
            for op, s, e in iter_records(mv, off, summary_start):
                if op == OP_METADATA:
                    c.metadata.append(_parse_metadata(mv, s, e))
                break
        c.chunks.sort(key=lambda ch: ch.offset)
        c.data_end = summary_start
        if not c.chunks and c.statistics and c.statistics.message_count:
            return None   # an unchunked file: find its messages by a scan
        return c

    def _header(self):
        for op, s, e in iter_records(self.mv, len(MAGIC), self.size):
            if op != OP_HEADER:
                raise BagError(f'{self.path}: the first record is not an MCAP Header')
            return _parse_header(self.mv, s, e)
        raise BagError(f'{self.path} is truncated (no MCAP Header)')

    def _scan(self) -> McapContents:
        """Walk the data section; keep every complete record (chunks are checked later)."""
        mv = self.mv
        c = McapContents(has_summary=False, complete=False)
        pos = len(MAGIC)
        first = True
        for op, s, e in iter_records(mv, pos, self.size):
            if first:
                if op != OP_HEADER:
                    raise BagError(f'{self.path}: the first record is not an MCAP Header')
                c.profile, c.library = _parse_header(mv, s, e)
                first = False
            elif op == OP_SCHEMA:
                sc = _parse_schema(mv, s, e)
                c.schemas[sc.id] = sc
            elif op == OP_CHANNEL:
                ch = _parse_channel(mv, s, e)
                c.channels[ch.id] = ch
            elif op == OP_CHUNK:
                st, et = _U64.unpack_from(mv, s)[0], _U64.unpack_from(mv, s + 8)[0]
                c.chunks.append(ChunkInfo(s - 9, e - s + 9, st, et))
            elif op == OP_MESSAGE:
                c.loose_messages.append(s - 9)
            elif op == OP_METADATA:
                c.metadata.append(_parse_metadata(mv, s, e))
            elif op in (OP_DATA_END, OP_FOOTER):
                c.complete = True
                # a file cut inside its summary has its whole data section but no end
                c.finished = op == OP_FOOTER or bytes(mv[self.size - len(MAGIC):]) == MAGIC
                pos = e
                break
            pos = e
        if first:
            raise BagError(f'{self.path} is truncated (no MCAP Header)')
        c.data_end = pos
        # schemas/channels inside chunks are found when the chunks are opened
        return c

    # ------------------------------------------------------------------ chunks
    def chunk_records(self, ch: ChunkInfo) -> np.ndarray:
        """The decompressed records of a chunk, a uint8 array (CRC checked when present)."""
        mv = self.mv
        s = ch.offset + 9
        e = ch.offset + ch.length
        if e > self.size:
            raise BagError(f'{self.path}: chunk at offset {ch.offset} runs past the end of file')
        b = _Buf(mv, s, e, 'Chunk')
        b.u64(), b.u64()                      # message start / end times
        usize, crc = b.u64(), b.u32()
        comp = b.string()
        n = b.u64()
        if b.pos + n > e:
            raise BagError(f'{self.path}: malformed chunk at offset {ch.offset}')
        raw = mv[b.pos:b.pos + n]
        try:
            if comp == '':
                data = raw
            elif comp == 'zstd':
                import zstandard
                data = zstandard.ZstdDecompressor().decompress(raw, max_output_size=usize)
            elif comp == 'lz4':
                import lz4.frame
                data = lz4.frame.decompress(raw)
            else:
                raise BagError(f"{self.path}: chunk compression '{comp}' is not supported")
        except BagError:
            raise
        except Exception as e:  # noqa: BLE001 - zstd/lz4 errors have no common base
            raise BagError(f'{self.path}: chunk at offset {ch.offset} does not decompress '
                           f'({e.__class__.__name__})') from None
        if len(data) != usize:
            raise BagError(f'{self.path}: chunk at offset {ch.offset} holds {len(data)} bytes, '
                           f'its header says {usize}')
        if crc and zlib.crc32(data) != crc:
            raise BagError(f'{self.path}: chunk at offset {ch.offset} fails its CRC check')
        return np.frombuffer(data, np.uint8)

    def message_index(self, ch: ChunkInfo, channel_id: int) -> np.ndarray | None:
        """``(m, 2)`` uint64 ``(log_time, offset in the decompressed chunk)`` of a channel."""
        off = ch.message_index_offsets.get(channel_id)
        if off is None:
            return None
        mv = self.mv
        if off + 9 + 6 > self.size:
            raise BagError(f'{self.path}: message index at offset {off} is past the end of file')
        op, n = _REC.unpack_from(mv, off)
        if op != OP_MESSAGE_INDEX or off + 9 + n > self.size:
            raise BagError(f'{self.path}: no message index at offset {off}')
        cid = _U16.unpack_from(mv, off + 9)[0]
        nbytes = _U32.unpack_from(mv, off + 11)[0]
        if cid != channel_id or nbytes > n - 6 or nbytes % 16:
            raise BagError(f'{self.path}: malformed message index at offset {off}')
        return np.frombuffer(self._mm, '<u8', count=nbytes // 8, offset=off + 15).reshape(-1, 2)


def chunk_inner_records(data: np.ndarray):
    """Records inside a decompressed chunk: ``(opcode, start, end)``; stops at a short record."""
    mv = memoryview(data)
    return iter_records(mv, 0, len(data))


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
    if offsets.min() < 0 or offsets.max() + 9 + _MSG_HEAD_SIZE > n:
        raise BagError(f'{what}: message index points outside its chunk')
    if not (data[offsets] == OP_MESSAGE).all():
        raise BagError(f'{what}: message index does not point at messages')
    lens = _gather_u64(data, offsets + 1)
    cids = _gather(data, offsets + 9, 2).view('<u2')[:, 0]
    if not (cids == channel_id).all():
        raise BagError(f'{what}: message index lists messages of another channel')
    log_times = _gather_u64(data, offsets + 9 + 6)
    starts = offsets + 9 + _MSG_HEAD_SIZE
    dlen = lens.astype(np.int64) - _MSG_HEAD_SIZE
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
            if e - s < _MSG_HEAD_SIZE:
                raise BagError(f'malformed Message record at chunk offset {s - 9}')
            cid, seq, lt, pt = _MSG_HEAD.unpack_from(mv, s)
            msgs.append((cid, lt, pt, seq, s + _MSG_HEAD_SIZE, e))
        elif op == OP_SCHEMA:
            schemas.append(_parse_schema(mv, s, e))
        elif op == OP_CHANNEL:
            channels.append(_parse_channel(mv, s, e))
    return schemas, channels, msgs


def read_loose_message(mv, off: int):
    """A Message record outside chunks: ``(channel_id, log_time, publish_time, seq, data)``."""
    op, n = _REC.unpack_from(mv, off)
    cid, seq, lt, pt = _MSG_HEAD.unpack_from(mv, off + 9)
    return cid, lt, pt, seq, bytes(mv[off + 9 + _MSG_HEAD_SIZE:off + 9 + n])
