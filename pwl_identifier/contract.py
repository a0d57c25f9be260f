"""The contract of the package with its users: the sample topics and the identifier settings.

One table of the **sample topics** (:data:`TOPICS`: relative name, message type, the
``JointTrajectoryPoint`` field each fills, unit, which joints, QoS) and one schema of the
**identifier settings** (:data:`SETTINGS`: name, type, default, range or choices, description,
read-only). Everything else asks these two:

- the identifier node declares its ``ParameterDescriptor`` s from :data:`SETTINGS` and checks a
  runtime change with :func:`validate_settings`; ``pwl_identify`` and ``pwl_fleet`` take their
  options and defaults from it and check them with the same function;
- ``--help`` of the nodes (:mod:`pwl_identifier.ros.node_help`) and the README's parameter tables
  are written from it (``test/test_contract.py`` fails when the README drifts);
- the aligner, the CDR codec, the bag tools and the simulator take the topic names and fields
  from :data:`TOPICS`;
- both nodes declare the system description from :func:`description_parameters`.

No ROS, no numpy: importable by every layer (the command-line tools start fast).

Units: time in ns, displacement m, velocity m/s, acceleration m/s^2, force N.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any, Iterator, Mapping, NamedTuple, Sequence

from pwl_identifier.threads import BLAS_THREADS_HELP, DEFAULT_BLAS_THREADS

__all__ = [
    'SampleTopic', 'TOPICS', 'SAMPLE_TOPICS', 'TOPIC_FIELD', 'TOPIC_UNIT', 'POINT_FIELDS',
    'SAMPLE_TYPE', 'SAMPLE_QOS_DEPTH', 'topics_for',
    'Setting', 'SETTINGS', 'SETTING', 'DEFAULTS', 'TOOL_SETTINGS', 'TOOL_DEFAULTS',
    'SettingsError',
    'check_setting', 'validate_settings', 'number_of_unknowns', 'ESTIMATORS', 'SCHEMES',
    'NOISE_MODES',
    'DEFAULT_ESTIMATOR', 'DEFAULT_MAX_MSE_RATIO', 'DescriptionParameter',
    'DESCRIPTION_PARAMETERS', 'description_parameters', 'settings_table', 'add_options',
    'description_table',
]

# ====================================================================== the sample topics
#: The message type of every sample topic.
SAMPLE_TYPE = 'trajectory_msgs/msg/JointTrajectory'
#: The fields of ``trajectory_msgs/msg/JointTrajectoryPoint``, in message order.
POINT_FIELDS = ('positions', 'velocities', 'accelerations', 'effort')
#: Keep-last depth of the sample subscriptions by default (the node's ``qos_depth``).
SAMPLE_QOS_DEPTH = 1000


class SampleTopic(NamedTuple):
    """One sample topic of the contract.

    ``joint_names`` of its messages are the DOFs (``joints == 'dofs'``) or the forced DOFs
    (``'forced'``); ``header.stamp + points[k].time_from_start`` is the time of sample ``k``;
    only ``field`` is filled. QoS: reliable, keep-last, volatile.
    """

    name: str
    field: str
    unit: str
    joints: str
    type: str = SAMPLE_TYPE
    reliability: str = 'reliable'
    durability: str = 'volatile'
    history: str = 'keep_last'


#: The sample topics (relative names), in the order the aligner anchors on.
TOPICS = (
    SampleTopic('acceleration', 'accelerations', 'm/s^2', 'dofs'),
    SampleTopic('velocity', 'velocities', 'm/s', 'dofs'),
    SampleTopic('displacement', 'positions', 'm', 'dofs'),
    SampleTopic('force', 'effort', 'N', 'forced'),
)
#: Their names, anchor first.
SAMPLE_TOPICS = tuple(t.name for t in TOPICS)
#: Topic name -> the ``JointTrajectoryPoint`` field it fills.
TOPIC_FIELD = {t.name: t.field for t in TOPICS}
#: Topic name -> unit of its values.
TOPIC_UNIT = {t.name: t.unit for t in TOPICS}


def topics_for(desc) -> tuple[str, ...]:
    """The sample topics a description needs (no ``force`` when nothing is forced)."""
    return tuple(t.name for t in TOPICS if t.joints == 'dofs' or desc.forced)


# ====================================================================== the settings
#: The least-squares schemes, the estimators and the noise modes of
#: :func:`pwl_identifier.method.dpe.identify` (their one home: the method imports them from here,
#: so that the tools need not import the method to parse their options).
SCHEMES = ('joint', 'sequential')
ESTIMATORS = ('exact', 'two_step')
DEFAULT_ESTIMATOR = ESTIMATORS[0]
NOISE_MODES = ('auto', 'off')
#: The data-quality gate's default: a window's MSE over the median of the recent windows'.
DEFAULT_MAX_MSE_RATIO = 10.0


class SettingsError(ValueError):
    """An invalid identifier setting; ``.parameter`` names it, the message says why."""

    def __init__(self, parameter: str, message: str):
        super().__init__(f"'{parameter}': {message}")
        self.parameter = parameter


@dataclass(frozen=True)
class Setting:
    """One setting: its ROS parameter, its check and its command-line option.

    Attributes
    ----------
    name, type, default, description
        ``type`` is ``int``, ``float`` (ints accepted), ``bool`` or ``str``.
    low, high, step : optional
        Inclusive range (``step`` for integers: ``low + k * step``).
    choices : tuple of str, optional
        The allowed strings.
    rule : (callable, str), optional
        A further test of the value and what it asks for.
    read_only : bool
        Fixed at start (a ROS read-only parameter).
    restarts : tuple of {'window', 'aligner'}
        What a runtime change rebuilds (the window restarts either way).
    option : str, optional
        The option of ``pwl_identify`` and ``pwl_fleet`` that sets it (a ``bool`` one turns it
        off, ``option_help`` says how); ``tools``: the tools read it (from the parameters file,
        and the option).
    """

    name: str
    type: type
    default: Any
    description: str
    low: float | None = None
    high: float | None = None
    step: int | None = None
    choices: tuple | None = None
    rule: tuple | None = None
    read_only: bool = False
    restarts: tuple = ()
    option: str | None = None
    tools: bool = False
    option_help: str | None = None

    def allowed(self) -> str:
        """What the value must be, in words (messages, ``--help``, the README)."""
        if self.type is bool:
            return 'true or false'
        if self.choices:
            return 'one of ' + ', '.join(repr(c) for c in self.choices)
        if self.type is str:
            return 'a string'
        if self.type is int:
            steps = f' in steps of {self.step}' if self.step and self.step > 1 else ''
            return f'an integer in {int(self.low)}..{int(self.high)}{steps}'
        return f'a number in [{self.low:g}, {self.high:g}]'


_W, _A = ('window',), ('aligner',)


def _ratio_rule(v) -> bool:
    return v == 0 or v > 1


SETTINGS = (
    Setting('window', int, 1000, 'Samples per identification window (more than the unknowns).',
            10, 10_000_000, restarts=_W, option='--window', tools=True),
    Setting('hop', int, 500, 'New aligned samples between two refits.', 1, 10_000_000,
            restarts=_W, option='--hop', tools=True),
    Setting('order', int, 9, 'Highest odd Legendre order p of each PWL link (Eqs. 22-24).',
            5, 49, step=2, restarts=_W, option='--order', tools=True),
    Setting('scheme', str, 'joint', "Least-squares scheme: 'joint' (all equations at once) or "
            "'sequential' (the paper's, for a chain forced at one end).", choices=SCHEMES,
            restarts=_W, option='--scheme', tools=True),
    Setting('estimator', str, DEFAULT_ESTIMATOR, "Estimate to publish: 'exact' (the "
            "exact-basis estimate, seeded by the closed form) or 'two_step' (the paper's closed "
            "form alone).", choices=ESTIMATORS, restarts=_W, option='--estimator',
            tools=True),
    Setting('publish_untrusted', bool, True, 'Publish windows whose verdict is not ok on '
            '~/estimate_untrusted (false: not at all). ~/estimate only ever carries trusted '
            'windows.'),
    Setting('lowpass_hz', float, 0.0, 'Zero-phase low-pass cut-off applied inside each '
            'window, Hz (0 = off).', 0.0, 1e7, restarts=_W, option='--lowpass',
            tools=True),
    Setting('denoise', str, 'auto', "Noisy windows: 'auto' estimates each channel's noise, "
            "fuses the kinematic channels and fits without the errors-in-variables bias; 'off' "
            'does not.', choices=NOISE_MODES, restarts=_W, option='--noise',
            tools=True),
    Setting('sample_rate_hz', float, 0.0, 'Sample rate of the input, Hz (0 = estimate from '
            'the stream).', 0.0, 1e9, restarts=_W + _A, tools=True),
    Setting('align_tolerance', float, 0.25, "Channels' samples within this fraction of the "
            'sample period are one instant.', 0.01, 0.49, restarts=_A, tools=True),
    Setting('stale_timeout', float, 1.0, 'A topic silent for longer than this is reported '
            'stale, s.', 0.01, 3600.0),
    Setting('diagnostics_period', float, 1.0, 'Period of /diagnostics, s.', 0.05, 60.0,
            read_only=True),
    Setting('max_condition', float, 1e8, 'Condition number above which a window is reported '
            'ill-conditioned.', 1.0, 1e300),
    Setting('order_check', bool, True, 'Also fit order p + 2 and warn when the estimates move '
            'by more than max_order_sensitivity: the truncation bias the standard errors miss.',
            restarts=_W, option='--no-order-check', tools=True,
            option_help='skip the order p + 2 fit that reports how much each estimate moves (the '
                        'truncation-bias check, on by default as in the node)'),
    Setting('compare_springs_period', float, 30.0, 'At most once per this many seconds, '
            "compare linear, symmetric, bilinear and asymmetric spring types on a window (in a "
            'thread of its own, after its estimate is published) and report on /diagnostics '
            'which one the data support, WARN when it contradicts the description (0 = never).',
            0.0, 1e6),
    Setting('max_order_sensitivity', float, 0.1, 'Relative change of an estimate from p to '
            'p + 2 above which the window is reported biased by the series truncation.',
            0.0, 1e6),
    Setting('max_mse_ratio', float, DEFAULT_MAX_MSE_RATIO, 'Data-quality gate: a window whose '
            "residual (MSE) exceeds this many times the median of the recent windows' is "
            'reported not trusted (0 = off).', 0.0, 1e300, rule=(_ratio_rule, '> 1 (0 = off)'),
            restarts=_W),
    Setting('max_lag_windows', float, 2.0, "Lag from a sample's stamp to the publication of "
            "its window's estimate (node clock) above which /diagnostics warns that the node "
            'falls behind, in window durations (window / sample rate).', 0.01, 1e6),
    Setting('max_pending', int, 20000, 'Most samples held per topic waiting for the other '
            'topics.', 100, 100_000_000, restarts=_A),
    Setting('latest_only', bool, False, 'Windows are fitted in a worker thread; while it is '
            'busy, queue every completed window (false; beyond 100 the oldest are skipped) or '
            'keep only the newest (true: lowest latency when fits are slower than the hop).'),
    Setting('qos_depth', int, SAMPLE_QOS_DEPTH, 'Keep-last depth of the sample subscriptions '
            '(hold >= 1 s of messages).', 1, 1_000_000, read_only=True),
    Setting('reliability', str, 'reliable', "QoS reliability of the sample subscriptions: "
            "'reliable' (lossless lab use; a BEST_EFFORT publisher does not match, /diagnostics "
            "says so) or 'best_effort' (matches sensor-style publishers, "
            'qos_profile_sensor_data; messages may be lost). '
            'qos_overrides.<topic>.subscription.reliability overrides it per topic.',
            choices=('reliable', 'best_effort'), read_only=True),
    Setting('hardware_id', str, '', 'hardware_id of the diagnostic statuses.', read_only=True),
    Setting('blas_threads', int, DEFAULT_BLAS_THREADS,
            BLAS_THREADS_HELP[0].upper() + BLAS_THREADS_HELP[1:] + '.', 0, 1024,
            read_only=True),
)
#: The settings by name.
SETTING = {s.name: s for s in SETTINGS}
#: Defaults by name.
DEFAULTS = {s.name: s.default for s in SETTINGS}
#: The settings ``pwl_identify`` and ``pwl_fleet`` read (from the parameters file / options).
TOOL_SETTINGS = tuple(s.name for s in SETTINGS if s.tools)
#: Their defaults.
TOOL_DEFAULTS = {k: DEFAULTS[k] for k in TOOL_SETTINGS}


def _is_bool(v) -> bool:
    return isinstance(v, bool) or type(v).__name__ in ('bool', 'bool_')     # numpy's too


def _is_int(v) -> bool:
    return isinstance(v, numbers.Integral) and not _is_bool(v)


def _is_num(v) -> bool:
    return isinstance(v, numbers.Real) and not _is_bool(v)


def _fits(s: Setting, v) -> bool:
    if s.type is bool:
        return _is_bool(v)
    if s.type is str:
        return isinstance(v, str) and (not s.choices or v in s.choices)
    if s.type is int:
        if not _is_int(v) or not s.low <= v <= s.high:
            return False
        return not s.step or (v - s.low) % s.step == 0
    return _is_num(v) and math.isfinite(v) and s.low <= v <= s.high


def check_setting(name: str, value) -> None:
    """Check one setting against :data:`SETTINGS`; raise :class:`SettingsError` naming it."""
    s = SETTING[name]
    if not _fits(s, value):
        raise SettingsError(name, f'must be {s.allowed()}, got {value!r}')
    if s.rule is not None and not s.rule[0](value):
        raise SettingsError(name, f'must be {s.rule[1]}, got {value!r}')


def number_of_unknowns(desc, order: int) -> int:
    """Unknowns of the DPE least squares (Eqs. 22-24): masses, dampers, spring coefficients."""
    n = desc.n_dofs
    for link in desc.links:
        n += 1 + len(link.type.dpe_terms(order))
    return n


def validate_settings(desc, settings: Mapping | None = None, /, **more) -> None:
    """Check identifier settings; raise :class:`SettingsError` naming the first bad one.

    Parameters
    ----------
    desc : SystemDescription
    settings : mapping, optional
        Settings by name (:data:`SETTINGS`); keyword arguments add to it. Each given one is
        checked against its schema entry; the missing ones take their defaults. ``polish``
        (an older spelling of ``estimator``: ``True`` means ``'exact'``) is accepted.

    Beyond each setting's own range, the window must exceed the number of unknowns of the
    least squares (and, with ``order_check``, those at order p + 2 when p + 2 <= 49), and
    ``lowpass_hz`` must be below the Nyquist frequency when the sample rate is given.
    """
    given = {**(settings or {}), **more}
    polish = given.pop('polish', None)
    if polish is not None and not _is_bool(polish):
        raise SettingsError('polish', f'must be true or false, got {polish!r}')
    unknown = sorted(set(given) - set(SETTING))
    if unknown:
        raise SettingsError(unknown[0], 'no such setting')
    for name in ('order', 'window', *given):    # the order first: the window's check needs it
        if name in given:
            check_setting(name, given[name])
    s = {**DEFAULTS, **given}
    order, window = s['order'], s['window']
    need = number_of_unknowns(desc, order)
    if window <= need:
        raise SettingsError('window', f'must exceed the {need} unknowns of this system at '
                                      f'order {order}, got {window}')
    if s['order_check'] and order + 2 <= 49:
        need2 = number_of_unknowns(desc, order + 2)
        if window <= need2:
            raise SettingsError('window', f'must exceed the {need2} unknowns of the order check '
                                          f'at order {order + 2}, got {window} (or set '
                                          f'order_check false)')
    rate, cut = s['sample_rate_hz'], s['lowpass_hz']
    if cut > 0 and rate > 0 and cut >= rate / 2:
        raise SettingsError('lowpass_hz', f'must be below the Nyquist frequency '
                                          f'{rate / 2:g} Hz, got {cut:g}')


def _fmt(v) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, str):
        return f"'{v}'"
    if isinstance(v, (list, tuple)):
        return '[' + ', '.join(_fmt(x) for x in v) + ']'
    return f'{v:g}' if isinstance(v, float) else str(v)


def add_options(parser, names: Sequence[str] = TOOL_SETTINGS) -> None:
    """Add the command-line options of the settings ``names`` that have one to an
    ``argparse`` parser (``dest`` = the setting's name, default None = not given)."""
    for name in names:
        s = SETTING[name]
        if not s.option:
            continue
        if s.type is bool:
            parser.add_argument(s.option, dest=s.name, action='store_false', default=None,
                                help=s.option_help)
            continue
        text = s.description[0].lower() + s.description[1:].rstrip('.')
        parser.add_argument(s.option, dest=s.name, type=s.type, choices=s.choices,
                            metavar=None if s.choices else s.name.upper(),
                            help=f'{text} (default {_fmt(s.default)})'.replace('%', '%%'))


def settings_table(settings: Sequence[Setting] = SETTINGS) -> str:
    """The README's Markdown table of ``settings`` (name, default, allowed, description)."""
    rows = ['| parameter | default | allowed | description |', '| --- | --- | --- | --- |']
    for s in settings:
        ro = ' Read-only.' if s.read_only else ''
        allowed = s.allowed() + (f', {s.rule[1]}' if s.rule else '')
        rows.append(f'| `{s.name}` | `{_fmt(s.default)}` | {allowed} | {s.description}{ro} |')
    return '\n'.join(rows) + '\n'


def description_table() -> str:
    """The README's Markdown table of the system description's parameters."""
    rows = ['| parameter | default | description |', '| --- | --- | --- |']
    for p in DESCRIPTION_PARAMETERS:
        default = 'required' if p.default is None else f'`{_fmt(p.default)}`'
        rows.append(f'| `{p.name}` | {default} | {p.description} Read-only. |')
    return '\n'.join(rows) + '\n'


# ====================================================================== the system description
class DescriptionParameter(NamedTuple):
    """A parameter of the system description
    (:class:`pwl_identifier.method.system.SystemDescription`), declared read-only by both nodes.
    ``default`` None: required; ``'<link>'`` in the name stands for each link."""

    name: str
    type: type
    default: Any
    description: str


#: The system description's parameters, in declaration order.
DESCRIPTION_PARAMETERS = (
    DescriptionParameter('dofs', list, None, 'Degrees of freedom, in order (the system '
                         'description).'),
    DescriptionParameter('links', list, None, 'Links (spring + parallel damper), in order.'),
    DescriptionParameter('forced', list, [], 'DOFs where a measured external force acts.'),
    DescriptionParameter('<link>.between', list, None, 'The two ends of the link (a DOF or '
                         'ground); delta = x_b - x_a.'),
    DescriptionParameter('<link>.spring', str, 'pwl', "Spring of the link, a registered spring "
                         "type: 'pwl' (symmetric PWL, Eq. 1), 'linear', 'bilinear' (one knot "
                         "of either sign), 'asymmetric' (two knots)."),
)


def description_parameters(links: Sequence[str] | None = None) -> Iterator[DescriptionParameter]:
    """The description's parameters: the top-level ones (``links`` None), or those of every
    link of ``links`` (``<link>`` replaced by its name)."""
    for p in DESCRIPTION_PARAMETERS:
        if '<link>' not in p.name:
            if links is None:
                yield p
            continue
        for link in links or ():
            yield p._replace(name=p.name.replace('<link>', link),
                             description=p.description.replace('the link', f'link {link}'))
