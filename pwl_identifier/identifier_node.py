"""ROS 2 node ``pwl_identifier_node``: online two-step identification of a PWL system.

A thin adapter around :mod:`pwl_identifier.stream`:

- subscribes (reliable, keep-last, raw CDR decoded with :mod:`pwl_identifier.cdr`) to the
  relative topics ``acceleration``, ``velocity``, ``displacement`` and ``force``
  (``trajectory_msgs/msg/JointTrajectory``, the sample topics contract);
- aligns them by sample time (:class:`~pwl_identifier.stream.SampleAligner`), identifies a
  sliding window every ``hop`` samples (:class:`~pwl_identifier.stream.WindowedIdentifier`);
- publishes the windows whose every parameter has the verdict ``ok``
  (:mod:`pwl_identifier.adequacy`) on ``~/estimate`` and the others on
  ``~/estimate_untrusted`` (unless ``publish_untrusted`` is false), both
  ``sensor_msgs/msg/JointState``: stamp = newest sample of the window, name = parameter names,
  position = estimates in SI units, velocity = standard errors (NaN where none), effort = the
  verdict per parameter (0 ok, 1 warn, 2 not identified); and ``/diagnostics``
  (``diagnostic_msgs/msg/DiagnosticArray``, about 1 Hz) with the verdict's reasons and the
  closed-form numbers beside the exact-basis ones, and a ``load`` status: the true lag from a
  sample's stamp to its estimate and what was lost for want of speed
  (:func:`pwl_identifier.diagnostics.load_report`);
- serves ``~/reset`` (``std_srvs/srv/Trigger``): drop the window and the pending samples and
  start again (as a change of the window settings does).

QoS of the sample subscriptions: keep-last ``qos_depth``, volatile, reliability from the
``reliability`` parameter (``reliable`` by default, for lossless lab use; ``best_effort``
matches a sensor-style BEST_EFFORT publisher, ``qos_profile_sensor_data``); per topic the
standard ``qos_overrides.<topic>.subscription.{history,depth,reliability}`` parameters (rclpy's
``QoSOverridingOptions``) override them. A publisher whose QoS cannot match (the
incompatible-QoS event) is reported on ``/diagnostics``, not only in the log.

Run: ``ros2 run pwl_identifier pwl_identifier_node --ros-args --params-file
config/sdof_paper.yaml`` (or the console script ``pwl_identifier_node``). The system
description (``dofs``, ``links``, ``forced``, ``<link>.between``, ``<link>.spring``) is read-only;
the identifier settings may change at runtime (the window restarts), and are validated.
"""
from __future__ import annotations

import math
import sys
import threading
import time
from collections import deque
from functools import partial

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterException, ParameterUninitializedException)
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSPolicyKind, QoSProfile,
                       ReliabilityPolicy)
from rclpy.qos_overriding_options import QoSOverridingOptions

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from . import cdr
from .diagnostics import ERROR, estimate_report, input_report, load_report
from .stream import (DEFAULT_ESTIMATOR, DEFAULT_MAX_MSE_RATIO, ProblemLog, SampleAligner,
                     SettingsError, WindowedIdentifier, validate_settings)
from .dpe import order_sensitivity
from .errors import StartupError
from .flow import PROGRESS_PERIOD_S, PROGRESS_TOPIC, ProgressReport
from .node_help import DESCRIPTION_PARAMETERS, Text, parameters_help
from .node_runner import run_node
from .system import DescriptionError, SystemDescription
from .threads import BLAS_THREADS_HELP, DEFAULT_BLAS_THREADS, limit_blas_threads

__all__ = ['PwlIdentifierNode', 'StartupError', 'main', 'NODE_NAME']

NODE_NAME = 'pwl_identifier_node'

