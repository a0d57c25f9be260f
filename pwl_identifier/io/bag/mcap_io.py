"""Low-level MCAP reading: a file mapped, its summary, its chunks; vectorised where the volume is.

The reader maps the file and parses the summary section itself; each chunk is decompressed once
and its messages are located through the chunk's MessageIndex records (numpy arrays of
``(log_time, offset)``), so that no Python loop runs per message on the hot path. Files without a
summary (an unfinished recording) are read by a linear scan of the top-level records, which stops
at the first incomplete record: that is also how :mod:`.recover` salvages files. The records
themselves are :mod:`.mcap_records`'.

Format reference: the MCAP specification (https://mcap.dev/spec).
"""
from __future__ import annotations

import mmap
import os
import stat
import zlib

import numpy as np

from pwl_identifier.io.bag.format import BagError
from pwl_identifier.io.bag.mcap_records import (
    MAGIC, OP_CHANNEL, OP_CHUNK, OP_CHUNK_INDEX, OP_DATA_END, OP_FOOTER, OP_HEADER, OP_MESSAGE,
    OP_MESSAGE_INDEX, OP_METADATA, OP_METADATA_INDEX, OP_SCHEMA, OP_STATISTICS, REC, U16, U32,
    U64, ChunkInfo, McapContents, RecordReader, iter_records, parse_channel, parse_chunk_index,
    parse_header, parse_metadata, parse_schema, parse_statistics)

__all__ = ['McapFile']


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


def _summary_records(mv, start: int, end: int, c: McapContents) -> list:
    """Fill ``c`` from the summary records in ``start .. end``; the offsets the
    MetadataIndex records point at."""
    meta_offsets = []
    for op, s, e in iter_records(mv, start, end):
        if op == OP_SCHEMA:
            sc = parse_schema(mv, s, e)
            c.schemas[sc.id] = sc
        elif op == OP_CHANNEL:
            ch = parse_channel(mv, s, e)
            c.channels[ch.id] = ch
        elif op == OP_CHUNK_INDEX:
            c.chunks.append(parse_chunk_index(mv, s, e))
        elif op == OP_STATISTICS:
            c.statistics = parse_statistics(mv, s, e)
        elif op == OP_METADATA_INDEX:
            meta_offsets.append(U64.unpack_from(mv, s)[0])
    return meta_offsets


def _metadata_records(mv, offsets: list, end: int) -> list:
    """The ``(name, dict)`` of the Metadata records at ``offsets`` (before ``end``)."""
    out = []
    for off in offsets:
        for op, s, e in iter_records(mv, off, end):
            if op == OP_METADATA:
                out.append(parse_metadata(mv, s, e))
            break
    return out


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
        """What the summary section says, or None when the file has none to read (then
        :meth:`_scan` finds what it holds)."""
        summary_start = self._summary_start()
        if summary_start is None:
            return None
        c = McapContents(has_summary=True)
        c.profile, c.library = self._header()
        foot = self.size - len(MAGIC) - 29
        meta_offsets = _summary_records(self.mv, summary_start, foot, c)
        c.metadata += _metadata_records(self.mv, meta_offsets, summary_start)
        c.chunks.sort(key=lambda ch: ch.offset)
        c.data_end = summary_start
        if not c.chunks and c.statistics and c.statistics.message_count:
            return None   # an unchunked file: find its messages by a scan
        return c

    def _summary_start(self) -> int | None:
        """The summary's offset from the Footer; None without a Footer (truncated) or with no
        summary (valid: scan)."""
        mv, size = self.mv, self.size
        foot = size - len(MAGIC) - 29
        if foot < len(MAGIC) or bytes(mv[size - len(MAGIC):]) != MAGIC:
            return None
        op, n = REC.unpack_from(mv, foot)
        if op != OP_FOOTER or n != 20:
            return None
        summary_start = U64.unpack_from(mv, foot + 9)[0]
        if summary_start == 0:
            return None   # valid, but no summary: scan
        if not len(MAGIC) <= summary_start <= foot:
            raise BagError(f'{self.path}: corrupt footer (summary offset {summary_start})')
        return summary_start

    def _header(self):
        for op, s, e in iter_records(self.mv, len(MAGIC), self.size):
            if op != OP_HEADER:
                raise BagError(f'{self.path}: the first record is not an MCAP Header')
            return parse_header(self.mv, s, e)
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
                c.profile, c.library = parse_header(mv, s, e)
                first = False
            elif op == OP_SCHEMA:
                sc = parse_schema(mv, s, e)
                c.schemas[sc.id] = sc
            elif op == OP_CHANNEL:
                ch = parse_channel(mv, s, e)
                c.channels[ch.id] = ch
            elif op == OP_CHUNK:
                st, et = U64.unpack_from(mv, s)[0], U64.unpack_from(mv, s + 8)[0]
                c.chunks.append(ChunkInfo(s - 9, e - s + 9, st, et))
            elif op == OP_MESSAGE:
                c.loose_messages.append(s - 9)
            elif op == OP_METADATA:
                c.metadata.append(parse_metadata(mv, s, e))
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
        b = RecordReader(mv, s, e, 'Chunk')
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
        op, n = REC.unpack_from(mv, off)
        if op != OP_MESSAGE_INDEX or off + 9 + n > self.size:
            raise BagError(f'{self.path}: no message index at offset {off}')
        cid = U16.unpack_from(mv, off + 9)[0]
        nbytes = U32.unpack_from(mv, off + 11)[0]
        if cid != channel_id or nbytes > n - 6 or nbytes % 16:
            raise BagError(f'{self.path}: malformed message index at offset {off}')
        return np.frombuffer(self._mm, '<u8', count=nbytes // 8, offset=off + 15).reshape(-1, 2)
