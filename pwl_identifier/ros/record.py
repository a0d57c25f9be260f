"""ROS 2 node ``pwl_bag_recorder``: record topics, as received (raw CDR), into a rosbag2 MCAP bag.

Run: ``pwl_bag record OUT.mcap [topics...]`` (or ``ros2 run pwl_identifier pwl_bag record ...``).

- Topics are resolved against the node's namespace (relative names by default: the four sample
  topics, ``pwl_identifier_node/estimate``, ``pwl_sim_node/truth`` and ``/diagnostics``).
- A topic is subscribed once a publisher of it appears, with its type (for the project's topics
  the type of the topic table, :data:`.format.TOPIC_TYPES`: publishers of another type are
  reported as a type mismatch at ERROR and in the final line, never recorded instead) and a QoS
  matching the publishers' offers (reliable if all publishers are, transient local if all are,
  as rosbag2 does), raw: the bytes are written as received, never deserialised. The offered
  profiles are stored in the channel's ``offered_qos_profiles``.
- Log time = the node's clock at reception (``use_sim_time`` honoured), publish time = the
  middleware's source timestamp.
- Every ``flush_period`` seconds the chunk in progress is written to the file, so a hard kill
  loses at most that long; ``pwl_bag recover`` salvages such a file. On SIGINT/SIGTERM (at any
  moment, start-up included) the messages still queued are written and the file is finished
  (summary, Statistics, ``rosbag2`` metadata); exit status 0. The final line
  ``wrote N messages ...; lost L, left in the backlog B`` says how many messages never reached
  the recorder (gaps in the publication sequence numbers of a topic's only publisher, and the
  middleware's message-lost events) and how many were still queued at the end and not written
  (0 and 0 when none).
"""
from __future__ import annotations

import importlib
import os
import sys

import rclpy
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType)
from rclpy.event_handler import SubscriptionEventCallbacks, UnsupportedEventTypeError
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)
from rclpy.signals import SignalHandlerOptions

from pwl_identifier.errors import StartupError
from pwl_identifier.ros.node_runner import run_node
from pwl_identifier.io.bag.format import BagError, QosProfile, expected_type
from pwl_identifier.ros.stop import StopRequest
from pwl_identifier.io.bag.writer import BagDirectoryWriter, BagWriter

__all__ = ['BagRecorderNode', 'DEFAULT_TOPICS', 'NODE_NAME', 'main', 'message_class']

NODE_NAME = 'pwl_bag_recorder'
#: Depth of each subscription's queue (KEEP_LAST).
QUEUE_DEPTH = 1000
#: What ``pwl_bag record`` records by default (relative names resolve in the node's namespace).
DEFAULT_TOPICS = ('acceleration', 'velocity', 'displacement', 'force',
                  'pwl_identifier_node/estimate', 'pwl_sim_node/truth', '/diagnostics')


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


