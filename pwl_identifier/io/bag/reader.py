"""Read rosbag2 MCAP bags -- an ``.mcap`` file or a rosbag2 directory -- by path: raw messages,
the sample topics as numpy arrays, the truth.

:func:`open_bag` gives a :class:`~pwl_identifier.io.bag.file_reader.BagReader` for a file and a
:class:`~pwl_identifier.io.bag.directory.BagDirectoryReader` for a directory (its files read in
order, as one recording). :func:`read_samples` is the fast path of offline identification: each
chunk is decompressed once, its messages are found through the MCAP message indexes and decoded
in batches of one layout (:func:`pwl_identifier.io.cdr.decode_joint_trajectory_batch`), so the
time spent per message is a few array operations, not a Python loop.
"""
from __future__ import annotations

import os
from typing import Iterable, Iterator, Sequence

from pwl_identifier.io.bag.directory import BagDirectoryReader
from pwl_identifier.io.bag.file_reader import BagReader
from pwl_identifier.io.bag.format import SAMPLE_TOPICS
from pwl_identifier.io.bag.samples import BagSamples

__all__ = ['open_bag', 'iter_messages', 'read_samples', 'read_truth']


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
