"""``pwl_sim_node``: publish a simulation on the four sample topics and ``~/truth``.

Usage (a real Jazzy install: ``ros2 run pwl_identifier pwl_sim_node --ros-args ...``)::

    pwl_sim_node --ros-args --params-file config/sdof_paper.yaml [-p realtime:=false]

Parameters (all declared with descriptors and ranges, checked at start; an invalid one stops the
node with a message naming it and exit code 2): the system description and its true values
(``dofs``, ``links``, ``forced``, ``<link>.between``, ``<link>.spring``, ``<dof>.m``,
``<link>.c``, ``<link>.k1``/``k2``/``xs`` or ``<link>.k``), the excitation of every forced DOF
(``excitation.<dof>.type`` and that kind's parameters, :mod:`pwl_sim.excitation`), the initial
conditions ``initial.<dof>.x`` / ``initial.<dof>.v``, and the settings of
:data:`pwl_sim.params.SETTINGS` (``rate_hz``, ``duration``, ``substeps``, ``noise``,
``noise_window``, ``seed``, ``samples_per_message``, ``realtime``, ``wait_for_subscribers``,
``exit_when_done``, ``start_time``, ``locate_knots``, ``blas_threads``, ``depth``). Parameters
cannot change at run time.

``realtime: false`` publishes as fast as the readers take the messages, without loss: when a
reader publishes its progress on ``input_progress`` (``pwl_identifier_node`` does; see
:mod:`pwl_identifier.stream.flow`), at most half its keep-last depth (and at most ``depth``, one
second's worth) of messages are in flight, and what it never took is counted ("not
delivered"); with no such reader, the node sends ``depth`` messages, waits until every
subscriber acknowledged them, then sends the next ``depth`` (lossless only for a subscriber
that keeps all, or enough, of its history). ``wait_for_subscribers`` counts subscribers on
*every* sample topic.

Topics: ``acceleration``, ``velocity``, ``displacement``, ``force``
(``trajectory_msgs/msg/JointTrajectory``, reliable, keep-last with a depth of ``depth``
messages, by default five seconds'), ``~/truth`` (``sensor_msgs/msg/JointState``, transient
local, published once).
"""
from __future__ import annotations

import math
import sys
import time
from collections import deque

from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from pwl_identifier.ros.dds_profile import writer_heartbeat_profile
from pwl_identifier.errors import StartupError
from pwl_identifier.stream.flow import PROGRESS_TOPIC, FlowControl
from pwl_identifier.ros.node_help import DESCRIPTION_PARAMETERS, REQUIRED, Text, parameters_help
from pwl_identifier.ros.node_runner import run_node
from pwl_identifier.ros.parameters import declare, declare_description, descriptor
from pwl_identifier.method.springs import spring_kinds, spring_type
from pwl_identifier.method.system import DescriptionError, SystemDescription
from pwl_identifier.threads import limit_blas_threads

from .excitation import KINDS, ExcitationError
from .messages import SAMPLE_TOPICS, encode_messages, truth_layout
from .params import (INITIAL_LIMIT, SETTINGS, SimSettings, check_setting,
                     simulator_from_parameters)
from .simulation import SimulationError

NODE_NAME = 'pwl_sim_node'
_ACK_TIMEOUT = Duration(seconds=0.2)
_FINAL_ACK_TIMEOUT_S = 10.0
_PROGRESS_GRACE_S = 1.0      # fast mode: wait this long for the readers' progress publishers
_BATCH_SECONDS = 0.05        # simulate this much at a time (then split into messages)
_LIST_KEYS = {'frequencies', 'phases'}


class SimulationDone(Exception):
    """Raised from a callback when everything is published and ``exit_when_done`` is true."""


def _float_desc(description, lo=None, hi=None):
    d = ParameterDescriptor(description=description)
    if lo is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi),
                                                     step=0.0)]
    return d


