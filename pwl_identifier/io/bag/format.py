"""What makes an MCAP file a rosbag2 (Jazzy) bag: schemas, QoS metadata, the ``rosbag2`` record.

A bag written here follows what rosbag2's MCAP storage plugin (``rosbag2_storage_mcap``) writes:

* header profile ``ros2``; message encoding ``cdr``;
* one schema per message type, named ``pkg/msg/Type``, encoding ``ros2msg``, whose data is the
  type's ``.msg`` text followed by every dependency, depth first, each introduced by a line of
  80 ``=`` and a line ``MSG: pkg/Type`` (the dependency's name as the ``.msg`` file spells it);
* channel metadata ``offered_qos_profiles`` (a YAML list of QoS profiles with the policy names
  as strings, durations as ``{sec, nsec}``: the metadata version 9 format of Jazzy) and
  ``topic_type_hash`` (``RIHS01_...``, from the type's ``.json`` description when installed);
* a metadata record ``rosbag2`` with key ``serialized_metadata`` (the bag's ``BagMetadata`` as
  YAML, version 9: each topic's ``offered_qos_profiles`` there is a YAML *sequence* of QoS maps,
  not the string of versions 4-8) and ``ROS_DISTRO``: rosbag2 reads the metadata version from it
  and parses the channels' QoS strings accordingly;
* chunked, indexed, with a summary that includes the Statistics record.

The ``.msg`` files are found through the ament index (``ament_index_python``), falling back to
``<sys.prefix>/share/<pkg>`` (a venv with the ROS wheels).
"""
from __future__ import annotations

import json
import os
import re
import sys
from dataclasses import dataclass
from typing import Any, Mapping

import yaml

from pwl_identifier.contract import SAMPLE_QOS_DEPTH, SAMPLE_TOPICS, SAMPLE_TYPE

__all__ = [
    'BagError', 'PROFILE', 'SCHEMA_ENCODING', 'MESSAGE_ENCODING', 'METADATA_VERSION',
    'TRAJECTORY_TYPE', 'JOINT_STATE_TYPE', 'DIAGNOSTIC_ARRAY_TYPE', 'SAMPLE_TOPICS',
    'TOPIC_TYPES', 'expected_type',
    'QosProfile', 'SAMPLE_QOS', 'TRUTH_QOS', 'DEFAULT_QOS', 'message_definition',
    'type_hash', 'offered_qos_yaml', 'parse_offered_qos', 'bag_metadata', 'bag_metadata_yaml',
    'share_directory',
]

PROFILE = 'ros2'
SCHEMA_ENCODING = 'ros2msg'
MESSAGE_ENCODING = 'cdr'
METADATA_VERSION = 9
ROS_DISTRO = 'jazzy'

TRAJECTORY_TYPE = SAMPLE_TYPE
JOINT_STATE_TYPE = 'sensor_msgs/msg/JointState'
DIAGNOSTIC_ARRAY_TYPE = 'diagnostic_msgs/msg/DiagnosticArray'
#: The four sample topics (relative names): :data:`pwl_identifier.contract.SAMPLE_TOPICS`.
#: The type of each of the project's topics (the README's topic table), by the end of its name.
TOPIC_TYPES = {**{t: TRAJECTORY_TYPE for t in SAMPLE_TOPICS},
               'pwl_identifier_node/estimate': JOINT_STATE_TYPE,
               'pwl_sim_node/truth': JOINT_STATE_TYPE, 'diagnostics': DIAGNOSTIC_ARRAY_TYPE}


def expected_type(topic: str) -> str | None:
    """The type :data:`TOPIC_TYPES` gives ``topic`` (e.g. ``/rig1/force``), or None."""
    name = '/' + topic.strip('/')
    for suffix, type_name in TOPIC_TYPES.items():
        if name.endswith('/' + suffix):
            return type_name
    return None


class BagError(ValueError):
    """A bag that cannot be read or written as asked; the message (one line) names the problem."""


# --------------------------------------------------------------------------------------------
# message definitions

_SEPARATOR = '=' * 80 + '\n'
_TYPE_RE = re.compile(r'^([a-zA-Z][a-zA-Z0-9_]*)/(?:(msg|srv)/)?([a-zA-Z][a-zA-Z0-9_]*)$')
# a field's type at the start of a line: "pkg/Type[] name", "Type name", "float64[3] x"
_FIELD_TYPE_RE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_PRIMITIVES = frozenset({'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
                         'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string'})