# name: (type, default, description, range or None, read_only)
_SETTINGS = {
    'window': (ParameterType.PARAMETER_INTEGER, 1000,
               'Samples per identification window (more than the unknowns).',
               IntegerRange(from_value=10, to_value=10_000_000, step=1), False),
    'hop': (ParameterType.PARAMETER_INTEGER, 500,
            'New aligned samples between two refits.',
            IntegerRange(from_value=1, to_value=10_000_000, step=1), False),
    'order': (ParameterType.PARAMETER_INTEGER, 9,
              'Highest odd Legendre order p of each PWL link (Eqs. 22-24).',
              IntegerRange(from_value=5, to_value=49, step=2), False),
    'scheme': (ParameterType.PARAMETER_STRING, 'joint',
               "Least-squares scheme: 'joint' (all equations at once) or 'sequential' (the "
               "paper's, for a chain forced at one end).", None, False),
    'estimator': (ParameterType.PARAMETER_STRING, DEFAULT_ESTIMATOR,
                  "Estimate to publish: 'exact' (the exact-basis estimate, seeded by the closed "
                  "form) or 'two_step' (the paper's closed form alone).", None, False),
    'publish_untrusted': (ParameterType.PARAMETER_BOOL, True,
                          'Publish windows whose verdict is not ok on ~/estimate_untrusted '
                          '(false: not at all). ~/estimate only ever carries trusted windows.',
                          None, False),
    'lowpass_hz': (ParameterType.PARAMETER_DOUBLE, 0.0,
                   'Zero-phase low-pass cut-off applied inside each window, Hz (0 = off).',
                   FloatingPointRange(from_value=0.0, to_value=1e7), False),
    'denoise': (ParameterType.PARAMETER_STRING, 'auto',
                "Noisy windows: 'auto' estimates each channel's noise, fuses the kinematic "
                "channels and fits without the errors-in-variables bias; 'off' does not.",
                None, False),
    'sample_rate_hz': (ParameterType.PARAMETER_DOUBLE, 0.0,
                       'Sample rate of the input, Hz (0 = estimate from the stream).',
                       FloatingPointRange(from_value=0.0, to_value=1e9), False),
    'align_tolerance': (ParameterType.PARAMETER_DOUBLE, 0.25,
                        'Channels\' samples within this fraction of the sample period are one '
                        'instant.', FloatingPointRange(from_value=0.01, to_value=0.49), False),
    'stale_timeout': (ParameterType.PARAMETER_DOUBLE, 1.0,
                      'A topic silent for longer than this is reported stale, s.',
                      FloatingPointRange(from_value=0.01, to_value=3600.0), False),
    'diagnostics_period': (ParameterType.PARAMETER_DOUBLE, 1.0,
                           'Period of /diagnostics, s.',
                           FloatingPointRange(from_value=0.05, to_value=60.0), True),
    'max_condition': (ParameterType.PARAMETER_DOUBLE, 1e8,
                      'Condition number above which a window is reported ill-conditioned.',
                      FloatingPointRange(from_value=1.0, to_value=1e300), False),
    'order_check': (ParameterType.PARAMETER_BOOL, True,
                    'Also fit order p + 2 and warn when the estimates move by more than '
                    'max_order_sensitivity: the truncation bias the standard errors miss.',
                    None, False),
    'max_order_sensitivity': (ParameterType.PARAMETER_DOUBLE, 0.1,
                              'Relative change of an estimate from p to p + 2 above which the '
                              'window is reported biased by the series truncation.',
                              FloatingPointRange(from_value=0.0, to_value=1e6), False),
    'max_mse_ratio': (ParameterType.PARAMETER_DOUBLE, DEFAULT_MAX_MSE_RATIO,
                      'Data-quality gate: a window whose residual (MSE) exceeds this many times '
                      'the median of the recent windows\' is reported not trusted (0 = off).',
                      FloatingPointRange(from_value=0.0, to_value=1e300), False),
    'max_lag_windows': (ParameterType.PARAMETER_DOUBLE, 2.0,
                        'Lag from a sample\'s stamp to the publication of its window\'s '
                        'estimate (node clock) above which /diagnostics warns that the node '
                        'falls behind, in window durations (window / sample rate).',
                        FloatingPointRange(from_value=0.01, to_value=1e6), False),
    'max_pending': (ParameterType.PARAMETER_INTEGER, 20000,
                    'Most samples held per topic waiting for the other topics.',
                    IntegerRange(from_value=100, to_value=100_000_000, step=1), False),
    'latest_only': (ParameterType.PARAMETER_BOOL, False,
                    'Windows are fitted in a worker thread; while it is busy, queue every '
                    'completed window (false; beyond 100 the oldest are skipped) or keep only '
                    'the newest (true: lowest latency when fits are slower than the hop).',
                    None, False),
    'qos_depth': (ParameterType.PARAMETER_INTEGER, 1000,
                  'Keep-last depth of the sample subscriptions (hold >= 1 s of messages).',
                  IntegerRange(from_value=1, to_value=1_000_000, step=1), True),
    'reliability': (ParameterType.PARAMETER_STRING, 'reliable',
                    "QoS reliability of the sample subscriptions: 'reliable' (lossless lab use; "
                    "a BEST_EFFORT publisher does not match, /diagnostics says so) or "
                    "'best_effort' (matches sensor-style publishers, qos_profile_sensor_data; "
                    'messages may be lost). qos_overrides.<topic>.subscription.reliability '
                    'overrides it per topic.', None, True),
    'hardware_id': (ParameterType.PARAMETER_STRING, '',
                    'hardware_id of the diagnostic statuses.', None, True),
    'blas_threads': (ParameterType.PARAMETER_INTEGER, DEFAULT_BLAS_THREADS,
                     BLAS_THREADS_HELP[0].upper() + BLAS_THREADS_HELP[1:] + '.',
                     IntegerRange(from_value=0, to_value=1024, step=1), True),
}
_REBUILD_WINDOW = {'window', 'hop', 'order', 'scheme', 'estimator', 'lowpass_hz',
                   'sample_rate_hz', 'order_check', 'max_mse_ratio', 'denoise'}