class SimNode(Node):
    """The simulator node: one :class:`pwl_sim.Simulator`, four publishers and the truth."""

    def __init__(self):
        super().__init__(NODE_NAME)
        self._declared: list[str] = []
        flat, desc, settings = self._read_parameters()
        self.desc = desc
        self.settings = settings
        limit_blas_threads(settings.blas_threads)
        try:
            self.sim = simulator_from_parameters(flat, desc, settings)
        except (DescriptionError, ExcitationError, SimulationError) as exc:
            raise StartupError(str(exc)) from None
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._create_publishers(settings.qos_depth)
        self._start_ns = int(round(settings.start_time * 1e9))
        self._publish_truth()
        self._init_pacing(settings)
        period = self._spm / settings.rate_hz if settings.realtime else 0.0
        self._timer = self.create_timer(min(period, 0.1) if settings.realtime else 0.001,
                                        self._tick)
        self._log_start()

    def _create_publishers(self, depth: int) -> None:
        """The sample topics (reliable, keep-last ``depth``) and ``~/truth`` (transient
        local)."""
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        self._pubs = {topic: self.create_publisher(JointTrajectory, topic, qos)
                      for topic in SAMPLE_TOPICS}
        truth_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                               reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self._truth_pub = self.create_publisher(JointState, '~/truth', truth_qos)

    def _init_pacing(self, settings: SimSettings) -> None:
        """The publishing state: the queue, the counters, and the fast mode's flow control."""
        depth = settings.qos_depth
        self._n_total = settings.n_samples
        self._spm = settings.samples_per_message
        self._queue: deque = deque()          # (stamp_ns, {topic: bytes}) ready to publish
        self._generated = 0                   # samples simulated
        self._published_msgs = 0
        self._published_samples = 0
        self._batch = self._spm * max(1, math.ceil(_BATCH_SECONDS * settings.rate_hz / self._spm))
        self._since_ack = 0
        # fast mode: bursts of exactly `depth` messages once the previous burst is acknowledged.
        # No unacknowledged message is ever pushed out of the keep-last history, and a writer
        # whose history is full sends a heartbeat at once (Fast DDS), so the acknowledgements
        # come in milliseconds instead of at the next periodic heartbeat (3 s).
        self._ack_every = depth
        self._waiting_ack = False
        # fast mode, lossless: paced by what the readers report as taken
        # (pwl_identifier.stream.flow)
        self._flow = FlowControl(depth)
        self._flow_mode: bool | None = None       # None: not decided yet
        self._readers_checked = -1.0
        self._drain_deadline: float | None = None
        self._not_delivered = 0
        if not settings.realtime:
            self._progress_sub = self.create_subscription(
                JointState, PROGRESS_TOPIC, self._on_progress,
                QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                           reliability=ReliabilityPolicy.RELIABLE))
        self._t_wall0: float | None = None
        self._finished = False
        self._need = settings.subscribers_needed

    def _log_start(self) -> None:
        desc, settings = self.desc, self.settings
        self.get_logger().info(
            f'{desc.n_dofs} DOF(s) {list(desc.dofs)}, forced {list(desc.forced)}; '
            f'{settings.rate_hz:g} Hz, {self.sim.substeps} RK4 substeps'
            f"{'' if settings.locate_knots else ' (plain)'}, "
            f'duration {settings.duration:g} s'
            f"{' (until stopped)' if not settings.duration else ''}"
            f', {self._spm} samples/message, '
            f"{'real time' if settings.realtime else 'as fast as subscribers take it'}"
            + (f', waiting for {self._need} subscriber(s)' if self._need else ''))

    # ------------------------------------------------------------------ parameters
    def _declare(self, name, value, d):
        v = declare(self, name, value, d, StartupError)
        self._declared.append(name)
        return v

    def _read_parameters(self):
        overrides = dict(getattr(self, '_parameter_overrides', {}) or {})
        flat = declare_description(self._declare, StartupError)
        self._declare_truth(flat)
        try:
            desc = SystemDescription.from_parameters(flat)
            desc.require_truth('pwl_sim_node')
        except DescriptionError as exc:
            raise StartupError(str(exc)) from None
        settings = self._declare_settings(flat)
        for dof in desc.forced:
            self._declare_excitation(flat, dof)
        self._declare_initial(flat, desc)
        # parameters given for this node that nothing here reads (typos in our own blocks)
        for name in overrides:
            if (name.startswith('excitation.') or name.startswith('initial.')) \
                    and name not in self._declared:
                raise StartupError(f"parameter '{name}' is not used by {NODE_NAME} (check the "
                                   'excitation kind and DOF names)')
        return flat, desc, settings

    def _declare_truth(self, flat: dict) -> None:
        """Declare the true values: every DOF's mass, every link's damping and its spring
        type's parameters (:func:`~pwl_identifier.method.springs.spring_type`)."""
        for dof in flat['dofs']:
            self._truth_value(flat, f'{dof}.m', f'mass of {dof}, kg', 1e12)
        for link in flat['links']:
            self._truth_value(flat, f'{link}.c', f'damping of link {link}, N s/m', 1e15)
            kind = flat[f'{link}.spring']
            spring = spring_type(kind) if kind in spring_kinds() else None
            for k in spring.parameters if spring is not None else ():
                what = f'{spring.descriptions.get(k, k)}, {spring.units.get(k, "SI")}'
                self._truth_value(flat, f'{link}.{k}', f'{what} of link {link}',
                                  1e6 if k in spring.knots else 1e15)

    def _declare_settings(self, flat: dict) -> SimSettings:
        """Declare and check the settings of :data:`pwl_sim.params.SETTINGS` (into ``flat``
        too)."""
        values = {}
        for s in SETTINGS:
            v = self._declare(s.name, s.default, descriptor(s, read_only=False))
            try:
                values[s.name] = check_setting(s.name, v)
            except SimulationError as exc:
                raise StartupError(str(exc)) from None
        settings = SimSettings(**values)
        flat.update(values)
        return settings

    def _declare_initial(self, flat: dict, desc: SystemDescription) -> None:
        """Declare the initial conditions ``initial.<dof>.x`` (m) and ``.v`` (m/s)."""
        for dof in desc.dofs:
            for q, unit in (('x', 'm'), ('v', 'm/s')):
                name = f'initial.{dof}.{q}'
                flat[name] = self._declare(name, 0.0, _float_desc(
                    f'initial {"displacement" if q == "x" else "velocity"} of {dof}, {unit}',
                    -INITIAL_LIMIT, INITIAL_LIMIT))

    def _declare_excitation(self, flat: dict, dof: str) -> None:
        """Declare the excitation of forced DOF ``dof`` (its kind, then that kind's keys)."""
        prefix = f'excitation.{dof}.'
        kind = self._declare(prefix + 'type', Parameter.Type.STRING, ParameterDescriptor(
            description=f"excitation of {dof}: one of {sorted(KINDS)}"))
        if kind is None:
            raise StartupError(f"parameter '{prefix}type' is missing (every forced DOF needs "
                               'an excitation; use type: none for no force)')
        flat[prefix + 'type'] = kind
        if kind not in KINDS:
            raise StartupError(f"'{prefix}type' must be one of {sorted(KINDS)}, got {kind!r}")
        required, optional = KINDS[kind]
        for key in required + optional:
            if key in _LIST_KEYS:
                v = self._declare(prefix + key, Parameter.Type.DOUBLE_ARRAY,
                                  ParameterDescriptor(description=f'{key} of the {kind} '
                                                      f'excitation of {dof}'))
                if v is not None:
                    v = list(v)
            else:
                unit = {'phase': 'rad', 'sweep_time': 's'}.get(
                    key, 'N' if key == 'amplitude' else 'Hz')
                v = self._declare(prefix + key, Parameter.Type.DOUBLE, _float_desc(
                    f'{key} of the {kind} excitation of {dof}, {unit}', -1e12, 1e12))
            if v is not None:
                flat[prefix + key] = v

    def _truth_value(self, flat, name, description, hi):
        v = self._declare(name, Parameter.Type.DOUBLE, _float_desc(description, 0.0, hi))
        if v is not None:
            flat[name] = v

    def _on_set_parameters(self, params):
        names = ', '.join(p.name for p in params)
        return SetParametersResult(successful=False,
                                   reason=f'{NODE_NAME} parameters are fixed at start ({names})')

    # ------------------------------------------------------------------ publishing
    def _publish_truth(self):
        names, values = truth_layout(self.desc)
        msg = JointState()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(self._start_ns, 1_000_000_000)
        msg.name = names
        msg.position = values
        self._truth_pub.publish(msg)

    def _subscribers_ready(self) -> bool:
        return all(p.get_subscription_count() >= self._need for p in self._pubs.values())

    def _remaining(self) -> int | None:
        return None if self._n_total is None else self._n_total - self._generated

    def _fill(self, want_msgs: int) -> None:
        """Simulate until at least ``want_msgs`` messages are queued (or the end)."""
        while len(self._queue) < want_msgs:
            left = self._remaining()
            if left is not None and left <= 0:
                return
            n = self._batch if left is None else min(self._batch, left)
            chunk = self.sim.step(n)
            self._generated += n
            self._queue.extend(encode_messages(chunk, self._spm, self._start_ns))

    def _publish_one(self) -> int:
        stamp, msgs = self._queue.popleft()
        for topic, data in msgs.items():
            self._pubs[topic].publish(data)
        self._published_msgs += 1
        self._since_ack += 1
        return stamp

    def _on_progress(self, msg: JointState) -> None:
        stamp = (msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                 if msg.name else None)
        depth = int(min(msg.effort)) if len(msg.effort) else None
        self._flow.on_progress(msg.header.frame_id, stamp, depth, time.monotonic())

    def _progress_readers(self) -> bool:
        """Refresh (every 0.1 s) which readers publish their progress; True if any."""
        now = time.monotonic()
        if now - self._readers_checked >= 0.1:
            self._readers_checked = now
            topic = self.resolve_topic_name(PROGRESS_TOPIC)
            self._flow.set_reader_count(self.count_publishers(topic))
            flow = self._flow.n_readers > 0
            if flow != self._flow_mode and (
                    flow or time.monotonic() - self._t_wall0 >= _PROGRESS_GRACE_S):
                self._flow_mode = flow
                self.get_logger().info(
                    f'paced by the progress of {self._flow.n_readers} reader(s) on {topic}'
                    if flow else
                    f'no reader publishes {topic}: paced by DDS acknowledgements (lossless '
                    'only for keep-all subscribers or ones deep enough for the run)')
        return self._flow.n_readers > 0

    def _all_acked(self, timeout: Duration) -> bool:
        if not self.context.ok():            # shutting down (SIGINT/SIGTERM): stop waiting
            return True
        try:
            return all(p.wait_for_all_acked(timeout) for p in self._pubs.values())
        except Exception:  # noqa: BLE001 - the context went away while waiting
            if self.context.ok():
                raise
            return True

    def _tick(self) -> None:
        if self._finished:
            return
        if self._t_wall0 is None:
            if not self._subscribers_ready():
                return
            self._t_wall0 = time.monotonic()
            self.get_logger().info('publishing')
        if self.settings.realtime:
            self._tick_realtime()
        else:
            self._tick_fast()

    def _done_generating(self) -> bool:
        left = self._remaining()
        return left is not None and left <= 0 and not self._queue

    def _tick_realtime(self) -> None:
        rate = self.settings.rate_hz
        elapsed = time.monotonic() - self._t_wall0
        # message j is due once its last sample's time has passed on the wall clock
        due = int(math.floor((elapsed * rate + 1.0) / self._spm))
        if self._n_total is not None:
            due = min(due, math.ceil(self._n_total / self._spm))
        behind = due - self._published_msgs
        if behind > self.settings.qos_depth:
            self.get_logger().warn(f'{behind} messages behind real time (simulating slower than '
                                   'the wall clock)', throttle_duration_sec=5.0)
        while self._published_msgs < due:
            self._fill(1)
            if not self._queue:
                break
            self._publish_one()
        if self._done_generating():
            self._finish()

    def _tick_fast(self) -> None:
        readers = self._progress_readers()
        if not readers and self._published_msgs == 0 \
                and time.monotonic() - self._t_wall0 < _PROGRESS_GRACE_S:
            return          # a reader's progress publisher may be discovered after its subs
        if readers and not self._waiting_ack:
            self._tick_flow()
            return
        if self._waiting_ack:
            if not self._all_acked(_ACK_TIMEOUT):
                return
            self._waiting_ack = False
            self._since_ack = 0
        self._fill(self._ack_every)
        while self._queue and self._since_ack < self._ack_every:
            self._publish_one()
        if self._since_ack >= self._ack_every:
            self._waiting_ack = True
        if self._done_generating():
            self._finish()

    def _tick_flow(self) -> None:
        """Fast mode with readers reporting progress: at most their credit in flight; at the
        end, wait (spinning) for them to take everything, then count what they did not."""
        flow = self._flow
        if self._drain_deadline is None:
            self._fill(flow.credit)
            while self._queue and flow.may_send():
                flow.on_sent(self._publish_one())
            if not self._done_generating():
                return
            self._drain_deadline = time.monotonic() + _FINAL_ACK_TIMEOUT_S
        if flow.in_flight() and time.monotonic() < self._drain_deadline:
            return
        lost = flow.in_flight()
        self._not_delivered = flow.not_delivered + lost
        if lost:
            self.get_logger().warn(
                f'{lost} of {self._published_msgs} messages not delivered: not taken by '
                f'{flow.n_readers} reader(s) ({", ".join(flow.readers) or "none heard from"}) '
                f'within {_FINAL_ACK_TIMEOUT_S:g} s')
        self._finish()

    def _finish(self) -> None:
        self._finished = True
        deadline = time.monotonic() + _FINAL_ACK_TIMEOUT_S
        while time.monotonic() < deadline and not self._all_acked(_ACK_TIMEOUT):
            pass
        lost = max(self._not_delivered, self._flow.not_delivered)
        self.get_logger().info(f'published {self._published_msgs} messages '
                               f'({self._n_total} samples, {self.settings.duration:g} s)'
                               + (f', {lost} not delivered (their reader left)'
                                  if lost else ''))
        if self.settings.exit_when_done:
            raise SimulationDone()
        self._timer.cancel()