def share_directory(package: str) -> str:
    """The share directory of ``package`` (ament index, else ``<sys.prefix>/share/<package>``).

    Raises
    ------
    BagError
        If the package is not installed.
    """
    try:
        from ament_index_python.packages import get_package_share_directory
        return get_package_share_directory(package)
    except Exception:  # noqa: BLE001 - no ament index (unset AMENT_PREFIX_PATH) or not found
        pass
    for prefix in [sys.prefix] + os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            d = os.path.join(prefix, 'share', package)
            if os.path.isdir(d):
                return d
    raise BagError(f"ROS package '{package}' is not installed (no share directory found)")


def _split_type(type_name: str) -> tuple[str, str, str]:
    m = _TYPE_RE.match(type_name)
    if not m:
        raise BagError(f"message type '{type_name}' is not of the form pkg/msg/Type")
    return m.group(1), m.group(2) or 'msg', m.group(3)


def _msg_text(type_name: str) -> tuple[str, str]:
    pkg, ns, name = _split_type(type_name)
    path = os.path.join(share_directory(pkg), ns, name + '.msg')
    try:
        with open(path, encoding='utf-8') as f:
            return f.read(), pkg
    except OSError:
        raise BagError(f"no .msg definition of '{type_name}' (looked for {path})") from None


def _dependencies(text: str, package: str) -> list[str]:
    deps = set()
    for m in _FIELD_TYPE_RE.finditer(text):
        t = m.group(1)
        if t in _PRIMITIVES:
            continue
        deps.add(t if '/' in t else f'{package}/{t}')
    return sorted(deps)


def message_definition(type_name: str) -> str:
    """The full ``ros2msg`` definition of ``type_name`` with every dependency, rosbag2's layout.

    Parameters
    ----------
    type_name : str
        ``pkg/msg/Type``.

    Returns
    -------
    str
        The type's ``.msg`` text, then for each dependency not yet included (depth first, sorted
        by name): a newline, a line of 80 ``=``, ``MSG: pkg/Type`` and that type's text.
    """
    seen: set[str] = set()

    def expand(name: str, depth: int) -> str:
        if depth > 50:
            raise BagError(f'message definition of {type_name} nests deeper than 50 levels')
        text, pkg = _msg_text(name)
        out = text
        for dep in _dependencies(text, pkg):
            if dep not in seen:
                seen.add(dep)
                out += '\n' + _SEPARATOR + 'MSG: ' + dep + '\n' + expand(dep, depth + 1)
        return out

    return expand(type_name, 0)


def type_hash(type_name: str) -> str:
    """The ``RIHS01_...`` type description hash of ``type_name``, or '' when not installed."""
    try:
        pkg, ns, name = _split_type(type_name)
        with open(os.path.join(share_directory(pkg), ns, name + '.json'), encoding='utf-8') as f:
            for h in json.load(f).get('type_hashes', []):
                if h.get('type_name') == f'{pkg}/{ns}/{name}':
                    return str(h.get('hash_string', ''))
    except (BagError, OSError, ValueError, AttributeError):
        pass
    return ''


# --------------------------------------------------------------------------------------------
# QoS

_HISTORY = ('system_default', 'keep_last', 'keep_all', 'unknown')
_RELIABILITY = ('system_default', 'reliable', 'best_effort', 'best_available', 'unknown')
_DURABILITY = ('system_default', 'transient_local', 'volatile', 'best_available', 'unknown')
_LIVELINESS = ('system_default', 'automatic', 'manual_by_topic', 'best_available', 'unknown')
_NS = 1_000_000_000


