"""Write rosbag2 (Jazzy) MCAP bags of already serialised (CDR) messages, no ROS graph needed."""
from __future__ import annotations

import os
from typing import Any

from mcap.writer import CompressionType, Writer

import yaml

from pwl_identifier.io.bag.format import (MESSAGE_ENCODING, PROFILE, SCHEMA_ENCODING, BagError,
                                          bag_metadata, bag_metadata_yaml, message_definition,
                                          offered_qos_yaml, type_hash)

__all__ = ['BagWriter', 'BagDirectoryWriter', 'METADATA_FILE', 'write_metadata_file']

#: The metadata file of a rosbag2 directory bag.
METADATA_FILE = 'metadata.yaml'

_COMPRESSION = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE, None: CompressionType.NONE, '': CompressionType.NONE}


def write_metadata_file(directory, metadata: dict) -> None:
    """Write ``directory/metadata.yaml`` (``BagMetadata`` under ``rosbag2_bagfile_information``,
    as rosbag2's ``MetadataIo`` does), atomically."""
    text = yaml.safe_dump({'rosbag2_bagfile_information': metadata}, sort_keys=False,
                          default_flow_style=False)
    tmp = os.path.join(directory, METADATA_FILE + '.tmp')
    with open(tmp, 'w', encoding='utf-8') as f:
        f.write(text)
    os.replace(tmp, os.path.join(directory, METADATA_FILE))