def _matching_qos(offers: list) -> QoSProfile:
    """The subscription QoS matching every offered profile, as rosbag2 chooses it: reliable
    if all publishers are, transient local if all are; keep last :data:`QUEUE_DEPTH`."""
    reliable = all(q.reliability == ReliabilityPolicy.RELIABLE for q in offers)
    latched = all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offers)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=QUEUE_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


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
        if p['storage_layout'] not in ('file', 'dir'):
            raise StartupError("parameter 'storage_layout' must be file or dir, "
                               f"got '{p['storage_layout']}'")
        if p['storage_layout'] == 'file' and (out.endswith(os.sep) or os.path.isdir(out)):
            raise StartupError(f"parameter 'output': {out} is a directory")
        try:
            if p['storage_layout'] == 'dir':
                self._writer = BagDirectoryWriter(
                    out, chunk_size=p['chunk_size'], compression=p['compression'],
                    max_bag_size=p['max_bag_size'], max_bag_duration=p['max_bag_duration'])
            else:
                self._writer = BagWriter(out, chunk_size=p['chunk_size'],
                                         compression=p['compression'])
        except BagError as e:
            raise StartupError(f"parameter 'output': {e}") from None
        self.output = out
        self._subs = {}
        self.counts: dict[str, int] = {}
        #: messages lost before the recorder took them, per topic: gaps in the publication
        #: sequence numbers of a topic's only publisher, plus the middleware's message-lost
        #: events (where the rmw reports them)
        self.lost: dict[str, int] = {}
        self._last_seq: dict[str, int] = {}
        self._single_publisher: set = set()
        #: messages still queued at the end and not written (see :meth:`drain`)
        self.backlog = 0
        #: topic -> types seen on it that are not recorded (type mismatch)
        self.mismatched: dict[str, list] = {}
        self._since_flush = 0
        self._discover()
        self._discovery_timer = self.create_timer(p['discovery_period'], self._discover)
        self._flush_timer = self.create_timer(p['flush_period'], self._flush)
        self.get_logger().info(f'recording to {out}: {", ".join(sorted(self._wanted))}')

    def _declare(self) -> dict:
        def desc(text, **rng):
            return ParameterDescriptor(description=text, **rng)

        self.declare_parameter('output', '', desc(
            'The .mcap file to write (overwritten), or with storage_layout dir the rosbag2 '
            'directory to create.', read_only=True))
        self.declare_parameter('storage_layout', 'file', desc(
            "file: one .mcap file; dir: a rosbag2 directory (metadata.yaml + NAME_0.mcap ..., "
            "what `ros2 bag record` makes).", read_only=True))
        self.declare_parameter('max_bag_size', 0, desc(
            'With storage_layout dir: bytes per file before a new one is started (0: no split).',
            read_only=True, integer_range=[IntegerRange(from_value=0, to_value=1 << 62, step=1)]))
        self.declare_parameter('max_bag_duration', 0.0, desc(
            'With storage_layout dir: seconds per file before a new one is started (0: no '
            'split).', read_only=True,
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=1e9)]))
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
                'storage_layout': self.get_parameter('storage_layout').value,
                'max_bag_size': self.get_parameter('max_bag_size').value,
                'max_bag_duration': self.get_parameter('max_bag_duration').value,
                'topics': list(topics or []),
                'chunk_size': self.get_parameter('chunk_size').value,
                'compression': self.get_parameter('compression').value,
                'flush_period': self.get_parameter('flush_period').value,
                'discovery_period': self.get_parameter('discovery_period').value}

    # ------------------------------------------------------------------ discovery
    def _discover(self):
        self._single_publisher = {t for t, sub in self._subs.items()
                                  if sub is not None and sub.get_publisher_count() == 1}
        missing = [t for t in self._wanted if t not in self._subs]
        if not missing:
            return
        types = dict(self.get_topic_names_and_types())
        for topic in missing:
            if topic in types:
                self._try_subscribe(topic, types[topic])

    def _try_subscribe(self, topic: str, offered: list) -> None:
        """Subscribe to ``topic`` (offered with the types ``offered``) once it has publishers
        of the type to record: add its channel with the publishers' QoS profiles; a type that
        is not installed is reported once and the topic left out."""
        pubs = self.get_publishers_info_by_topic(topic)
        if not pubs:
            return
        type_name = self._choose_type(topic, offered, pubs)
        if type_name is None:
            return
        try:
            cls = message_class(type_name)
        except BagError as e:
            self.get_logger().error(f'{topic}: {e}; not recorded')
            self._subs[topic] = None
            return
        # QoS from the publishers of the recorded type only
        offers = [p.qos_profile for p in pubs if p.topic_type == type_name] \
            or [p.qos_profile for p in pubs]
        qos = _matching_qos(offers)
        try:
            recorded = [QosProfile.from_any(q) for q in offers]
        except BagError:
            recorded = [QosProfile.from_any(qos)]
        self._writer.add_channel(topic, type_name, recorded)
        self.counts[topic] = 0
        self._subs[topic] = self._subscribe(topic, cls, qos)
        reliable = qos.reliability == ReliabilityPolicy.RELIABLE
        latched = qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
        self.get_logger().info(
            f'subscribed to {topic} [{type_name}] '
            f"({'reliable' if reliable else 'best effort'}, "
            f"{'transient local' if latched else 'volatile'})")

    def _subscribe(self, topic: str, cls, qos: QoSProfile):
        """A raw subscription to ``topic`` that writes each message (:meth:`_on_message`) and
        counts the middleware's message-lost events in :attr:`lost` where the rmw has them."""
        def cb(data, info):
            self._on_message(topic, data, info)

        def on_lost(status):
            self.lost[topic] = self.lost.get(topic, 0) + int(status.total_count_change)

        try:
            events = SubscriptionEventCallbacks(message_lost=on_lost)
            return self.create_subscription(cls, topic, cb, qos, raw=True,
                                            event_callbacks=events)
        except UnsupportedEventTypeError:    # an rmw without the message-lost event
            return self.create_subscription(cls, topic, cb, qos, raw=True)

    def _choose_type(self, topic: str, offered: list, pubs) -> str | None:
        """The type to record ``topic`` as, or None (not yet: only wrong-typed publishers).

        A topic of the project's topic table (:data:`.format.TOPIC_TYPES`) is recorded as its
        type only: publishers of another type are reported once, at ERROR, and never recorded
        in its place. Another topic offered with several types is recorded as the first one,
        with a warning naming the others.
        """
        want = expected_type(topic)
        if want is None:
            if len(offered) > 1:
                self._report_mismatch(topic, offered[1:], f'recording it as {offered[0]}')
            return offered[0]
        others = [t for t in offered if t != want]
        if others:
            n = sum(p.topic_type in others for p in pubs)
            self._report_mismatch(
                topic, others, f'{n} publisher(s) of the wrong type; the topic table gives '
                f'{want}, which is what is recorded')
        return want if want in offered else None

    def _report_mismatch(self, topic: str, types: list, what: str) -> None:
        new = [t for t in types if t not in self.mismatched.setdefault(topic, [])]
        if new:
            self.mismatched[topic].extend(new)
            self.get_logger().error(
                f"type mismatch on {topic}: published as {', '.join(new)} ({what}); "
                'those messages are not recorded')

    def _on_message(self, topic, data, info):
        now = self.get_clock().now().nanoseconds
        pub = 0
        if isinstance(info, dict):
            pub = int(info.get('source_timestamp', 0) or 0)
            seq = info.get('publication_sequence_number')
            if seq and topic in self._single_publisher:
                # one publisher: its sequence numbers are consecutive; a jump is a loss
                last = self._last_seq.get(topic)
                if last is not None and seq > last + 1:
                    self.lost[topic] = self.lost.get(topic, 0) + (seq - last - 1)
                self._last_seq[topic] = seq
        self._writer.write(topic, data, max(0, now), pub if pub > 0 else max(0, now))
        self.counts[topic] += 1
        self._since_flush += 1

    def take_pending(self, limit: int = QUEUE_DEPTH) -> int:
        """Take and write up to ``limit`` queued messages per topic straight from the
        subscriptions (no executor round trip per message: what keeps the recorder ahead of
        thousands of messages per second); returns how many were taken."""
        taken = 0
        for topic, sub in self._subs.items():
            if sub is None:
                continue
            for _ in range(limit):
                try:
                    with sub.handle:
                        got = sub.handle.take_message(sub.msg_type, sub.raw)
                except Exception:  # noqa: BLE001 - InvalidHandle: destroyed meanwhile
                    break
                if got is None:
                    break
                self._on_message(topic, *got)
                taken += 1
        return taken

    def _flush(self):
        if self._since_flush:
            self._writer.flush()
            self._since_flush = 0

    @property
    def subscribed(self) -> list[str]:
        """Topics subscribed so far."""
        return sorted(t for t, s in self._subs.items() if s is not None)

    def drain(self) -> None:
        """After a stop: write what the subscriptions hold (at most their depth each, all that
        can have been queued at the stop), then count in :attr:`backlog`, without writing,
        what is still queued (arrived meanwhile, from publishers still running)."""
        self.take_pending(QUEUE_DEPTH)
        for sub in self._subs.values():
            for _ in range(QUEUE_DEPTH if sub is not None else 0):
                try:
                    with sub.handle:
                        if sub.handle.take_message(sub.msg_type, sub.raw) is None:
                            break
                except Exception:  # noqa: BLE001 - InvalidHandle: destroyed meanwhile
                    break
                self.backlog += 1

    def summary(self) -> str:
        """The final ``wrote N messages ...`` line, with what was lost or not written."""
        w = self._writer_closed
        lost = sum(self.lost.values())
        per = ', '.join(f'{t}: {n}' for t, n in sorted(self.counts.items()))
        text = (f'wrote {w.message_count} messages to {self.output} ({per}); lost {lost}, '
                f'left in the backlog {self.backlog}')
        if lost:
            text += ' [' + ', '.join(f'{t}: {n}' for t, n in sorted(self.lost.items()) if n) \
                + ']'
        if self.mismatched:
            text += '; not recorded (type mismatch): ' + ', '.join(
                f"{t} [{', '.join(ts)}]" for t, ts in sorted(self.mismatched.items()))
        return text

    def destroy_node(self):
        w = getattr(self, '_writer', None)
        if w is not None:
            self._writer = None
            w.close()
            self._writer_closed = w
            text = self.summary()
            if self.context.ok():
                self.get_logger().info(text)
            else:   # the context (and /rosout) is gone
                print(f'[{NODE_NAME}] {text}', file=sys.stderr)
        return super().destroy_node()