@dataclass(frozen=True)
class QosProfile:
    """A QoS profile as rosbag2 stores it (policy names as rosbag2 Jazzy writes them).

    Durations are integer ns; 0 means unspecified (the RMW default), ``None`` infinite.
    """

    reliability: str = 'reliable'
    durability: str = 'volatile'
    history: str = 'keep_last'
    depth: int = 10
    deadline_ns: int | None = 0
    lifespan_ns: int | None = 0
    liveliness: str = 'automatic'
    liveliness_lease_duration_ns: int | None = 0
    avoid_ros_namespace_conventions: bool = False

    def __post_init__(self):
        for value, allowed, what in ((self.history, _HISTORY, 'history'),
                                     (self.reliability, _RELIABILITY, 'reliability'),
                                     (self.durability, _DURABILITY, 'durability'),
                                     (self.liveliness, _LIVELINESS, 'liveliness')):
            if value not in allowed:
                raise BagError(f"QoS {what} '{value}' is not one of {', '.join(allowed)}")
        if int(self.depth) < 0:
            raise BagError(f'QoS depth must be >= 0, got {self.depth}')

    @classmethod
    def from_any(cls, qos: Any) -> 'QosProfile':
        """From a :class:`QosProfile`, a mapping of its fields, or an rclpy ``QoSProfile``."""
        if qos is None:
            return DEFAULT_QOS
        if isinstance(qos, QosProfile):
            return qos
        if isinstance(qos, Mapping):
            try:
                return cls(**qos)
            except TypeError as e:
                raise BagError(f'bad QoS mapping: {e}') from None
        try:  # duck-typed rclpy.qos.QoSProfile

            def name(policy):
                return policy.name.lower()

            def dur(d):
                ns = int(d.nanoseconds)
                return None if ns >= 0x7FFFFFFFFFFFFFFF else ns

            return cls(reliability=name(qos.reliability), durability=name(qos.durability),
                       history=name(qos.history), depth=int(qos.depth),
                       deadline_ns=dur(qos.deadline), lifespan_ns=dur(qos.lifespan),
                       liveliness=name(qos.liveliness),
                       liveliness_lease_duration_ns=dur(qos.liveliness_lease_duration),
                       avoid_ros_namespace_conventions=bool(qos.avoid_ros_namespace_conventions))
        except AttributeError:
            raise BagError(f'cannot use {type(qos).__name__} as a QoS profile') from None

    def as_yaml_dict(self) -> dict:
        def dur(ns):
            if ns is None:   # RMW_DURATION_INFINITE
                return {'sec': 9223372036, 'nsec': 854775807}
            return {'sec': int(ns) // _NS, 'nsec': int(ns) % _NS}

        return {
            'history': self.history, 'depth': int(self.depth),
            'reliability': self.reliability, 'durability': self.durability,
            'deadline': dur(self.deadline_ns), 'lifespan': dur(self.lifespan_ns),
            'liveliness': self.liveliness,
            'liveliness_lease_duration': dur(self.liveliness_lease_duration_ns),
            'avoid_ros_namespace_conventions': bool(self.avoid_ros_namespace_conventions),
        }

    def to_rclpy(self):
        """An ``rclpy.qos.QoSProfile`` (imports rclpy)."""
        from rclpy.duration import Duration
        from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                               ReliabilityPolicy)

        def pol(enum, value):
            return enum.SYSTEM_DEFAULT if value == 'unknown' else enum[value.upper()]

        def dur(ns):
            return Duration(nanoseconds=0 if ns is None else int(ns))

        history = pol(HistoryPolicy, self.history)
        depth = max(1, int(self.depth)) if history == HistoryPolicy.KEEP_LAST else int(self.depth)
        return QoSProfile(history=history, depth=depth,
                          reliability=pol(ReliabilityPolicy, self.reliability),
                          durability=pol(DurabilityPolicy, self.durability),
                          deadline=dur(self.deadline_ns), lifespan=dur(self.lifespan_ns),
                          liveliness=pol(LivelinessPolicy, self.liveliness),
                          liveliness_lease_duration=dur(self.liveliness_lease_duration_ns),
                          avoid_ros_namespace_conventions=self.avoid_ros_namespace_conventions)


#: The sample topics' QoS (reliable, keep-last; depth >= 1 s of messages at 1 kHz / 10 per msg).
SAMPLE_QOS = QosProfile(depth=SAMPLE_QOS_DEPTH)
#: The truth topic's QoS (transient local, published once).
TRUTH_QOS = QosProfile(durability='transient_local', depth=1)
#: Anything else.
DEFAULT_QOS = QosProfile(depth=100)


def offered_qos_yaml(profiles) -> str:
    """The ``offered_qos_profiles`` channel metadata: a YAML list (rosbag2 Jazzy's format)."""
    if isinstance(profiles, (QosProfile, Mapping)) or hasattr(profiles, 'reliability'):
        profiles = [profiles]
    return yaml.safe_dump([QosProfile.from_any(p).as_yaml_dict() for p in profiles],
                          sort_keys=False, default_flow_style=False)