_REBUILD_ALIGNER = {'sample_rate_hz', 'align_tolerance', 'max_pending'}


class PwlIdentifierNode(Node):
    """Online identification node (see the module docstring).

    Raises
    ------
    StartupError
        From the constructor, when a parameter (or the system description) is invalid.
    """

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.desc = self._declare_description()
        self._declare_settings()
        self.settings = {name: self.get_parameter(name).value for name in _SETTINGS}
        try:
            self._check(self.settings)
        except SettingsError as exc:
            raise StartupError(f'invalid parameter {exc}') from None
        limit_blas_threads(self.settings['blas_threads'])
        self.aligner = self._make_aligner(self.settings)
        self.windowed = self._make_windowed(self.settings)
        self.windowed._library()        # import the library now, not in the first window
        self._t0 = time.monotonic()
        self._last_rx = {c: None for c in self.aligner.channels}
        self._decode_errors = 0
        self._extra_problems = ProblemLog()     # counted per kind between two reports
        self._est_log = ProblemLog()            # windows failed / not trusted since then
        self._last_stats = None
        self._skipped_reported = 0
        self._queued_reported = 0
        self._last_estimate_at = math.nan
        self._last_estimate = None
        self._fitted = self._failed = 0
        self._fit_time_max = math.nan
        self._published = 0
        self._latency: deque = deque(maxlen=1000)
        # load (diagnostics.load_report): true lags since the last report, node clock
        self._lag_lock = threading.Lock()
        self._lags: list = []
        self._input_lag_max_ns = None
        self._clock_offset_ns = None       # least (clock - newest stamp) of any message
        self._fitting_t_end = None         # stamp of the window the worker is fitting
        self._lost: dict = {}              # channel -> messages lost (rmw message-lost event)
        self._lost_reported: dict = {}
        self._seq: dict = {}               # channel -> last publication sequence number
        self._seq_gaps: dict = {}          # channel -> messages missing since the last report
        self._gap_wait_ns = 0              # longest reader-queue wait of a message after a gap
        self._queue: deque = deque()
        self._max_queued = 100
        self._skipped = 0
        self._busy = False
        self._stopping = False
        self._work = threading.Condition()
        self._worker = threading.Thread(target=self._fit_loop, name='pwl_fit', daemon=True)
        self._worker.start()

        depth = self.settings['qos_depth']
        # flow control for fast writers (pwl_identifier.flow): what the callbacks took; made
        # before the subscriptions, so that a writer sees it no later than them
        self._progress = ProgressReport(self.aligner.channels, depth)
        self._progress_pub = self.create_publisher(
            JointState, PROGRESS_TOPIC,
            QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.RELIABLE))
        self._progress_sent = 0.0
        self._progress_timer = self.create_timer(PROGRESS_PERIOD_S, self._publish_progress)
        self._qos_incompatible: dict = {}     # channel -> (events, policy, last rx at the event)
        # one profile per subscription: rclpy applies a topic's qos_overrides to it in place
        self._subs = [self.create_subscription(
            JointTrajectory, ch, partial(self._on_samples_info, ch), self._sample_qos(),
            raw=True,
            qos_overriding_options=QoSOverridingOptions.with_default_policies(),
            event_callbacks=SubscriptionEventCallbacks(
                incompatible_qos=partial(self._on_incompatible_qos, ch),
                message_lost=partial(self._on_message_lost, ch)))
            for ch in self.aligner.channels]
        self._sub_of = dict(zip(self.aligner.channels, self._subs))
        self._reset_srv = self.create_service(Trigger, '~/reset', self._on_reset)
        est_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                             reliability=ReliabilityPolicy.RELIABLE)
        self._estimate_pub = self.create_publisher(JointState, '~/estimate', est_qos)
        self._untrusted_pub = self.create_publisher(JointState, '~/estimate_untrusted', est_qos)
        self._untrusted = 0
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._diag_timer = self.create_timer(self.settings['diagnostics_period'],
                                             self._publish_diagnostics)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        self.get_logger().info(
            f'identifying {len(self.desc.dofs)} DOF(s) {list(self.desc.dofs)}, links '
            f'{[l.name for l in self.desc.links]}, window {self.settings["window"]}, hop '
            f'{self.settings["hop"]}, p = {self.settings["order"]}, scheme '
            f'{self.settings["scheme"]}, estimator {self.settings["estimator"]}')

    # ------------------------------------------------------------------ parameters
    def _declare(self, name, ptype, default, description, rng=None, read_only=False):
        d = ParameterDescriptor(name=name, type=ptype, description=description,
                                read_only=read_only)
        if isinstance(rng, IntegerRange):
            d.integer_range = [rng]
        elif isinstance(rng, FloatingPointRange):
            d.floating_point_range = [rng]
        try:
            self.declare_parameter(name, default, d)
        except InvalidParameterTypeException as exc:
            raise StartupError(f"invalid parameter '{name}': wrong type ({exc})") from None
        except InvalidParameterValueException as exc:
            given = getattr(self, '_parameter_overrides', {}).get(name)
            got = given.value if given is not None else default
            if isinstance(rng, IntegerRange):
                why = (f'must be in {rng.from_value}..{rng.to_value}'
                       + (f' in steps of {rng.step}' if rng.step > 1 else '') + f', got {got!r}')
            elif isinstance(rng, FloatingPointRange):
                why = f'must be in [{rng.from_value:g}, {rng.to_value:g}], got {got!r}'
            else:
                why = str(exc)
            raise StartupError(f"invalid parameter '{name}': {why}") from None
        except ParameterException as exc:
            raise StartupError(f"invalid parameter '{name}': {exc}") from None
        try:
            return self.get_parameter(name).value
        except ParameterUninitializedException:
            return None

    def _declare_description(self) -> SystemDescription:
        sa, s = ParameterType.PARAMETER_STRING_ARRAY, ParameterType.PARAMETER_STRING
        flat = {}
        for key, req, text in (('dofs', True, 'Degrees of freedom, in order.'),
                               ('links', True, 'Links (spring + parallel damper), in order.'),
                               ('forced', False, 'DOFs where a measured external force acts.')):
            v = self._declare(key, sa, Parameter.Type.STRING_ARRAY, text, read_only=True)
            if v is None:
                if req:
                    raise StartupError(f"missing parameter '{key}' (the system description: "
                                       f"pass it with --params-file)")
                v = []
            flat[key] = list(v)
        for link in flat['links']:
            if not isinstance(link, str) or not link or '.' in link:
                raise StartupError(f"invalid parameter 'links': bad link name {link!r}")
            v = self._declare(f'{link}.between', sa, Parameter.Type.STRING_ARRAY,
                              f'The two ends of link {link} (a DOF or ground); delta = x_b - x_a.',
                              read_only=True)
            if v is None:
                raise StartupError(f"missing parameter '{link}.between'")
            flat[f'{link}.between'] = list(v)
            flat[f'{link}.spring'] = self._declare(
                f'{link}.spring', s, 'pwl', f"Spring of link {link}: 'pwl' or 'linear'.",
                read_only=True)
        try:
            return SystemDescription.from_parameters(flat)
        except DescriptionError as exc:
            raise StartupError(f'invalid system description: {exc}') from None

    def _declare_settings(self):
        for name, (ptype, default, text, rng, ro) in _SETTINGS.items():
            self._declare(name, ptype, default, text, rng, ro)

    def _check(self, s):
        validate_settings(self.desc, window=s['window'], hop=s['hop'], order=s['order'],
                          scheme=s['scheme'], estimator=s['estimator'],
                          lowpass_hz=s['lowpass_hz'],
                          sample_rate_hz=s['sample_rate_hz'], order_check=s['order_check'],
                          max_mse_ratio=s['max_mse_ratio'], denoise=s['denoise'])
        if s['reliability'] not in ('reliable', 'best_effort'):
            raise SettingsError('reliability', "must be 'reliable' or 'best_effort', got "
                                               f"{s['reliability']!r}")
        if not 0 < s['align_tolerance'] < 0.5:
            raise SettingsError('align_tolerance', f'must be in (0, 0.5), got '
                                                   f'{s["align_tolerance"]!r}')

    def _make_aligner(self, s) -> SampleAligner:
        period = int(round(1e9 / s['sample_rate_hz'])) if s['sample_rate_hz'] > 0 else None
        return SampleAligner(self.desc, sample_period_ns=period,
                             tolerance=s['align_tolerance'], max_pending=s['max_pending'])

    def _make_windowed(self, s) -> WindowedIdentifier:
        # The order check (a second fit at p + 2) only feeds /diagnostics: it runs after the
        # window's estimate is published, so it adds nothing to the estimate's latency.
        # (validate_settings made sure its window is large enough; should it not be, there is
        # no order check rather than a dead node)
        check_order = s['order'] + 2
        try:
            self._check_windowed = WindowedIdentifier(
                self.desc, window=s['window'], hop=s['hop'], order=check_order,
                scheme=s['scheme'], estimator='two_step', lowpass_hz=s['lowpass_hz'],
                sample_rate_hz=s['sample_rate_hz'], max_mse_ratio=0.0, denoise=s['denoise']) \
                if s['order_check'] and check_order <= 49 else None
        except SettingsError as exc:
            self._check_windowed = None
            self.get_logger().warn(f'order check off: {exc}')
        return WindowedIdentifier(self.desc, window=s['window'], hop=s['hop'], order=s['order'],
                                  scheme=s['scheme'], estimator=s['estimator'],
                                  lowpass_hz=s['lowpass_hz'],
                                  sample_rate_hz=s['sample_rate_hz'],
                                  max_mse_ratio=s['max_mse_ratio'], denoise=s['denoise'])

    def _on_set_parameters(self, params) -> SetParametersResult:
        new = dict(self.settings)
        for p in params:
            if p.name not in _SETTINGS:
                return SetParametersResult(successful=False,
                                           reason=f"'{p.name}' cannot change at runtime")
            new[p.name] = p.value
        try:
            self._check(new)
        except SettingsError as exc:
            return SetParametersResult(successful=False, reason=f'rejected: {exc}')
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, params):
        changed = {p.name for p in params if p.name in _SETTINGS}
        for p in params:
            if p.name in _SETTINGS:
                self.settings[p.name] = p.value
        if changed & _REBUILD_ALIGNER:
            self.aligner = self._make_aligner(self.settings)
            self._last_rx = {c: self._last_rx.get(c) for c in self.aligner.channels}
        if changed & _REBUILD_WINDOW:
            self.windowed = self._make_windowed(self.settings)
            self._last_estimate = None
        if changed:
            self.get_logger().info(f'parameters changed: {sorted(changed)}; window restarted'
                                   if changed & (_REBUILD_WINDOW | _REBUILD_ALIGNER) else
                                   f'parameters changed: {sorted(changed)}')

    def _sample_qos(self) -> QoSProfile:
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=self.settings['qos_depth'],
                          reliability=ReliabilityPolicy[self.settings['reliability'].upper()],
                          durability=DurabilityPolicy.VOLATILE)

    def _restart(self):
        """A new aligner and window (what a change of the window settings does)."""
        self.aligner = self._make_aligner(self.settings)
        self._last_rx = {c: self._last_rx.get(c) for c in self.aligner.channels}
        self.windowed = self._make_windowed(self.settings)
        self._last_estimate = None
        self._last_stats = None          # the new aligner counts from zero
        self._clock_offset_ns = None

    def _on_reset(self, request, response):
        dropped = self.windowed.filled
        self._restart()
        response.success = True
        response.message = f'window restarted ({dropped} sample(s) dropped)'
        self.get_logger().info(response.message)
        return response

    def _on_incompatible_qos(self, channel: str, status):
        try:
            policy = QoSPolicyKind(status.last_policy_kind).name.lower()
        except ValueError:
            policy = str(status.last_policy_kind)
        self._qos_incompatible[channel] = (status.total_count, policy,
                                           self._last_rx.get(channel))

    def _on_message_lost(self, channel: str, status):
        self._lost[channel] = int(status.total_count)

    def _qos_problems(self) -> list:
        """One problem per topic with an incompatible publisher and no data since."""
        out = []
        for ch, (n, policy, rx) in self._qos_incompatible.items():
            if self._last_rx.get(ch) == rx:
                asked = self._sub_of[ch].qos_profile.reliability.name.lower()
                out.append(('qos', f'{ch}: {n} publisher(s) offer an incompatible {policy} '
                            f"(this node requests {asked}; set the parameter 'reliability' or "
                            'qos_overrides)'))
        return out

    # ------------------------------------------------------------------ samples
    def _on_samples_info(self, channel: str, raw: bytes, info):
        """Count the messages that never reached this callback (gaps in the writer's
        publication sequence numbers: the reader queue overflowed, or the transport lost
        them), then take the message."""
        seq = info.get('publication_sequence_number') if isinstance(info, dict) else None
        if seq is not None:
            last = self._seq.get(channel)
            if last is not None and seq > last + 1:
                self._seq_gaps[channel] = self._seq_gaps.get(channel, 0) + seq - last - 1
                rx = info.get('received_timestamp')
                if rx:
                    self._gap_wait_ns = max(self._gap_wait_ns, time.time_ns() - rx)
            self._seq[channel] = seq
        self._on_samples(channel, raw)

    def _on_samples(self, channel: str, raw: bytes):
        rx = time.monotonic()
        self._last_rx[channel] = rx
        try:
            block = cdr.decode_joint_trajectory(raw)
        except cdr.CdrError as exc:
            self._decode_errors += 1
            self._extra_problems.add('decode', f'{channel}: {exc}')
            return
        self._progress.took(channel, block.stamp_ns)
        if len(block.offsets_ns):
            lag = self.get_clock().now().nanoseconds - block.stamp_ns - int(block.offsets_ns[-1])
            if self._input_lag_max_ns is None or lag > self._input_lag_max_ns:
                self._input_lag_max_ns = lag
            if self._clock_offset_ns is None or lag < self._clock_offset_ns:
                self._clock_offset_ns = lag
        try:
            aligned = self.aligner.push_block(channel, block)
            if aligned.reset:
                self._clock_offset_ns = None        # a new run: its own time base
            if len(aligned) == 0 and not aligned.reset:
                return
            windowed = self.windowed
            pending = windowed.push(aligned.t_ns, aligned.acceleration, aligned.velocity,
                                    aligned.displacement, aligned.force, reset=aligned.reset,
                                    fit=False)
        except Exception as exc:  # noqa: BLE001 - hostile input must never stop the node
            self._extra_problems.add('internal', f'{channel}: {exc.__class__.__name__}: {exc}')
            self.get_logger().error(f'internal error on {channel}: {exc!r}')
            return
        if pending:
            self._hand_over(windowed, pending, rx)

    def _publish_progress(self):
        """``input_progress`` (see :mod:`pwl_identifier.flow`): on a change, else every 0.5 s."""
        now = time.monotonic()
        if not self._progress.pop_changed() and now - self._progress_sent < 0.5:
            return
        self._progress_sent = now
        pr = self._progress
        msg = JointState()
        msg.header.frame_id = self.get_fully_qualified_name()
        stamp = pr.stamp_ns()
        if stamp is not None:
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
            msg.name = pr.topics
            msg.position = [float(pr.taken[t]) for t in pr.topics]
        msg.effort = [float(pr.depth)] * len(pr.topics)
        self._progress_pub.publish(msg)

    # ------------------------------------------------------------------ fitting (worker)
    def _hand_over(self, windowed, pending, rx):
        """Give completed windows to the fitting thread; the receive path never waits for a
        fit. With ``latest_only`` only the newest unfitted window is kept (others skipped)."""
        with self._work:
            for pw in pending:
                self._queue.append((windowed, pw, rx))
            limit = 1 if self.settings['latest_only'] else self._max_queued
            while len(self._queue) > limit:
                self._queue.popleft()
                self._skipped += 1
            self._work.notify()

    def _fit_loop(self):
        while True:
            with self._work:
                while not self._queue and not self._stopping:
                    self._work.wait()
                if self._stopping:
                    return
                windowed, pw, rx = self._queue.popleft()
                self._busy = True
                self._fitting_t_end = pw.t_end_ns
            try:
                est = windowed.fit(pw)
                if windowed is self.windowed:          # not from before a settings change
                    check = self._check_windowed
                    self._on_estimate(est, rx)
                    if check is not None and est.ok:
                        higher = check.fit(pw)
                        if higher.ok:
                            est.result.order_sensitivity = order_sensitivity(est.result,
                                                                             higher.result)
            except Exception as exc:  # noqa: BLE001 - the worker must survive anything
                self._extra_problems.add('internal', f'fit: {exc!r}')
            finally:
                self._busy = False
                self._fitting_t_end = None

    def _on_estimate(self, est, rx):
        self._last_estimate = est
        self._last_estimate_at = time.monotonic()
        self._fit_time_max = est.fit_time_s if math.isnan(self._fit_time_max) else \
            max(self._fit_time_max, est.fit_time_s)
        if est.suspect:
            self._est_log.add('suspect', f'window {est.index}: {est.suspect}')
            self.get_logger().warn(f'window {est.index} not trusted: {est.suspect}',
                                   throttle_duration_sec=1.0)
        if not est.ok:
            self._est_log.add('failed', f'window {est.index}: {est.error}')
            self._failed += 1
            self.get_logger().warn(f'window {est.index} not identified: {est.error}',
                                   throttle_duration_sec=1.0)
            return
        self._fitted += 1
        params = est.parameters()
        se = est.std_errors()
        names = list(params)
        verdict = est.verdict
        trusted = est.trusted
        codes = verdict.codes(names) if verdict is not None else \
            [0 if trusted else 1] * len(names)
        if not trusted:
            self._untrusted += 1
            if not self.settings['publish_untrusted']:
                return
        pub = self._estimate_pub if trusted else self._untrusted_pub
        pub.publish(cdr.encode_joint_state(
            est.t_end_ns, names, [params[n] for n in names],
            [se.get(n, math.nan) for n in names], [float(c) for c in codes]))
        self._published += 1
        with self._lag_lock:    # the sample's own stamp -> its estimate published (node clock)
            self._lags.append((self.get_clock().now().nanoseconds - est.t_end_ns) * 1e-9)
        # receipt of the message completing the window -> estimate published (in this node)
        self._latency.append(time.monotonic() - rx)

    def destroy_node(self):
        with self._work:
            self._stopping = True
            self._work.notify_all()
        if self._worker.is_alive() and threading.current_thread() is not self._worker:
            self._worker.join(timeout=10.0)
        return super().destroy_node()

    # ------------------------------------------------------------------ diagnostics
    def _graph_warnings(self) -> list:
        """Another node of this very name on the graph (N6): both publish ``~/estimate``."""
        try:
            name, ns = self.get_name(), self.get_namespace()
            same = sum(1 for n, s in self.get_node_names_and_namespaces()
                       if n == name and s == ns)
            pubs = self.count_publishers(self._estimate_pub.topic_name)
        except Exception:  # noqa: BLE001 - the graph is a courtesy, never a reason to stop
            return []
        if same <= 1 and pubs <= 1:
            return []
        return [f'{max(same, pubs)} nodes named {self.get_fully_qualified_name()} publish '
                f'{self._estimate_pub.topic_name}: their estimates interleave (give each '
                f'identifier its own name: --ros-args -r __node:=<name>)']

    def _publish_diagnostics(self):
        now = time.monotonic()
        silent = {c: (None if t is None else now - t) for c, t in self._last_rx.items()}
        stats = self.aligner.stats.as_dict()
        stats['bad_messages'] += self._decode_errors
        problems = self.aligner.take_problems() + self._extra_problems.take() + \
            self._qos_problems()
        rin = input_report(stats, problems, silent, self.settings['stale_timeout'],
                           self.aligner.pending(), self.aligner.period_ns,
                           previous=self._last_stats)
        self._last_stats = stats
        queued = len(self._queue) + (1 if self._busy else 0)
        period_s = self.aligner.period_ns * 1e-9
        stale_after = max(2 * self.settings['stale_timeout'],
                          3 * self.settings['hop'] * period_s)
        settings = {k: self.settings[k] for k in ('window', 'hop', 'order', 'scheme',
                                                  'estimator', 'lowpass_hz')}
        rest = estimate_report(self._last_estimate, filled=self.windowed.filled,
                               window=self.windowed.window, windows_fitted=self._fitted,
                               windows_failed=self._failed,
                               windows_skipped=self._skipped,
                               max_condition=self.settings['max_condition'],
                               settings=settings, fit_time_max_s=self._fit_time_max,
                               max_order_sensitivity=self.settings['max_order_sensitivity'],
                               history=self._est_log.take(),
                               skipped_since=self._skipped - self._skipped_reported,
                               queued=queued, queued_before=self._queued_reported,
                               age_s=now - self._last_estimate_at, stale_after_s=stale_after,
                               warnings=self._graph_warnings())
        rload = self._load_report(problems, self._skipped - self._skipped_reported)
        self._skipped_reported, self._queued_reported = self._skipped, queued
        rest.values['windows_queued'] = str(queued)
        rest.values['windows_untrusted'] = str(self._untrusted)
        if self._latency:
            lat = sorted(self._latency)
            rest.values['node_latency_ms_p50'] = f'{lat[len(lat) // 2] * 1e3:.3f}'
            rest.values['node_latency_ms_p99'] = \
                f'{lat[min(len(lat) - 1, int(0.99 * len(lat)))] * 1e3:.3f}'
            rest.values['node_latency_ms_max'] = f'{lat[-1] * 1e3:.3f}'
        name = self.get_fully_qualified_name().lstrip('/')
        hw = self.settings['hardware_id'] or name
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        for suffix, rep in (('input', rin), ('estimate', rest), ('load', rload)):
            st = DiagnosticStatus()
            st.level = bytes([min(max(rep.level, 0), 3)])
            st.name = f'{name}: {suffix}'
            st.message = rep.message
            st.hardware_id = hw
            st.values = [KeyValue(key=k, value=str(v)) for k, v in rep.values.items()]
            msg.status.append(st)
        self._diag_pub.publish(msg)
        for rep in (rest, rload):
            if rep.level == ERROR:
                self.get_logger().warn(rep.message, throttle_duration_sec=5.0)

    def _load_report(self, problems, skipped_since: int):
        """The ``load`` status: true lags since the last report and the losses for want of
        speed, each cause apart (see :func:`~pwl_identifier.diagnostics.load_report`)."""
        now = self.get_clock().now().nanoseconds
        with self._lag_lock:
            lags, self._lags = self._lags, []
        with self._work:
            ends = [pw.t_end_ns for _w, pw, _rx in self._queue]
        if self._fitting_t_end is not None:
            ends.append(self._fitting_t_end)
        pending = (now - min(ends)) * 1e-9 if ends else math.nan
        inp, self._input_lag_max_ns = self._input_lag_max_ns, None
        losses = {}
        lost = {c: n - self._lost_reported.get(c, 0) for c, n in self._lost.items()}
        self._lost_reported.update(self._lost)
        if any(lost.values()):
            losses['reader_queue'] = (sum(lost.values()), 0, ', '.join(
                f'{c}: {n} message(s)' for c, n in lost.items() if n))
        gaps, self._seq_gaps = self._seq_gaps, {}
        wait, self._gap_wait_ns = self._gap_wait_ns, 0
        # sequence numbers are per writer: with several publishers on a topic they interleave
        several = {c for c in gaps if self._sub_of[c].get_publisher_count() > 1}
        gaps = {c: n for c, n in gaps.items() if n and c not in several}
        if gaps:
            losses['lost_messages'] = (sum(gaps.values()), 0, ', '.join(
                f'{c}: {n} message(s)' for c, n in gaps.items()) + (
                f'; a message after a gap had waited up to {wait * 1e-6:.0f} ms in the reader '
                f'queue'
                if wait > 0 else ''))
        p = next((p for p in problems if p[0] == 'overflow'), None)
        if p is not None:
            losses['late_topic'] = (p[2], p[3], p[1]) if len(p) > 3 else (1, 0, p[1])
        if skipped_since > 0:
            losses['skipped_windows'] = (skipped_since, 0, '')
        period_s = self.aligner.period_ns * 1e-9
        limit = self.settings['max_lag_windows'] * self.settings['window'] * period_s \
            if period_s > 0 else math.inf
        rep = load_report(lags, max_lag_s=limit, pending_lag_s=pending,
                          input_lag_s=math.nan if inp is None else inp * 1e-9,
                          losses=losses, skipped_by_design=self.settings['latest_only'],
                          clock_offset_s=math.nan if self._clock_offset_ns is None
                          else self._clock_offset_ns * 1e-9)
        return rep