class _Closing:
    """Context manager; :meth:`close` at exit and, failing that, when garbage collected (never
    leave a half-written summary behind silently: finish what we have)."""

    path: str
    _closed: bool

    def close(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def _check_open(self):
        if self._closed:
            raise BagError(f'{self.path} is already closed')

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            if not getattr(self, '_closed', True):
                self.close()
        except Exception:  # noqa: BLE001
            pass


class BagWriter(_Closing):
    """A rosbag2-compatible MCAP writer (context manager).

    Parameters
    ----------
    path : str or os.PathLike
        The ``.mcap`` file to create (overwritten).
    chunk_size : int, optional
        Uncompressed bytes per chunk (default 1 MiB). A chunk is written to the file when full,
        on :meth:`flush` and on :meth:`close`; a hard kill loses only the chunk in progress.
    compression : {'zstd', 'lz4', 'none'}, optional
        Chunk compression (default ``'zstd'``).
    library : str, optional
        The MCAP header's library string.

    Examples
    --------
    >>> with BagWriter('run.mcap') as bag:                         # doctest: +SKIP
    ...     bag.add_channel('/displacement', 'trajectory_msgs/msg/JointTrajectory', SAMPLE_QOS)
    ...     bag.write('/displacement', cdr_bytes, log_time_ns=t)
    """

    def __init__(self, path, *, chunk_size: int = 1024 * 1024, compression: str = 'zstd',
                 library: str = 'pwl_identifier.io.bag'):
        if compression not in _COMPRESSION:
            raise BagError(f"compression must be 'zstd', 'lz4' or 'none', got {compression!r}")
        if int(chunk_size) <= 0:
            raise BagError(f'chunk_size must be > 0, got {chunk_size}')
        self.path = os.fspath(path)
        if os.path.exists(self.path) and not os.path.isfile(self.path):
            raise BagError(f'cannot create {self.path}: it exists and is not a regular file '
                           '(a directory, FIFO or device)')
        try:
            # unbuffered: every finished chunk goes straight to the OS (survives a hard kill)
            self._file = open(self.path, 'wb', buffering=0)
        except OSError as e:
            raise BagError(f'cannot create {self.path}: {e.strerror}') from None
        self._stream = _DirectFile(self._file)
        self._writer = Writer(self._stream, chunk_size=int(chunk_size),
                              compression=_COMPRESSION[compression])
        self._writer.start(profile=PROFILE, library=library)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._topics: dict[str, dict[str, Any]] = {}
        self._start: int | None = None
        self._end: int | None = None
        self._count = 0
        self._closed = False
        # an early rosbag2 record, so that even an unfinished file carries the metadata version
        self._writer.add_metadata('rosbag2', self._rosbag2_metadata())
        self._stream.flush()

    # ------------------------------------------------------------------ API
    def add_channel(self, topic: str, type_name: str, qos: Any = None, *,
                    definition: str | bytes | None = None) -> int:
        """Register ``topic`` of ``type_name`` (``pkg/msg/Type``); returns its channel id.

        Parameters
        ----------
        topic : str
            The topic name as recorded (rosbag2 records absolute names, e.g. ``/velocity``).
        type_name : str
            The message type, e.g. ``trajectory_msgs/msg/JointTrajectory``.
        qos : QosProfile, mapping, rclpy QoSProfile, a list of them, or str, optional
            The offered QoS profile(s) stored in ``offered_qos_profiles`` (default: reliable,
            volatile, keep last 100); a str is stored verbatim (a copy from another bag).
        definition : str or bytes, optional
            The schema data (full ``ros2msg`` definition); default: built from the installed
            ``.msg`` files (see :func:`.format.message_definition`).

        Raises
        ------
        BagError
            If the topic exists with another type or the type's definition is not installed.
        """
        self._check_open()
        if topic in self._channels:
            if self._topics[topic]['type'] != type_name:
                raise BagError(f"topic '{topic}' already added with type "
                               f"{self._topics[topic]['type']}, not {type_name}")
            return self._channels[topic]
        if type_name not in self._schemas:
            if definition is None:
                definition = message_definition(type_name)
            if isinstance(definition, str):
                definition = definition.encode('utf-8')
            self._schemas[type_name] = self._writer.register_schema(
                name=type_name, encoding=SCHEMA_ENCODING, data=bytes(definition))
        if isinstance(qos, str):
            qos_text = qos
        else:
            qos_text = offered_qos_yaml(qos if isinstance(qos, (list, tuple)) else [qos])
        thash = type_hash(type_name)
        cid = self._writer.register_channel(
            topic=topic, message_encoding=MESSAGE_ENCODING, schema_id=self._schemas[type_name],
            metadata={'offered_qos_profiles': qos_text, 'topic_type_hash': thash})
        self._channels[topic] = cid
        self._topics[topic] = {'name': topic, 'type': type_name, 'offered_qos_profiles': qos_text,
                               'type_description_hash': thash, 'message_count': 0}
        return cid

    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        """Append one serialised message (CDR bytes with the encapsulation header).

        Parameters
        ----------
        topic : str
            A topic registered with :meth:`add_channel`.
        data : bytes
            The message.
        log_time_ns : int
            Receive time (ns, >= 0): rosbag2's ``recv_timestamp``, the playback clock.
        publish_time_ns : int, optional
            Send time (ns); defaults to ``log_time_ns``.
        """
        self._check_open()
        cid = self._channels.get(topic)
        if cid is None:
            raise BagError(f"topic '{topic}' was not added with add_channel()")
        t = int(log_time_ns)
        if t < 0:
            raise BagError(f"log time {t} ns on '{topic}' is negative (MCAP times are unsigned)")
        p = t if publish_time_ns is None else int(publish_time_ns)
        if p < 0:
            raise BagError(f"publish time {p} ns on '{topic}' is negative")
        info = self._topics[topic]
        self._writer.add_message(channel_id=cid, log_time=t, data=bytes(data), publish_time=p,
                                 sequence=info['message_count'] & 0xFFFFFFFF)
        info['message_count'] += 1
        self._count += 1
        self._start = t if self._start is None else min(self._start, t)
        self._end = t if self._end is None else max(self._end, t)

    def flush(self) -> None:
        """Write the chunk in progress to the file now (it then survives a hard kill)."""
        self._check_open()
        self._writer.flush()
        self._stream.flush()

    def close(self) -> None:
        """Finish the file: last chunk, ``rosbag2`` metadata, summary with Statistics, footer."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.flush()
            self._writer.add_metadata('rosbag2', self._rosbag2_metadata())
            self._writer.finish()
            self._stream.flush()
        finally:
            self._stream.close()

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return self._count

    @property
    def topics(self) -> dict[str, str]:
        """``{topic: type_name}`` of the registered channels."""
        return {k: v['type'] for k, v in self._topics.items()}

    # ------------------------------------------------------------------ internals
    def _rosbag2_metadata(self) -> dict[str, str]:
        text = bag_metadata_yaml(os.path.basename(self.path), list(self._topics.values()),
                                 self._start or 0, self._end or 0, self._count)
        return {'serialized_metadata': text, 'ROS_DISTRO': 'jazzy'}


class BagDirectoryWriter(_Closing):
    """A rosbag2 directory bag: ``PATH/metadata.yaml`` and ``PATH/NAME_0.mcap``, ``NAME_1.mcap``...

    What ``ros2 bag record -s mcap`` makes (``NAME`` is the directory's name); each file is a
    complete :class:`BagWriter` bag with every channel registered so far, and ``metadata.yaml``
    (rosbag2's ``BagMetadata``, version 9, under ``rosbag2_bagfile_information``) lists the
    files in order with their counts and times. It is rewritten at every split and on
    :meth:`close`. Same methods as :class:`BagWriter`.

    Parameters
    ----------
    path : str or os.PathLike
        The directory to create; an existing one must be empty (as rosbag2 refuses to overwrite).
    max_bag_size : int, optional
        Start a new file when the current one has reached this many bytes on disk (0: never;
        as ``ros2 bag record --max-bag-size``; checked when a chunk has been written).
    max_bag_duration : float, optional
        Start a new file before a message logged this many seconds or more after the first one
        of the current file (0: never; ``--max-bag-duration``).
    chunk_size, compression, library
        As :class:`BagWriter`.
    """

    def __init__(self, path, *, max_bag_size: int = 0, max_bag_duration: float = 0.0,
                 chunk_size: int = 1024 * 1024, compression: str = 'zstd',
                 library: str = 'pwl_identifier.io.bag'):
        self.path = os.path.abspath(os.fspath(path)).rstrip(os.sep) or os.sep
        if int(max_bag_size) < 0 or not float(max_bag_duration) >= 0:
            raise BagError('max_bag_size and max_bag_duration must be >= 0')
        if os.path.exists(self.path) and (not os.path.isdir(self.path)
                                          or os.listdir(self.path)):
            raise BagError(f'{self.path} exists and is not an empty directory (a directory '
                           'bag is not overwritten)')
        try:
            os.makedirs(self.path, exist_ok=True)
        except OSError as e:
            raise BagError(f'cannot create {self.path}: {e.strerror}') from None
        self.name = os.path.basename(self.path)
        self._max_size = int(max_bag_size)
        self._max_ns = int(round(float(max_bag_duration) * 1e9))
        self._opts = {'chunk_size': chunk_size, 'compression': compression, 'library': library}
        self._channels: dict[str, tuple] = {}      # topic -> (type, qos, definition)
        self._topics: dict[str, dict[str, Any]] = {}
        self._files: list[dict] = []
        self._writer: BagWriter | None = None
        self._closed = False
        self._open_next()

    # ------------------------------------------------------------------ API
    def add_channel(self, topic: str, type_name: str, qos: Any = None, *,
                    definition: str | bytes | None = None) -> int:
        """Register ``topic`` (see :meth:`BagWriter.add_channel`)."""
        self._check_open()
        cid = self._writer.add_channel(topic, type_name, qos, definition=definition)
        if topic not in self._channels:
            info = self._writer._topics[topic]
            self._channels[topic] = (type_name, info['offered_qos_profiles'], definition)
            self._topics[topic] = dict(info, message_count=0)
        return cid

    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        """Append one message (see :meth:`BagWriter.write`), starting a new file when due."""
        self._check_open()
        if topic not in self._channels:
            raise BagError(f"topic '{topic}' was not added with add_channel()")
        f = self._files[-1]
        t = int(log_time_ns)
        if f['message_count'] and (
                (self._max_size and self._writer._stream.tell() >= self._max_size)
                or (self._max_ns and t - f['start_ns'] >= self._max_ns)):
            self._open_next()
            f = self._files[-1]
        self._writer.write(topic, data, log_time_ns, publish_time_ns)
        f['message_count'] += 1
        f['start_ns'] = t if f['start_ns'] is None else min(f['start_ns'], t)
        f['end_ns'] = t if f['end_ns'] is None else max(f['end_ns'], t)
        self._topics[topic]['message_count'] += 1

    def flush(self) -> None:
        """Write the chunk in progress to the file now."""
        self._check_open()
        self._writer.flush()

    def close(self) -> None:
        """Finish the current file and write ``metadata.yaml``."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.close()
        finally:
            self._write_metadata()

    @property
    def files(self) -> list[str]:
        """The files written so far (paths), in order."""
        return [os.path.join(self.path, f['path']) for f in self._files]

    @property
    def message_count(self) -> int:
        return sum(f['message_count'] for f in self._files)

    @property
    def topics(self) -> dict[str, str]:
        return {k: v[0] for k, v in self._channels.items()}

    def metadata(self) -> dict:
        """The bag's ``BagMetadata`` (version 9) as written to ``metadata.yaml``."""
        return bag_metadata(self._files, list(self._topics.values()))

    # ------------------------------------------------------------------ internals
    def _open_next(self):
        if self._writer is not None:
            self._writer.close()
            self._write_metadata()
        name = f'{self.name}_{len(self._files)}.mcap'
        self._writer = BagWriter(os.path.join(self.path, name), **self._opts)
        self._files.append({'path': name, 'start_ns': None, 'end_ns': None, 'message_count': 0})
        for topic, (type_name, qos, definition) in self._channels.items():
            self._writer.add_channel(topic, type_name, qos, definition=definition)

    def _write_metadata(self):
        write_metadata_file(self.path, self.metadata())


class _DirectFile:
    """A write-through stream: each record block the MCAP writer emits goes to the OS at once.

    The MCAP writer emits a finished chunk (and then its message indexes) as one block, so after
    a hard kill every chunk it finished is complete on disk.
    """

    def __init__(self, raw):
        self._raw = raw
        self._pos = 0

    def write(self, data) -> int:
        mv = memoryview(data)
        n = len(mv)
        while mv:
            k = self._raw.write(mv)
            mv = mv[k:]
        self._pos += n
        return n

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self._raw.close()