def parameters() -> list:
    """``(name, default, description)`` of the node's parameters (for ``--help``)."""
    kinds = '; '.join(f"{k}: {', '.join(r + tuple(f'[{o}]' for o in opt)) or '-'}"
                      for k, (r, opt) in KINDS.items())
    return [
        *DESCRIPTION_PARAMETERS,
        ('<dof>.m', REQUIRED, 'True mass of the DOF, kg.'),
        ('<link>.c', REQUIRED, 'True damping of the link, N s/m.'),
        *[(', '.join(f'<link>.{p}' for p in t.parameters), REQUIRED,
           f"True values of a link of type '{kind}' ("
           + ', '.join(f'{p} {t.units.get(p, "")}'.rstrip() for p in t.parameters) + ').')
          for kind, t in ((k, spring_type(k)) for k in spring_kinds())],
        ('excitation.<dof>.type', REQUIRED, 'Excitation of every forced DOF, one of: '
                                            + ', '.join(sorted(KINDS)) + '.'),
        ('excitation.<dof>.<key>', Text('per kind'), 'Its parameters (optional ones in '
                                                     'brackets): ' + kinds + '.'),
        ('initial.<dof>.x', 0.0, 'Initial displacement, m.'),
        ('initial.<dof>.v', 0.0, 'Initial velocity, m/s.'),
        *[(s.name, s.default, s.description[:1].upper() + s.description[1:] + '.')
          for s in SETTINGS],
    ]


def help_text() -> str:
    return parameters_help(
        NODE_NAME, 'Simulate a piecewise-linear system and publish acceleration, velocity, '
        'displacement and force (trajectory_msgs/msg/JointTrajectory) and ~/truth '
        '(sensor_msgs/msg/JointState, transient local). The system, its true values and the '
        'excitation come from a parameters file (--ros-args --params-file '
        'config/sdof_paper.yaml). Parameters cannot change at run time.', parameters())


def main(args=None) -> int:
    """Console script ``pwl_sim_node``; returns the exit code (2 for an invalid parameter)."""
    with writer_heartbeat_profile():     # lost messages repaired within ms (dds_profile)
        return run_node(NODE_NAME, SimNode, args, help_text=help_text,
                        finished=(SimulationDone,))


if __name__ == '__main__':
    sys.exit(main())