def main(args=None, output: str | None = None, topics=None, stop: StopRequest | None = None,
         **params) -> int:
    """Run the recorder until SIGINT/SIGTERM; ``output``/``topics``/``params`` override
    parameters (as ``pwl_bag record`` passes them).

    SIGINT and SIGTERM only set a flag (``stop``, installed here unless the caller installed
    it earlier): the loop then stops between two callbacks, takes what the subscriptions
    still hold, and finishes the file; exit status 0. rclpy's own signal handlers are not
    installed, so no signal shuts the context down under a running executor.
    """
    own = stop is None
    if own:
        stop = StopRequest().install()
    try:
        return _run(args, output, topics, stop, params)
    finally:
        if own:
            stop.restore()


def _run(args, output, topics, stop: StopRequest, params) -> int:
    if stop:
        print(f'pwl_bag record: stopped before recording started (signal {stop.signal})',
              file=sys.stderr)
        return 0
    overrides = []
    if output is not None:
        overrides.append(Parameter('output', Parameter.Type.STRING, output))
    if topics:
        overrides.append(Parameter('topics', Parameter.Type.STRING_ARRAY, list(topics)))
    for k, v in params.items():
        if v is not None:
            overrides.append(Parameter(k, value=v))

    def record(node) -> None:
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        try:
            while not stop and rclpy.ok():
                executor.spin_once(timeout_sec=0.1)
                node.take_pending()
            node.drain()
        finally:
            executor.shutdown(timeout_sec=0)

    return run_node('pwl_bag record', lambda: BagRecorderNode(parameter_overrides=overrides),
                    args, run=record, signal_handler_options=SignalHandlerOptions.NO)
