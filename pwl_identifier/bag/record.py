"""ROS 2 node ``pwl_bag_recorder``: record topics, as received (raw CDR), into a rosbag2 MCAP bag.

Run: ``pwl_bag record OUT.mcap [topics...]`` (or ``ros2 run pwl_identifier pwl_bag record ...``).

- Topics are resolved against the node's namespace (relative names by default: the four sample
  topics, ``pwl_identifier_node/estimate``, ``pwl_sim_node/truth`` and ``/diagnostics``).
- A topic is subscribed once a publisher of it appears, with its type from the graph and a QoS
  matching the publishers' offers (reliable if all publishers are, transient local if all are,
  as rosbag2 does), raw: the bytes are written as received, never deserialised. The offered
  profiles are stored in the channel's ``offered_qos_profiles``.
- Log time = the node's clock at reception (``use_sim_time`` honoured), publish time = the
  middleware's source timestamp.
- Every ``flush_period`` seconds the chunk in progress is written to the file, so a hard kill
  loses at most that long; ``pwl_bag recover`` salvages such a file. On SIGINT/SIGTERM the file
  is finished (summary, Statistics, ``rosbag2`` metadata).
"""
from __future__ import annotations

import importlib
import os
import sys

import rclpy
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType)
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)

from .format import BagError, QosProfile
from .writer import BagWriter

__all__ = ['BagRecorderNode', 'DEFAULT_TOPICS', 'NODE_NAME', 'main', 'message_class']

NODE_NAME = 'pwl_bag_recorder'
#: What ``pwl_bag record`` records by default (relative names resolve in the node's namespace).
DEFAULT_TOPICS = ('acceleration', 'velocity', 'displacement', 'force',
                  'pwl_identifier_node/estimate', 'pwl_sim_node/truth', '/diagnostics')


class StartupError(RuntimeError):
    """A bad parameter or an unwritable output; the message names it."""


def message_class(type_name: str):
    """The Python message class of ``pkg/msg/Type`` (imports ``pkg.msg``).

    Raises
    ------
    BagError
        If the type is not installed.
    """
    parts = type_name.split('/')
    if len(parts) != 3:
        raise BagError(f"message type '{type_name}' is not of the form pkg/msg/Type")
    try:
        return getattr(importlib.import_module(f'{parts[0]}.{parts[1]}'), parts[2])
    except (ImportError, AttributeError):
        raise BagError(f"message type '{type_name}' is not installed") from None


