"""ROS 2 node ``pwl_bag_player``: publish a bag's recorded bytes with the recorded timing.

Run: ``pwl_bag play BAG [--rate R | --fast] [--loop] [--topics ...]``.

- One publisher per recorded topic (its recorded name), with the recorded QoS (the first offered
  profile: reliability and durability kept, keep-last history deep enough for 1 s of samples),
  publishing the recorded CDR bytes as they are (no deserialisation).
- Timing: message ``i`` goes out at ``start + (log_time_i - log_time_0) / rate`` (wall clock).
- ``--fast``: waits until every sample topic of the bag (or ``--wait-for``) has a subscriber,
  then publishes as fast as the readers take the messages, capped at ``max_rate`` messages per
  second, reliable QoS. When a reader publishes its progress on ``input_progress`` next to the
  sample topics (``pwl_identifier_node`` does; :mod:`pwl_identifier.stream.flow`), at most half its
  keep-last depth (and at most ``depth``) of messages per sample topic are in flight, and at the
  end what it did not take is counted ("not delivered"): lossless into a slower reader.
  Without such a reader, after every ``burst`` messages it waits until all of them are
  acknowledged (``wait_for_all_acked``); DDS acknowledges a sample once it is in the reader's
  queue, not once the application took it, so a keep-last subscriber that falls behind by more
  than its depth would still lose messages (the cap bounds that). With Fast DDS the player's
  writers use a 5 ms heartbeat period (a profile of its own, unless
  ``FASTRTPS_DEFAULT_PROFILES_FILE`` is set), otherwise an acknowledgement can take up to the
  default 3 s heartbeat.
- ``--wait-for TOPIC...``: wait for subscribers on these topics first (in any mode).
- ``--loop`` replays until stopped (sample times then jump back; the identifier resets).
- ``--clock [HZ]``: also publish ``/clock`` (``rosgraph_msgs/msg/Clock``, best effort, keep
  last 1, as ``ros2 bag play --clock``) at HZ (default 40) with the playback time: the bag's log
  time advancing at ``rate`` (with ``--fast``: the log time of the message just published).
  Nodes started with ``use_sim_time:=true`` then run on the bag's time.
- SIGINT/SIGTERM stop it cleanly.
"""
from __future__ import annotations

import time

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from pwl_identifier.io import cdr
from pwl_identifier.ros.dds_profile import writer_heartbeat_profile
from pwl_identifier.errors import StartupError
from pwl_identifier.stream.flow import PROGRESS_TOPIC, FlowControl
from pwl_identifier.ros.node_runner import run_node
from pwl_identifier.io.bag.format import SAMPLE_TOPICS, BagError
from pwl_identifier.io.bag.file_reader import BagReader, match_topic
from pwl_identifier.io.bag.reader import open_bag
from pwl_identifier.ros.record import message_class

__all__ = ['BagPlayerNode', 'NODE_NAME', 'main']

NODE_NAME = 'pwl_bag_player'