def parameters() -> list:
    """``(name, default, description)`` of every parameter the node declares (for ``--help``)."""
    return [
        *DESCRIPTION_PARAMETERS,
        *[(name, default, text + (' Read-only.' if ro else ''))
          for name, (_t, default, text, _r, ro) in _SETTINGS.items()],
        ('qos_overrides.<topic>.subscription.{history,depth,reliability}',
         Text('qos_depth, reliability'),
         "rclpy's QoS overrides of one sample subscription, <topic> fully qualified (e.g. "
         '/acceleration). Read-only.'),
    ]


def help_text() -> str:
    return parameters_help(
        NODE_NAME, 'Online two-step identification of a piecewise-linear system: subscribes '
        'to acceleration, velocity, displacement and force (trajectory_msgs/msg/'
        'JointTrajectory), publishes ~/estimate (sensor_msgs/msg/JointState) and /diagnostics; '
        'serves ~/reset (std_srvs/srv/Trigger). The system description comes from a '
        'parameters file (--ros-args --params-file config/sdof_paper.yaml).', parameters())


def main(args=None) -> int:
    """Console script ``pwl_identifier_node``; returns the exit status (2: invalid parameter)."""
    return run_node(NODE_NAME, PwlIdentifierNode, args, help_text=help_text)


if __name__ == '__main__':
    sys.exit(main())
