"""ROS 2 node ``pwl_identifier_node``: online two-step identification of a PWL system.

A thin adapter around :mod:`pwl_identifier.stream.align` and :mod:`pwl_identifier.stream.windows`:

- subscribes (reliable, keep-last, raw CDR decoded with :mod:`pwl_identifier.io.cdr`) to the
  relative topics ``acceleration``, ``velocity``, ``displacement`` and ``force``
  (``trajectory_msgs/msg/JointTrajectory``, the sample topics contract);
- aligns them by sample time (:class:`~pwl_identifier.stream.align.SampleAligner`), identifies a
  sliding window every ``hop`` samples
  (:class:`~pwl_identifier.stream.windows.WindowedIdentifier`);
- publishes the windows whose every parameter has the verdict ``ok``
  (:mod:`pwl_identifier.method.adequacy`) on ``~/estimate`` and the others on
  ``~/estimate_untrusted`` (unless ``publish_untrusted`` is false), both
  ``sensor_msgs/msg/JointState``: stamp = newest sample of the window, name = parameter names,
  position = estimates in SI units, velocity = standard errors (NaN where none), effort = the
  verdict per parameter (0 ok, 1 warn, 2 not identified); and ``/diagnostics``
  (``diagnostic_msgs/msg/DiagnosticArray``, about 1 Hz) with the verdict's reasons and the
  closed-form numbers beside the exact-basis ones, and a ``load`` status: the true lag from a
  sample's stamp to its estimate and what was lost for want of speed
  (:func:`pwl_identifier.ros.load.load_report`), and a ``spring types`` status: which spring
  type a window supports, every ``compare_springs_period`` s
  (:class:`pwl_identifier.stream.choice.PeriodicSpringChoice`);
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
from functools import partial

from rcl_interfaces.msg import SetParametersResult
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.qos_overriding_options import QoSOverridingOptions

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from pwl_identifier.io import cdr
from pwl_identifier.stream.align import SampleAligner
from pwl_identifier.stream.choice import PeriodicSpringChoice
from pwl_identifier.contract import SETTING, SETTINGS, SettingsError, validate_settings
from pwl_identifier.ros.diagnostics import (ERROR, estimate_report, input_report,
                                            spring_choice_report)
from pwl_identifier.errors import StartupError
from pwl_identifier.stream.flow import PROGRESS_PERIOD_S, PROGRESS_TOPIC, ProgressReport
from pwl_identifier.ros.load import LoadMonitor
from pwl_identifier.ros.qos_events import IncompatibleQos
from pwl_identifier.ros.node_help import (DESCRIPTION_PARAMETERS, Text, parameters_help,
                                          settings_help)
from pwl_identifier.ros.node_runner import run_node
from pwl_identifier.stream.problems import ProblemLog
from pwl_identifier.ros.parameters import declare, declare_description, descriptor
from pwl_identifier.method.system import DescriptionError, SystemDescription
from pwl_identifier.threads import limit_blas_threads
from pwl_identifier.stream.windows import WindowedIdentifier
from pwl_identifier.stream.worker import FitWorker

__all__ = ['PwlIdentifierNode', 'StartupError', 'main', 'NODE_NAME']

NODE_NAME = 'pwl_identifier_node'
_REBUILD_WINDOW = {s.name for s in SETTINGS if 'window' in s.restarts}
_REBUILD_ALIGNER = {s.name for s in SETTINGS if 'aligner' in s.restarts}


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
        for s in SETTINGS:
            self._declare(s.name, s.default, descriptor(s))
        self.settings = {s.name: self.get_parameter(s.name).value for s in SETTINGS}
        try:
            validate_settings(self.desc, self.settings)
        except SettingsError as exc:
            raise StartupError(f'invalid parameter {exc}') from None
        limit_blas_threads(self.settings['blas_threads'])
        self.aligner = self._make_aligner(self.settings)
        self.windowed = self._make_windowed(self.settings)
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
        self._estimate_lock = threading.Lock()  # _last_estimate: the worker and a restart
        self._fitted = self._failed = self._published = self._untrusted = 0
        self._fit_time_max = math.nan
        self._load = LoadMonitor()              # diagnostics' load status, node clock
        self._choice = PeriodicSpringChoice(self.settings['compare_springs_period'])
        self._worker = FitWorker(self._on_estimate, lambda: self.windowed, self._on_checked,
                                 lambda exc: self._extra_problems.add('internal', f'fit: {exc!r}'),
                                 idle=self._choice)
        self._create_interfaces()
        s = self.settings
        self.get_logger().info(
            f'identifying {len(self.desc.dofs)} DOF(s) {list(self.desc.dofs)}, links '
            f'{[l.name for l in self.desc.links]}, window {s["window"]}, hop {s["hop"]}, p = '
            f'{s["order"]}, scheme {s["scheme"]}, estimator {s["estimator"]}')

    def _create_interfaces(self):
        """Publishers, subscriptions, the service, the timers and the parameter callbacks."""
        # flow control for fast writers (pwl_identifier.stream.flow): what the callbacks took; made
        # before the subscriptions, so that a writer sees it no later than them
        self._progress = ProgressReport(self.aligner.channels, self.settings['qos_depth'])
        self._progress_pub = self.create_publisher(
            JointState, PROGRESS_TOPIC,
            QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.RELIABLE))
        self._progress_sent = 0.0
        self._progress_timer = self.create_timer(PROGRESS_PERIOD_S, self._publish_progress)
        self._qos_incompatible = IncompatibleQos()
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
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._diag_timer = self.create_timer(self.settings['diagnostics_period'],
                                             self._publish_diagnostics)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)

    # ------------------------------------------------------------------ parameters
    def _declare(self, name, default, d):
        """Declare one parameter; rclpy's refusals become a :class:`StartupError`."""
        return declare(self, name, default, d, StartupError)

    def _declare_description(self) -> SystemDescription:
        flat = declare_description(self._declare, StartupError)
        try:
            return SystemDescription.from_parameters(flat)
        except DescriptionError as exc:
            raise StartupError(f'invalid system description: {exc}') from None

    def _make_aligner(self, s) -> SampleAligner:
        period = int(round(1e9 / s['sample_rate_hz'])) if s['sample_rate_hz'] > 0 else None
        return SampleAligner(self.desc, sample_period_ns=period,
                             tolerance=s['align_tolerance'], max_pending=s['max_pending'])

    def _make_windowed(self, s) -> WindowedIdentifier:
        # The order check (a second fit at p + 2) only feeds /diagnostics: the worker runs it
        # after the window's estimate is published (defer_order_check), so it adds nothing to
        # the estimate's latency.
        return WindowedIdentifier(self.desc, window=s['window'], hop=s['hop'], order=s['order'],
                                  scheme=s['scheme'], estimator=s['estimator'],
                                  lowpass_hz=s['lowpass_hz'],
                                  sample_rate_hz=s['sample_rate_hz'],
                                  max_mse_ratio=s['max_mse_ratio'], denoise=s['denoise'],
                                  order_check=s['order_check'], defer_order_check=True)

    def _on_set_parameters(self, params) -> SetParametersResult:
        new = dict(self.settings)
        for p in params:
            if p.name not in SETTING:
                return SetParametersResult(successful=False,
                                           reason=f"'{p.name}' cannot change at runtime")
            new[p.name] = p.value
        try:
            validate_settings(self.desc, new)
        except SettingsError as exc:
            return SetParametersResult(successful=False, reason=f'rejected: {exc}')
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, params):
        changed = {p.name for p in params if p.name in SETTING}
        self.settings.update({p.name: p.value for p in params if p.name in SETTING})
        self._choice.period_s = float(self.settings['compare_springs_period'])
        self._rebuild(aligner=bool(changed & _REBUILD_ALIGNER),
                      window=bool(changed & _REBUILD_WINDOW))
        if changed:
            self.get_logger().info(f'parameters changed: {sorted(changed)}; window restarted'
                                   if changed & (_REBUILD_WINDOW | _REBUILD_ALIGNER) else
                                   f'parameters changed: {sorted(changed)}')

    def _sample_qos(self) -> QoSProfile:
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=self.settings['qos_depth'],
                          reliability=ReliabilityPolicy[self.settings['reliability'].upper()],
                          durability=DurabilityPolicy.VOLATILE)

    def _rebuild(self, aligner: bool, window: bool):
        """A new aligner and/or window from the settings (the window restarts)."""
        if aligner:
            self.aligner = self._make_aligner(self.settings)
            self._last_rx = {c: self._last_rx.get(c) for c in self.aligner.channels}
        if window:
            self.windowed = self._make_windowed(self.settings)
            self._set_estimate(None)
            self._choice.clear()

    def _restart(self):
        """A new aligner and window (what a change of the window settings does)."""
        self._rebuild(aligner=True, window=True)
        self._last_stats = None          # the new aligner counts from zero
        self._load.new_run()

    def _on_reset(self, request, response):
        dropped = self.windowed.filled
        self._restart()
        response.success = True
        response.message = f'window restarted ({dropped} sample(s) dropped)'
        self.get_logger().info(response.message)
        return response

    def _on_incompatible_qos(self, channel: str, status):
        self._qos_incompatible.record(channel, status, self._last_rx.get(channel))

    def _on_message_lost(self, channel: str, status):
        self._load.message_lost(channel, status.total_count)

    # ------------------------------------------------------------------ samples
    def _on_samples_info(self, channel: str, raw: bytes, info):
        """Count the messages that never reached this callback (gaps in the writer's
        publication sequence numbers: the reader queue overflowed, or the transport lost
        them), then take the message."""
        if isinstance(info, dict):
            self._load.sequence(channel, info.get('publication_sequence_number'),
                                info.get('received_timestamp'), time.time_ns())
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
            self._load.arrived(self.get_clock().now().nanoseconds,
                               block.stamp_ns + int(block.offsets_ns[-1]))
        try:
            aligned = self.aligner.push_block(channel, block)
            if aligned.reset:
                self._load.new_run()                # a new run: its own time base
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
        """``input_progress`` (see :mod:`pwl_identifier.stream.flow`): on a change, else every 0.5
        s."""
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

    # ------------------------------------------------------------------ estimates (worker)
    def _hand_over(self, windowed, pending, rx):
        """Give completed windows to the fitting thread; the receive path never waits."""
        self._worker.hand_over(windowed, pending, rx, self.settings['latest_only'])

    def _on_checked(self, est, checked):
        """The order check of a published estimate: the checked estimate (a new object)
        replaces it for /diagnostics, unless the window restarted meanwhile."""
        self._set_estimate(checked, replaces=est)

    def _set_estimate(self, est, replaces=False):
        with self._estimate_lock:
            if replaces is False or self._last_estimate is replaces:
                self._last_estimate = est
        if replaces is False:
            self._last_estimate_at = time.monotonic()

    def _on_estimate(self, est, rx):
        self._set_estimate(est)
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
        trusted = est.trusted
        if not trusted:
            self._untrusted += 1
            if not self.settings['publish_untrusted']:
                return
        self._publish_estimate(est, trusted)
        self._published += 1
        # the sample's own stamp -> its estimate published (node clock)
        self._load.published(self.get_clock().now().nanoseconds, est.t_end_ns)
        # receipt of the message completing the window -> estimate published (in this node)
        self._load.latency(time.monotonic() - rx)

    def _publish_estimate(self, est, trusted: bool):
        params = est.parameters()
        se = est.std_errors()
        names = list(params)
        verdict = est.verdict
        codes = verdict.codes(names) if verdict is not None else \
            [0 if trusted else 1] * len(names)
        pub = self._estimate_pub if trusted else self._untrusted_pub
        pub.publish(cdr.encode_joint_state(
            est.t_end_ns, names, [params[n] for n in names],
            [se.get(n, math.nan) for n in names], [float(c) for c in codes]))

    def destroy_node(self):
        self._worker.stop()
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
        problems = self.aligner.take_problems() + self._extra_problems.take() + \
            self._qos_incompatible.problems(self._last_rx, self._sub_of)
        rin = self._input_report(now, problems)
        queued, skipped = self._worker.queued, self._worker.skipped
        rest = self._estimate_report(now, queued, skipped)
        rload = self._load_report(problems, skipped - self._skipped_reported)
        self._skipped_reported, self._queued_reported = skipped, queued
        name = self.get_fully_qualified_name().lstrip('/')
        hw = self.settings['hardware_id'] or name
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [DiagnosticStatus(level=bytes([min(max(rep.level, 0), 3)]),
                                       name=f'{name}: {suffix}', message=rep.message,
                                       hardware_id=hw,
                                       values=[KeyValue(key=k, value=str(v))
                                               for k, v in rep.values.items()])
                      for suffix, rep in (('input', rin), ('estimate', rest), ('load', rload),
                                          ('spring types', self._choice_report(now)))]
        self._diag_pub.publish(msg)
        for rep in (rest, rload):
            if rep.level == ERROR:
                self.get_logger().warn(rep.message, throttle_duration_sec=5.0)

    def _input_report(self, now: float, problems):
        silent = {c: (None if t is None else now - t) for c, t in self._last_rx.items()}
        stats = self.aligner.stats.as_dict()
        stats['bad_messages'] += self._decode_errors
        rin = input_report(stats, problems, silent, self.settings['stale_timeout'],
                           self.aligner.pending(), self.aligner.period_ns,
                           previous=self._last_stats)
        self._last_stats = stats
        return rin

    def _estimate_report(self, now: float, queued: int, skipped: int):
        s = self.settings
        period_s = self.aligner.period_ns * 1e-9
        stale_after = max(2 * s['stale_timeout'], 3 * s['hop'] * period_s)
        shown = {k: s[k] for k in ('window', 'hop', 'order', 'scheme', 'estimator',
                                   'lowpass_hz')}
        rest = estimate_report(self._last_estimate, filled=self.windowed.filled,
                               window=self.windowed.window, windows_fitted=self._fitted,
                               windows_failed=self._failed, windows_skipped=skipped,
                               max_condition=s['max_condition'], settings=shown,
                               fit_time_max_s=self._fit_time_max,
                               max_order_sensitivity=s['max_order_sensitivity'],
                               history=self._est_log.take(),
                               skipped_since=skipped - self._skipped_reported,
                               queued=queued, queued_before=self._queued_reported,
                               age_s=now - self._last_estimate_at, stale_after_s=stale_after,
                               warnings=self._graph_warnings())
        rest.values['windows_queued'] = str(queued)
        rest.values['windows_untrusted'] = str(self._untrusted)
        rest.values.update(self._load.latency_values())
        return rest

    def _choice_report(self, now: float):
        described = {lk.name: lk.spring for lk in self.desc.links}
        return spring_choice_report(self._choice.latest(), described,
                                    self._choice.period_s, now)

    def _load_report(self, problems, skipped_since: int):
        """The ``load`` status: true lags since the last report and the losses for want of
        speed, each cause apart (see :func:`~pwl_identifier.ros.load.load_report`)."""
        ends = self._worker.pending_ends()
        several = {c for c, sub in self._sub_of.items() if sub.get_publisher_count() > 1}
        period_s = self.aligner.period_ns * 1e-9
        limit = self.settings['max_lag_windows'] * self.settings['window'] * period_s \
            if period_s > 0 else math.inf
        return self._load.report(self.get_clock().now().nanoseconds, ends, problems,
                                 skipped_since, several_publishers=several, max_lag_s=limit,
                                 latest_only=self.settings['latest_only'])


def parameters() -> list:
    """``(name, default, description)`` of every parameter the node declares (for ``--help``)."""
    return [
        *DESCRIPTION_PARAMETERS,
        *settings_help(SETTINGS),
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