class BagRecorderNode(Node):
    """Records raw messages of a set of topics into a :class:`BagWriter`."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        p = self._declare()
        if not p['output']:
            raise StartupError("parameter 'output' (the .mcap file to write) is required")
        if p['compression'] not in ('zstd', 'lz4', 'none'):
            raise StartupError("parameter 'compression' must be zstd, lz4 or none, "
                               f"got '{p['compression']}'")
        topics = [t for t in p['topics'] if t.strip()] or list(DEFAULT_TOPICS)
        self._wanted = {}
        for t in topics:
            try:
                self._wanted[self.resolve_topic_name(t)] = t
            except Exception as e:  # noqa: BLE001 - rclpy raises several invalid-name errors
                raise StartupError(f"parameter 'topics': invalid topic name '{t}' ({e})") \
                    from None
        out = os.path.abspath(os.path.expanduser(p['output']))
        if out.endswith(os.sep) or os.path.isdir(out):
            raise StartupError(f"parameter 'output': {out} is a directory")
        try:
            self._writer = BagWriter(out, chunk_size=p['chunk_size'],
                                     compression=p['compression'])
        except BagError as e:
            raise StartupError(f"parameter 'output': {e}") from None
        self.output = out
        self._subs = {}
        self.counts: dict[str, int] = {}
        self._since_flush = 0
        self._discover()
        self._discovery_timer = self.create_timer(p['discovery_period'], self._discover)
        self._flush_timer = self.create_timer(p['flush_period'], self._flush)
        self.get_logger().info(f'recording to {out}: {", ".join(sorted(self._wanted))}')

    def _declare(self) -> dict:
        def desc(text, **rng):
            return ParameterDescriptor(description=text, **rng)

        self.declare_parameter('output', '', desc('The .mcap file to write (overwritten).',
                                                  read_only=True))
        self.declare_parameter(
            'topics', Parameter.Type.STRING_ARRAY,
            desc('Topics to record (relative names resolve in the node namespace); empty: '
                 + ', '.join(DEFAULT_TOPICS) + '.', read_only=True,
                 type=ParameterType.PARAMETER_STRING_ARRAY))
        self.declare_parameter('chunk_size', 1 << 20, desc(
            'Uncompressed bytes per MCAP chunk.', read_only=True,
            integer_range=[IntegerRange(from_value=1024, to_value=1 << 30, step=1)]))
        self.declare_parameter('compression', 'zstd', desc(
            'Chunk compression: zstd, lz4 or none.', read_only=True))
        self.declare_parameter('flush_period', 1.0, desc(
            'Seconds between writing the chunk in progress to disk (what a hard kill can lose).',
            read_only=True,
            floating_point_range=[FloatingPointRange(from_value=0.05, to_value=3600.0)]))
        self.declare_parameter('discovery_period', 0.2, desc(
            'Seconds between looks for publishers of topics not yet subscribed.', read_only=True,
            floating_point_range=[FloatingPointRange(from_value=0.01, to_value=60.0)]))
        try:
            topics = self.get_parameter('topics').value
        except Exception:  # noqa: BLE001 - an unset STRING_ARRAY
            topics = None
        return {'output': self.get_parameter('output').value,
                'topics': list(topics or []),
                'chunk_size': self.get_parameter('chunk_size').value,
                'compression': self.get_parameter('compression').value,
                'flush_period': self.get_parameter('flush_period').value,
                'discovery_period': self.get_parameter('discovery_period').value}

    # ------------------------------------------------------------------ discovery
    def _discover(self):
        missing = [t for t in self._wanted if t not in self._subs]
        if not missing:
            return
        types = dict(self.get_topic_names_and_types())
        for topic in missing:
            if topic not in types:
                continue
            pubs = self.get_publishers_info_by_topic(topic)
            if not pubs:
                continue
            type_name = types[topic][0]
            try:
                cls = message_class(type_name)
            except BagError as e:
                self.get_logger().error(f'{topic}: {e}; not recorded')
                self._subs[topic] = None
                continue
            offers = [p.qos_profile for p in pubs]
            reliable = all(q.reliability == ReliabilityPolicy.RELIABLE for q in offers)
            latched = all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offers)
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_LAST, depth=1000,
                reliability=ReliabilityPolicy.RELIABLE if reliable
                else ReliabilityPolicy.BEST_EFFORT,
                durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                else DurabilityPolicy.VOLATILE)
            try:
                recorded = [QosProfile.from_any(q) for q in offers]
            except BagError:
                recorded = [QosProfile.from_any(qos)]
            self._writer.add_channel(topic, type_name, recorded)
            self.counts[topic] = 0

            def cb(data, info, topic=topic):
                self._on_message(topic, data, info)

            self._subs[topic] = self.create_subscription(cls, topic, cb, qos, raw=True)
            self.get_logger().info(
                f'subscribed to {topic} [{type_name}] '
                f"({'reliable' if reliable else 'best effort'}, "
                f"{'transient local' if latched else 'volatile'})")

    def _on_message(self, topic, data, info):
        now = self.get_clock().now().nanoseconds
        pub = 0
        if isinstance(info, dict):
            pub = int(info.get('source_timestamp', 0) or 0)
        self._writer.write(topic, data, max(0, now), pub if pub > 0 else max(0, now))
        self.counts[topic] += 1
        self._since_flush += 1

    def _flush(self):
        if self._since_flush:
            self._writer.flush()
            self._since_flush = 0

    @property
    def subscribed(self) -> list[str]:
        """Topics subscribed so far."""
        return sorted(t for t, s in self._subs.items() if s is not None)

    def destroy_node(self):
        w = getattr(self, '_writer', None)
        if w is not None:
            self._writer = None
            w.close()
            text = (f'wrote {w.message_count} messages to {self.output} ('
                    + ', '.join(f'{t}: {n}' for t, n in sorted(self.counts.items())) + ')')
            if self.context.ok():
                self.get_logger().info(text)
            else:   # after SIGINT/SIGTERM the context (and /rosout) is gone
                print(f'[{NODE_NAME}] {text}', file=sys.stderr)
        return super().destroy_node()


def main(args=None, output: str | None = None, topics=None, **params) -> int:
    """Run the recorder until SIGINT/SIGTERM; ``output``/``topics``/``params`` override
    parameters (as ``pwl_bag record`` passes them)."""
    rclpy.init(args=args)
    node = None
    code = 0
    overrides = []
    if output is not None:
        overrides.append(Parameter('output', Parameter.Type.STRING, output))
    if topics:
        overrides.append(Parameter('topics', Parameter.Type.STRING_ARRAY, list(topics)))
    for k, v in params.items():
        if v is not None:
            overrides.append(Parameter(k, value=v))
    try:
        node = BagRecorderNode(parameter_overrides=overrides)
        rclpy.spin(node)
    except StartupError as exc:
        print(f'pwl_bag record: {exc}', file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code