class BagPlayerNode(Node):
    """Loads a bag and publishes it (see :meth:`play`)."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        p = self._declare()
        if not p['bag']:
            raise StartupError("parameter 'bag' (the .mcap file to play) is required")
        self.settings = p
        try:
            reader = open_bag(p['bag'])
        except BagError as e:
            raise StartupError(str(e)) from None
        try:
            self._pubs = self._create_publishers(reader, [t for t in p['topics'] if t.strip()])
            counts = reader.message_counts()
            self._count = sum(counts.get(t, 0) for t in self._pubs)
            first = next(iter(reader.iter_messages(list(self._pubs))), None)
        except BagError as e:
            reader.close()
            raise StartupError(str(e)) from None
        except StartupError:
            reader.close()
            raise
        if first is None:
            reader.close()
            raise StartupError(f"{p['bag']} holds no messages on the selected topics")
        # messages are streamed from the (memory-mapped) bag while playing, chunk by chunk
        self._reader = reader
        self._t0 = first[2]
        self._wait_topics = self._select_wait_topics([t for t in p['wait_for'] if t.strip()])
        self.published = 0
        self._clock_pub = None
        self._clock_next = 0.0
        if p['clock'] > 0:
            self._clock_pub = self.create_publisher(Clock, '/clock', QoSProfile(
                history=HistoryPolicy.KEEP_LAST, depth=1,
                reliability=ReliabilityPolicy.BEST_EFFORT))
        self.get_logger().info(
            f"playing {self._count} messages of {p['bag']} on "
            f"{', '.join(sorted(self._pubs))} "
            + ('as fast as subscribers take them' if p['fast'] else f"at rate {p['rate']}"))

    def _create_publishers(self, reader: BagReader, wanted: list[str]) -> dict:
        """One publisher per recorded topic matching ``wanted`` (all when empty): topic ->
        publisher, with the recorded type and QoS (:meth:`_qos`)."""
        chans = {cid: ch for cid, ch in reader.channels.items()
                 if not wanted or any(match_topic(ch.topic, w) for w in wanted)}
        if not chans:
            raise StartupError(f"parameter 'topics': none of {', '.join(wanted)} is in "
                               f"{reader.path} (it has {', '.join(sorted(reader.topics()))})")
        pubs = {}
        for cid, ch in chans.items():
            try:
                cls = message_class(reader.type_of(cid))
            except BagError as e:
                raise StartupError(f'{ch.topic}: {e}') from None
            pubs[ch.topic] = self.create_publisher(cls, ch.topic, self._qos(reader, ch.topic))
        return pubs

    def _select_wait_topics(self, waits: list[str]) -> list[str]:
        """The played topics that need a subscriber before playing: those matching ``waits``,
        by default the sample topics."""
        if not waits:
            return [t for t in self._pubs if any(match_topic(t, s) for s in SAMPLE_TOPICS)]
        topics = [t for t in self._pubs if any(match_topic(t, w) for w in waits)]
        if not topics:
            raise StartupError(f"parameter 'wait_for': none of {', '.join(waits)} is played "
                               f"(playing {', '.join(sorted(self._pubs))})")
        return topics

    def _declare(self) -> dict:
        def desc(text, **kw):
            return ParameterDescriptor(description=text, read_only=True, **kw)

        self.declare_parameter('bag', '', desc(
            'The bag to play: an .mcap file or a rosbag2 directory.'))
        self.declare_parameter('rate', 1.0, desc(
            'Playback speed factor (2 = twice as fast as recorded).',
            floating_point_range=[FloatingPointRange(from_value=1e-3, to_value=1e6)]))
        self.declare_parameter('fast', False, desc(
            'Publish as fast as subscribers acknowledge, after they have subscribed.'))
        self.declare_parameter('loop', False, desc('Replay until stopped.'))
        self.declare_parameter('topics', Parameter.Type.STRING_ARRAY, desc(
            'Topics to play (recorded or relative names); empty: all.'))
        self.declare_parameter('wait_for', Parameter.Type.STRING_ARRAY, desc(
            'Topics that must have a subscriber before playing starts; empty: none, or with '
            'fast the sample topics.'))
        self.declare_parameter('wait_timeout', 30.0, desc(
            'Seconds to wait for subscribers (fast or wait_for) before giving up.',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=86400.0)]))
        self.declare_parameter('burst', 100, desc(
            'With fast: messages published between two waits for acknowledgement.',
            integer_range=[IntegerRange(from_value=1, to_value=1_000_000, step=1)]))
        self.declare_parameter('max_rate', 2000.0, desc(
            'With fast: most messages per second (all topics together).',
            floating_point_range=[FloatingPointRange(from_value=1.0, to_value=1e7)]))
        self.declare_parameter('clock', 0.0, desc(
            'Publish /clock (the playback time) at this frequency, Hz; 0: no clock.',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=1e4)]))
        self.declare_parameter('depth', 1000, desc(
            'Keep-last depth of every publisher.',
            integer_range=[IntegerRange(from_value=1, to_value=1_000_000, step=1)]))

        def arr(name):
            try:
                return list(self.get_parameter(name).value or [])
            except Exception:  # noqa: BLE001 - unset STRING_ARRAY
                return []

        return {k: self.get_parameter(k).value for k in
                ('bag', 'rate', 'fast', 'loop', 'wait_timeout', 'burst', 'max_rate',
                 'depth', 'clock')} | \
            {'topics': arr('topics'), 'wait_for': arr('wait_for')}

    def _qos(self, reader: BagReader, topic: str) -> QoSProfile:
        try:
            offers = reader.qos(topic)
        except BagError:
            offers = []
        reliable = self.settings['fast'] or not offers or \
            offers[0].reliability in ('reliable', 'system_default', 'unknown')
        latched = bool(offers) and offers[0].durability == 'transient_local'
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=self.settings['depth'],
                          reliability=ReliabilityPolicy.RELIABLE if reliable
                          else ReliabilityPolicy.BEST_EFFORT,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                          else DurabilityPolicy.VOLATILE)

    # ------------------------------------------------------------------ playing
    def _publish_clock(self, bag_ns: int) -> None:
        now = time.monotonic()
        if self._clock_pub is None or now < self._clock_next:
            return
        self._clock_next = now + 1.0 / self.settings['clock']
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(max(0, int(bag_ns)), 1_000_000_000)
        self._clock_pub.publish(msg)

    def _sleep_until(self, t: float, clock=None) -> bool:
        """Sleep until monotonic ``t``; ``clock=(start, t0, rate)`` publishes /clock meanwhile."""
        while True:
            if not self.context.ok():
                return False
            now = time.monotonic()
            if clock is not None:
                start, t0, rate = clock
                self._publish_clock(t0 + int((min(now, t) - start) * rate * 1e9))
            d = t - now
            if d <= 0:
                return True
            step = min(d, 0.05)
            if self._clock_pub is not None:
                step = min(step, 1.0 / self.settings['clock'])
            time.sleep(step)

    def _wait_subscribers(self) -> bool:
        deadline = time.monotonic() + self.settings['wait_timeout']
        while self.context.ok():
            missing = [t for t in self._wait_topics if self._pubs[t].get_subscription_count() == 0]
            if not missing:
                return True
            if time.monotonic() > deadline:
                raise StartupError('no subscriber appeared within '
                                   f"{self.settings['wait_timeout']} s on "
                                   + ', '.join(missing))
            time.sleep(0.05)
        return False

    def _all_acked(self, timeout_s: float = 10.0) -> bool:
        """Wait until every publisher's messages are acknowledged; False when stopped."""
        deadline = time.monotonic() + timeout_s
        for topic, pub in self._pubs.items():
            while self.context.ok():
                if pub.wait_for_all_acked(Duration(seconds=0.1)):
                    break
                if time.monotonic() > deadline:
                    self.get_logger().warning(f'{topic}: messages not acknowledged within '
                                              f'{timeout_s} s; going on')
                    break
            if not self.context.ok():
                return False
        return True

    # ------------------------------------------------------------------ flow control
    def _setup_flow(self) -> None:
        """Fast mode: pace by the readers' progress (:mod:`pwl_identifier.stream.flow`) when they
        publish it on ``input_progress`` next to the sample topics."""
        from sensor_msgs.msg import JointState
        self._flow_topics = {t for t in self._pubs
                             if any(match_topic(t, s) for s in SAMPLE_TOPICS)}
        self._flow = None
        if not self._flow_topics:
            return
        ns = sorted(self._flow_topics)[0].rsplit('/', 1)[0]
        self._progress_topic = f'{ns}/{PROGRESS_TOPIC}'
        self._flow = FlowControl(self.settings['depth'], per_stamp=len(self._flow_topics))
        self._progress_sub = self.create_subscription(
            JointState, self._progress_topic, self._on_progress,
            QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE))
        deadline = time.monotonic() + 1.0       # readers' progress publishers may come later
        while self.context.ok() and time.monotonic() < deadline and not self._flow_readers():
            rclpy.spin_once(self, timeout_sec=0.02)
        self.get_logger().info(
            f'paced by the progress of {self._flow.n_readers} reader(s) on '
            f'{self._progress_topic}' if self._flow.n_readers else
            f'no reader publishes {self._progress_topic}: paced by DDS acknowledgements '
            '(lossless only for keep-all subscribers or ones deep enough for the run)')

    def _on_progress(self, msg) -> None:
        stamp = cdr.time_to_ns(msg.header.stamp.sec, msg.header.stamp.nanosec) \
            if msg.name else None
        depth = int(min(msg.effort)) if len(msg.effort) else None
        self._flow.on_progress(msg.header.frame_id, stamp, depth, time.monotonic())

    def _flow_readers(self) -> int:
        self._flow.set_reader_count(self.count_publishers(self._progress_topic))
        return self._flow.n_readers

    def _wait_credit(self) -> bool:
        """Spin until one more sample message may go out; False when stopped."""
        checked = time.monotonic()
        while not self._flow.may_send():
            if not self.context.ok():
                return False
            rclpy.spin_once(self, timeout_sec=0.005)
            if time.monotonic() - checked > 0.1:
                checked = time.monotonic()
                if not self._flow_readers():
                    break
        return self.context.ok()

    def _drain(self, timeout_s: float = 10.0) -> None:
        """Wait for the readers to take what is in flight; report what they did not."""
        deadline = time.monotonic() + timeout_s
        while self.context.ok() and self._flow.in_flight() and time.monotonic() < deadline:
            rclpy.spin_once(self, timeout_sec=0.01)
            self._flow_readers()
        lost = self._flow.restart()
        self.not_delivered += lost
        if lost:
            self.get_logger().warning(
                f'{lost} of {self._flow.sent} sample messages not delivered: not taken by '
                f'{self._flow.n_readers} reader(s) within {timeout_s:g} s')

    def play(self) -> int:
        """Publish the bag (once, or until stopped with ``loop``); messages published."""
        fast = self.settings['fast']
        self.not_delivered = 0
        if (fast or self.settings['wait_for']) and not self._wait_subscribers():
            return self.published
        if fast:
            self._setup_flow()
        topics = list(self._pubs)
        while self.context.ok():
            messages = self._reader.iter_messages(topics)
            if not (self._play_fast(messages) if fast else self._play_timed(messages)):
                return self.published         # stopped
            self._end_pass(self._flow if fast else None)
            if not self.settings['loop']:
                break
        return self.published

    def _play_timed(self, messages) -> bool:
        """Publish ``messages`` with the recorded timing (scaled by ``rate``), with /clock
        meanwhile; False when stopped."""
        t0, rate = self._t0, self.settings['rate']
        start = time.monotonic()
        clock = (start, t0, rate)
        for topic, _type, lt, data in messages:
            if not self._sleep_until(start + (lt - t0) * 1e-9 / rate, clock=clock):
                return False
            if not self._publish(topic, lt, data):
                return False
        return True

    def _play_fast(self, messages) -> bool:
        """Publish ``messages`` as fast as the readers take them (capped at ``max_rate``):
        sample topics paced by the readers' progress when they publish it, the others (or
        all, without such readers) acknowledged every ``burst`` messages; False when
        stopped."""
        flow, burst = self._flow, self.settings['burst']
        gap = 1.0 / self.settings['max_rate']
        start = time.monotonic()
        since_ack = 0
        for i, (topic, _type, lt, data) in enumerate(messages):
            paced = flow is not None and flow.n_readers and topic in self._flow_topics
            if paced:
                if not self._wait_credit():
                    return False
            elif since_ack >= burst:
                if not self._all_acked():
                    return False
                since_ack = 0
            due = start + i * gap
            if due - time.monotonic() > 0.002 and not self._sleep_until(due):
                return False
            if not self._publish(topic, lt, data):
                return False
            since_ack += 1
            if paced:
                stamp = cdr.header_stamp_ns(data)
                if stamp is not None:
                    flow.on_sent(stamp)
        return True

    def _publish(self, topic: str, log_time: int, data: bytes) -> bool:
        """Publish one recorded message (and /clock when due); False when stopped."""
        if not self.context.ok():
            return False
        self._publish_clock(log_time)
        self._pubs[topic].publish(data)
        self.published += 1
        return True

    def _end_pass(self, flow: FlowControl | None) -> None:
        """After a pass over the bag: let the readers take what is in flight, count what
        they did not, and wait for the acknowledgements."""
        if flow is not None and flow.n_readers:
            self._drain()
        if flow is not None:            # in flight when the last reader left
            self.not_delivered += flow.not_delivered
            flow.not_delivered = 0
        self._all_acked()

    def destroy_node(self):
        r = getattr(self, '_reader', None)
        if r is not None:
            self._reader = None
            r.close()
        return super().destroy_node()


def main(args=None, **params) -> int:
    """Run the player (``params`` override parameters, as ``pwl_bag play`` passes them)."""
    with writer_heartbeat_profile():
        return _main(args, **params)


def _main(args=None, **params) -> int:
    overrides = []
    for k, v in params.items():
        if v is None:
            continue
        if isinstance(v, (list, tuple)):
            overrides.append(Parameter(k, Parameter.Type.STRING_ARRAY, list(v)))
        else:
            overrides.append(Parameter(k, value=v))
    return run_node('pwl_bag play', lambda: BagPlayerNode(parameter_overrides=overrides), args,
                    run=_play)


def _play(node) -> None:
    node.play()
    lost = getattr(node, 'not_delivered', 0)
    node.get_logger().info(f'published {node.published} messages'
                           + (f', {lost} not delivered' if lost else ''))
