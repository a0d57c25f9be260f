"""``pwl_bag info``: what a bag holds (topics, types, counts, duration, sample rate, DOF names)."""
from __future__ import annotations

import os

import numpy as np

from pwl_identifier.io import cdr
from pwl_identifier.io.bag.format import JOINT_STATE_TYPE, TRAJECTORY_TYPE, BagError
from pwl_identifier.io.bag.file_reader import BagReader
from pwl_identifier.io.bag.reader import open_bag

__all__ = ['bag_info', 'format_info']


def _rate_hz(times_ns: np.ndarray) -> float | None:
    if times_ns.size < 2:
        return None
    dt = np.diff(times_ns)
    dt = dt[dt > 0]
    if dt.size == 0:
        return None
    return 1e9 / float(np.median(dt))


def bag_info(path) -> dict:
    """A summary of the bag at ``path`` (an ``.mcap`` file or a rosbag2 directory) as a dict.

    Keys: ``path``, ``size_bytes``, ``profile``, ``library``, ``message_count``, ``start_ns``,
    ``end_ns``, ``duration_s``, ``chunks``, ``compression``, ``files`` (the MCAP files, in
    order), ``topics`` (a list of dicts with
    ``topic``, ``type``, ``count``, ``qos``; sample topics also ``names``, ``samples``,
    ``sample_rate_hz``, ``first_sample_ns``, ``last_sample_ns``, ``nan_rows``; JointState topics
    ``names``), ``truth`` (or None). The duration is that of the log times (as rosbag2's).

    Raises
    ------
    BagError
        Missing, truncated (also only inside its summary: unfinished) or non-MCAP file.
    """
    with open_bag(path) as r:
        parts = r.parts
        _require_finished(r)
        c = parts[0].contents
        counts = r.message_counts()
        topics = _topic_entries(r, counts)
        truth = None
        try:
            truth = r.read_truth()
        except BagError:
            truth = None
        comps = sorted({_chunk_compression(p, ch) for p in parts for ch in p.contents.chunks})
        return {
            'path': r.path, 'size_bytes': sum(os.path.getsize(p.path) for p in parts),
            'profile': c.profile, 'library': c.library, **_log_span(parts, counts),
            'chunks': sum(len(p.contents.chunks) for p in parts), 'compression': comps,
            'files': [p.path for p in parts], 'topics': topics, 'truth': truth,
        }


def _require_finished(r) -> None:
    """Raise :class:`BagError` for a file of the bag cut inside its summary."""
    for p in r.parts:
        if not p.contents.finished:
            raise BagError(
                f'{p.path} is unfinished: truncated inside its summary (its data section '
                f'is complete and readable; `pwl_bag recover {r.path} OUT.mcap` writes a '
                'finished copy)')


def _topic_entries(r, counts: dict) -> list:
    """:func:`bag_info`'s ``topics``: one dict per recorded topic, in channel order."""
    sample_topics = [ch.topic for cid, ch in r.channels.items()
                     if r.type_of(cid) == TRAJECTORY_TYPE and counts.get(ch.topic, 0)
                     and ch.topic.rsplit('/', 1)[-1] in cdr.TOPIC_FIELD]
    # one pass over the chunks for every sample topic
    samples = r.read_samples(sample_topics, truth=False) if sample_topics else None
    topics = []
    for cid, ch in sorted(r.channels.items()):
        t = r.type_of(cid)
        q = r.qos(ch.topic)
        entry = {'topic': ch.topic, 'type': t, 'count': int(counts.get(ch.topic, 0)),
                 'qos': (f'{q[0].reliability}, {q[0].durability}' if q else 'not recorded')}
        if ch.topic in sample_topics:
            entry.update(_sample_entry(samples[ch.topic]))
        elif t == JOINT_STATE_TYPE and entry['count']:
            entry['names'] = _joint_state_names(r, ch.topic)
        topics.append(entry)
    return topics


def _sample_entry(ts) -> dict:
    """What :func:`bag_info` says of a sample topic's samples (a :class:`TopicSamples`)."""
    times = ts.times_ns
    return dict(names=ts.names, samples=int(times.size), sample_rate_hz=_rate_hz(times),
                first_sample_ns=int(times[0]) if times.size else None,
                last_sample_ns=int(times[-1]) if times.size else None,
                nan_rows=int(np.isnan(ts.values).any(axis=1).sum()) if ts.values.size else 0)


def _joint_state_names(r, topic: str) -> list:
    """The ``name`` of the last JointState message on ``topic``."""
    last = None
    for _tp, _ty, _lt, d in r.iter_messages([topic]):
        last = d
    try:
        return cdr.decode_joint_state(last).names
    except cdr.CdrError as e:
        raise BagError(f'a message on {topic} in {r.path} is malformed: {e}') from None


def _log_span(parts, counts: dict) -> dict:
    """``message_count``, ``start_ns``, ``end_ns``, ``duration_s`` of the log times (from the
    files' Statistics; the count by counting when a file has none)."""
    stats = [p.contents.statistics for p in parts]
    if None in stats:
        return {'message_count': sum(counts.values()), 'start_ns': None, 'end_ns': None,
                'duration_s': 0.0}
    full = [s for s in stats if s.message_count]
    if full:
        start = min(s.message_start_time for s in full)
        end = max(s.message_end_time for s in full)
    else:
        start = end = stats[0].message_start_time
    total = sum(int(s.message_count) for s in stats)
    return {'message_count': total, 'start_ns': start, 'end_ns': end,
            'duration_s': (end - start) * 1e-9 if total else 0.0}


def _chunk_compression(r: BagReader, ch) -> str:
    mv = r.file.mv
    s = ch.offset + 9 + 28
    n = int.from_bytes(mv[s:s + 4], 'little')
    return bytes(mv[s + 4:s + 4 + n]).decode('utf-8', 'replace') or 'none'


def format_info(info: dict) -> str:
    """A readable multi-line rendering of :func:`bag_info`."""
    lines = [
        f"Files:        {', '.join(info.get('files') or [info['path']])}",
        f"Bag size:     {info['size_bytes'] / 1e6:.3f} MB",
        f"Profile:      {info['profile']} (written by {info['library'] or 'unknown'})",
        f"Duration:     {info['duration_s']:.6f} s",
    ]
    if info['start_ns'] is not None:
        lines.append(f"Start / end:  {info['start_ns'] * 1e-9:.9f} / "
                     f"{info['end_ns'] * 1e-9:.9f} s")
    lines += [f"Messages:     {info['message_count']}",
              f"Chunks:       {info['chunks']} ({', '.join(info['compression']) or '-'})",
              'Topics:']
    for t in info['topics']:
        lines.append(f"  {t['topic']}  [{t['type']}]  {t['count']} messages  (QoS {t['qos']})")
        if 'samples' in t:
            rate = t['sample_rate_hz']
            rate_s = f'{rate:.6g} Hz' if rate else 'n/a'
            span = (t['last_sample_ns'] - t['first_sample_ns']) * 1e-9 if t['samples'] else 0.0
            lines.append(f"      {t['samples']} samples at {rate_s} over {span:.6g} s; DOFs: "
                         f"{', '.join(t['names']) or '(none)'}"
                         + (f"; {t['nan_rows']} samples lack the field" if t['nan_rows'] else ''))
        elif 'names' in t:
            lines.append(f"      names: {', '.join(t['names']) or '(none)'}")
    if info['truth']:
        lines.append('Truth:        '
                     + ', '.join(f'{k}={v:.6g}' for k, v in info['truth'].items()))
    return '\n'.join(lines)