def parse_offered_qos(text: str) -> list[QosProfile]:
    """Parse ``offered_qos_profiles`` (version 9 strings; integers of older bags accepted)."""
    if not text or not text.strip():
        return []
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise BagError(f'offered_qos_profiles is not YAML: {e}') from None
    if not isinstance(data, list):
        raise BagError('offered_qos_profiles is not a YAML list')
    out = []
    for d in data:
        if not isinstance(d, Mapping):
            raise BagError('offered_qos_profiles holds a non-mapping entry')

        def pol(key, names, ints):
            v = d.get(key, 'system_default')
            if isinstance(v, int):          # metadata version <= 8: the rmw enum value
                return ints[v] if 0 <= v < len(ints) else 'unknown'
            return str(v)

        def dur(key):
            v = d.get(key) or {}
            sec, nsec = int(v.get('sec', 0)), int(v.get('nsec', 0))
            if (sec, nsec) in ((9223372036, 854775807), (0x7FFFFFFF, 0xFFFFFFFF),
                               (0x7FFFFFFF, 0x7FFFFFFF)):
                return None
            return sec * _NS + nsec

        out.append(QosProfile(
            history=pol('history', _HISTORY, _HISTORY[:3]), depth=int(d.get('depth', 0)),
            reliability=pol('reliability', _RELIABILITY, _RELIABILITY[:4]),
            durability=pol('durability', _DURABILITY, _DURABILITY[:4]),
            deadline_ns=dur('deadline'), lifespan_ns=dur('lifespan'),
            liveliness=pol('liveliness', _LIVELINESS, ('system_default', 'automatic', 'unknown',
                                                       'manual_by_topic', 'best_available')),
            liveliness_lease_duration_ns=dur('liveliness_lease_duration'),
            avoid_ros_namespace_conventions=bool(d.get('avoid_ros_namespace_conventions', False))))
    return out


# --------------------------------------------------------------------------------------------
# the rosbag2 metadata record

def _qos_sequence(qos) -> list:
    """``offered_qos_profiles`` (YAML text, profiles or mappings) as version 9's list of maps."""
    if isinstance(qos, str):
        try:
            qos = parse_offered_qos(qos)
        except BagError:      # an unreadable copy from another bag: offer nothing
            qos = []
    elif isinstance(qos, (QosProfile, Mapping)):
        qos = [qos]
    return [QosProfile.from_any(q).as_yaml_dict() for q in qos]


def bag_metadata(files: list[dict], topics: list[dict]) -> dict:
    """rosbag2's ``BagMetadata`` (version 9) of a bag made of ``files``, as a dict.

    Parameters
    ----------
    files : list of dict
        Per file, in recording order: ``path`` (relative to the bag directory), ``start_ns``,
        ``end_ns`` (first and last log time, ns; None when the file has no message) and
        ``message_count``.
    topics : list of dict
        Per topic: ``name``, ``type``, ``offered_qos_profiles`` (the channel's YAML string, or
        profiles; written as the sequence of QoS maps that version 9 decodes),
        ``type_description_hash``, ``message_count`` (over all files).
    """
    def span(fs):
        starts = [int(f['start_ns']) for f in fs if f.get('start_ns') is not None]
        ends = [int(f['end_ns']) for f in fs if f.get('end_ns') is not None]
        if not starts:
            return 0, 0
        return max(0, min(starts)), max(0, max(ends) - min(starts))

    start, duration = span(files)
    return {
        'version': METADATA_VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': sum(int(f['message_count']) for f in files),
        'topics_with_message_count': [
            {'topic_metadata': {'name': t['name'], 'type': t['type'],
                                'serialization_format': MESSAGE_ENCODING,
                                'offered_qos_profiles': _qos_sequence(
                                    t['offered_qos_profiles']),
                                'type_description_hash': t.get('type_description_hash', '')},
             'message_count': int(t['message_count'])} for t in topics],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [f['path'] for f in files],
        'files': [{'path': f['path'],
                   'starting_time': {'nanoseconds_since_epoch': span([f])[0]},
                   'duration': {'nanoseconds': span([f])[1]},
                   'message_count': int(f['message_count'])} for f in files],
        'custom_data': {},
        'ros_distro': ROS_DISTRO,
    }


def bag_metadata_yaml(file_name: str, topics: list[dict], start_ns: int, end_ns: int,
                      message_count: int) -> str:
    """``serialized_metadata`` of the ``rosbag2`` metadata record of one file (version 9).

    Parameters
    ----------
    file_name : str
        The bag file's base name.
    topics : list of dict
        See :func:`bag_metadata`.
    start_ns, end_ns : int
        First and last log time (ns).
    message_count : int
        Number of messages.
    """
    meta = bag_metadata([{'path': file_name, 'start_ns': start_ns, 'end_ns': end_ns,
                          'message_count': message_count}], topics)
    return yaml.safe_dump(meta, sort_keys=False, default_flow_style=False)
