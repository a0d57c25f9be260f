"""Write rosbag2 (Jazzy) MCAP bags of already serialised (CDR) messages, no ROS graph needed."""
from __future__ import annotations

import os
from typing import Any

from mcap.writer import CompressionType, Writer

from .format import (MESSAGE_ENCODING, PROFILE, SCHEMA_ENCODING, BagError, bag_metadata_yaml,
                     message_definition, offered_qos_yaml, type_hash)

__all__ = ['BagWriter']

_COMPRESSION = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE, None: CompressionType.NONE, '': CompressionType.NONE}


class BagWriter:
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
                 library: str = 'pwl_identifier.bag'):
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

    def _check_open(self):
        if self._closed:
            raise BagError(f'{self.path} is already closed')

    def __enter__(self) -> 'BagWriter':
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        # never leave a half-written summary behind silently: finish what we have
        try:
            if not self._closed:
                self.close()
        except Exception:  # noqa: BLE001
            pass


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
