"""The description of a lumped mechanical system, shared by every part of the project.

A system is a set of degrees of freedom (DOFs, each a point mass moving along one axis) and a
set of links. Every link joins two DOFs, or a DOF and the ground, with a spring and a linear
viscous damper in parallel (Eq. 22 of Cao et al.). The spring is one of the registered spring
types (:mod:`pwl_identifier.method.springs`): by default symmetric piecewise linear
(``pwl``, Eq. 1: primary stiffness ``k1`` inside ``|delta| <= xs``, secondary stiffness
``k2`` outside), or linear (``linear``, stiffness ``k``). External forces act, and are
measured, at the ``forced`` DOFs.

The description is kept in a ROS 2 parameters YAML file, so that the nodes read the very same
file with ``--ros-args --params-file``::

    /**:
      ros__parameters:
        dofs: [x1, x2, x3]
        links: [f, g, h]
        forced: [x3]
        x1: {m: 50.0}
        f: {between: [ground, x1], spring: pwl, c: 10.0, k1: 5000.0, k2: 3000.0, xs: 0.01}
        ...

Sign convention: a link ``between: [a, b]`` has the relative displacement
``delta = x_b - x_a`` (``x_ground = 0``); its force ``f(delta) + c * d(delta)/dt`` acts on ``a``
with a plus sign and on ``b`` with a minus sign in ``m_i * a_i + sum(...) = u_i``. This is
Eq. (27): ``f(x1)`` between ground and x1, ``g(x2 - x1)`` between x1 and x2.

True values (``<dof>.m``, ``<link>.c`` and the parameters of the link's spring type, e.g.
``<link>.k1``, ``<link>.k2``, ``<link>.xs`` or ``<link>.k``) may sit in the
same file; the simulator uses them, the identifier ignores them.
Units are SI: kg, N s/m, N/m, m.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from pwl_identifier.method.springs import DEFAULT_KIND, SpringType, spring_kinds, spring_type

__all__ = [
    'GROUND', 'DescriptionError', 'Link', 'SystemDescription',
    'load_description', 'load_parameters_file', 'flatten_parameters',
]

#: The name of the fixed reference a link may attach to.
GROUND = 'ground'
_RESERVED = {GROUND, 'dofs', 'links', 'forced'}


class DescriptionError(ValueError):
    """An invalid system description; the message names the offending key."""


@dataclass(frozen=True)
class Link:
    """A spring with a parallel linear damper between two DOFs (or a DOF and the ground).

    Attributes
    ----------
    name : str
        Link name, the prefix of its parameter names (``<name>.c``, ``<name>.k1`` ...).
    between : tuple of str
        ``(a, b)``; the relative displacement is ``x_b - x_a`` with ``x_ground = 0``.
    spring : str
        Kind of spring, a registered spring type
        (:func:`pwl_identifier.method.springs.spring_kinds`: ``'pwl'``, symmetric piecewise linear,
        Eq. 1; ``'linear'`` ...).
    """

    name: str
    between: tuple[str, str]
    spring: str

    @cached_property
    def type(self) -> SpringType:
        """The link's spring type (:mod:`pwl_identifier.method.springs`; looked up once)."""
        return spring_type(self.spring)

    def parameter_names(self) -> list[str]:
        """Physical parameter names of this link, in the project's fixed order."""
        return self.type.names(self.name)


@dataclass(frozen=True)
class SystemDescription:
    """DOFs, links and forced DOFs of a lumped system, validated on construction.

    Parameters
    ----------
    dofs : sequence of str
        Degree-of-freedom names, in order.
    links : sequence of Link
        The links, in order.
    forced : sequence of str
        DOFs at which an external force acts and is measured.
    truth : mapping of str to float, optional
        True parameter values by name (``x1.m``, ``f.k1`` ...), for the simulator and for
        comparisons. The identifier never reads it.
    """

    dofs: tuple[str, ...]
    links: tuple[Link, ...]
    forced: tuple[str, ...] = ()
    truth: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, 'dofs', tuple(self.dofs))
        object.__setattr__(self, 'links', tuple(self.links))
        object.__setattr__(self, 'forced', tuple(self.forced))
        object.__setattr__(self, 'truth', dict(self.truth))
        self._validate()
        B = np.zeros((len(self.links), len(self.dofs)))
        for i, link in enumerate(self.links):
            a, b = link.between
            if a != GROUND:
                B[i, self.dofs.index(a)] -= 1.0
            if b != GROUND:
                B[i, self.dofs.index(b)] += 1.0
        B.setflags(write=False)
        object.__setattr__(self, '_incidence', B)

    # ------------------------------------------------------------------ validation
    def _validate(self):
        seen = self._validate_dofs()
        if not self.links:
            raise DescriptionError("'links' must list at least one link")
        names = set()
        for link in self.links:
            self._validate_link(link, seen, names)
            names.add(link.name)
        for d in self.dofs:
            if not any(d in link.between for link in self.links):
                raise DescriptionError(f"DOF {d!r} has no link ('links' must attach every DOF)")
        for d in self.forced:
            if d not in seen:
                raise DescriptionError(f"'forced': unknown DOF {d!r} (DOFs: {list(self.dofs)})")
        if len(set(self.forced)) != len(self.forced):
            raise DescriptionError("'forced' lists a DOF twice")
        self._validate_truth()

    def _validate_dofs(self) -> set:
        """The DOF names, checked; their set."""
        if not self.dofs:
            raise DescriptionError("'dofs' must list at least one degree of freedom")
        seen = set()
        for d in self.dofs:
            if not isinstance(d, str) or not d or '.' in d or d in _RESERVED:
                raise DescriptionError(f"'dofs': invalid DOF name {d!r}")
            if d in seen:
                raise DescriptionError(f"'dofs': DOF {d!r} is listed twice")
            seen.add(d)
        return seen

    def _validate_link(self, link, dofs: set, names: set):
        """``link`` against the DOFs and the link names before it."""
        if not isinstance(link.name, str) or not link.name or '.' in link.name \
                or link.name in _RESERVED:
            raise DescriptionError(f"'links': invalid link name {link.name!r}")
        if link.name in names:
            raise DescriptionError(f"'links': link {link.name!r} is listed twice")
        if link.name in dofs:
            raise DescriptionError(f"'links': link {link.name!r} has the name of a DOF")
        if len(link.between) != 2:
            raise DescriptionError(
                f"'{link.name}.between' must name two ends, got {list(link.between)!r}")
        for end in link.between:
            if end != GROUND and end not in dofs:
                raise DescriptionError(
                    f"'{link.name}.between': unknown DOF {end!r} (DOFs: {list(self.dofs)})")
        if link.between[0] == link.between[1]:
            raise DescriptionError(f"'{link.name}.between': both ends are {link.between[0]!r}")
        if link.spring not in spring_kinds():
            raise DescriptionError(
                f"'{link.name}.spring' must be one of {spring_kinds()}, got {link.spring!r}")

    def _validate_truth(self):
        names = set(self.parameter_names())
        types = {link.name: link.type for link in self.links}
        for key, value in self.truth.items():
            if key not in names:
                raise DescriptionError(f"true value {key!r} names no parameter of this system")
            if not isinstance(value, (int, float)) or isinstance(value, bool) \
                    or not math.isfinite(value):
                raise DescriptionError(f"'{key}' must be a finite number, got {value!r}")
            owner, short = key.split('.', 1)
            if short == 'm':
                why = None if value > 0 else 'must be positive'
            elif short == 'c':
                why = None if value >= 0 else 'must not be negative'
            else:
                why = types[owner].check_value(short, value)
            if why:
                raise DescriptionError(f"'{key}' {why}, got {value!r}")

    # ------------------------------------------------------------------ queries
    @property
    def n_dofs(self) -> int:
        return len(self.dofs)

    def dof_index(self, name: str) -> int:
        """Index of a DOF in :attr:`dofs`; ``-1`` for the ground."""
        if name == GROUND:
            return -1
        return self.dofs.index(name)

    def link(self, name: str) -> Link:
        for link in self.links:
            if link.name == name:
                return link
        raise KeyError(name)

    def links_at(self, dof: str) -> list[Link]:
        """Links attached to ``dof``."""
        return [link for link in self.links if dof in link.between]

    def parameter_names(self) -> list[str]:
        """All physical parameter names: masses first, then each link's parameters."""
        names = [f'{d}.m' for d in self.dofs]
        for link in self.links:
            names.extend(link.parameter_names())
        return names

    def unit(self, name: str) -> str:
        """SI unit of a parameter or estimate name (``'x1.m'`` -> ``'kg'``; a link's spring
        parameters from its spring type, also those of the type it reduces to); ``''`` if
        unknown."""
        owner, _, short = name.partition('.')
        if short == 'm':
            return 'kg'
        if short == 'c':
            return 'N s/m'
        for link in self.links:
            if link.name == owner:
                t = link.type
                return t.units.get(short) or t.without_knots().units.get(short, '')
        return ''

    def incidence(self) -> np.ndarray:
        """Signed incidence matrix ``B`` of shape (n_links, n_dofs).

        ``delta = B @ x`` gives every link's relative displacement (``x_b - x_a``), and the
        generalised force of the links on the DOFs in ``m a + B.T f_link = u`` is ``B.T @ f``
        with the sign convention of the module docstring, so ``B[l, a] = -1``, ``B[l, b] = +1``.
        The array is read-only (computed once per description).
        """
        return self._incidence

    def require_truth(self, what: str = 'the simulator') -> dict[str, float]:
        """The true values, checked complete (masses, dampers, springs) for ``what``."""
        missing = [n for n in self.parameter_names() if n not in self.truth]
        if missing:
            raise DescriptionError(f'{what} needs {missing[0]!r} (missing: {", ".join(missing)})')
        return dict(self.truth)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_parameters(cls, params: Mapping[str, Any]) -> 'SystemDescription':
        """Build from flat ROS-style parameters (``{'dofs': [...], 'f.between': [...], ...}``).

        Nested mappings (as read from YAML) are accepted too. Keys that belong to neither the
        description nor its true values (node settings such as ``rate_hz``) are ignored.
        """
        flat = flatten_parameters(params)
        for key in ('dofs', 'links'):
            if key not in flat:
                raise DescriptionError(f'missing key {key!r}')
        dofs = _string_list(flat, 'dofs')
        link_names = _string_list(flat, 'links')
        forced = _string_list(flat, 'forced') if 'forced' in flat else []
        links = []
        for name in link_names:
            if not isinstance(name, str):
                raise DescriptionError(f"'links': invalid link name {name!r}")
            between_key, spring_key = f'{name}.between', f'{name}.spring'
            if between_key not in flat:
                raise DescriptionError(f'missing key {between_key!r}')
            between = _string_list(flat, between_key)
            spring = flat.get(spring_key, DEFAULT_KIND)
            if not isinstance(spring, str):
                raise DescriptionError(f"{spring_key!r} must be a string, got {spring!r}")
            links.append(Link(name, tuple(between), spring))
        truth = {}
        for d in dofs:
            if isinstance(d, str) and f'{d}.m' in flat:
                truth[f'{d}.m'] = flat[f'{d}.m']
        for link in links:
            truth.update(_link_truth(flat, link))
        for key, value in truth.items():
            if isinstance(value, int) and not isinstance(value, bool):
                truth[key] = float(value)
        return cls(tuple(dofs), tuple(links), tuple(forced), truth)

    def to_parameters(self, with_truth: bool = True) -> dict[str, Any]:
        """Flat ROS-style parameters, the inverse of :meth:`from_parameters`."""
        out: dict[str, Any] = {'dofs': list(self.dofs), 'links': [lk.name for lk in self.links],
                               'forced': list(self.forced)}
        for link in self.links:
            out[f'{link.name}.between'] = list(link.between)
            out[f'{link.name}.spring'] = link.spring
        if with_truth:
            out.update(self.truth)
        return out


def _link_truth(flat: Mapping[str, Any], link: Link) -> dict:
    """The true values of ``link`` in ``flat``; a parameter of another spring type is an
    error that names the type it belongs to."""
    if link.spring not in spring_kinds():
        return {}                      # _validate names the kind
    own = ('c',) + link.type.parameters
    out = {f'{link.name}.{k}': flat[f'{link.name}.{k}'] for k in own if f'{link.name}.{k}' in flat}
    for kind in spring_kinds():
        for k in spring_type(kind).parameters:
            if k not in own and f'{link.name}.{k}' in flat:
                raise DescriptionError(
                    f"'{link.name}.{k}' given for a {link.spring} link (use "
                    f"{', '.join(own[1:])} or spring: {kind})")
    return out


def _string_list(flat: Mapping[str, Any], key: str) -> list[str]:
    value = flat[key]
    if isinstance(value, str) or not isinstance(value, (list, tuple)):
        raise DescriptionError(f'{key!r} must be a list of names, got {value!r}')
    for v in value:
        if isinstance(v, bool):
            raise DescriptionError(
                f'{key!r} must be a list of names, got {value!r}: unquoted y, n, yes, no, on, '
                'off, true, false are booleans in ROS 2 parameter files (YAML 1.1); quote a '
                "name like that, e.g. [x, 'y']")
        if not isinstance(v, str):
            raise DescriptionError(f'{key!r} must be a list of names, got {value!r}')
    return list(value)


def flatten_parameters(params: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    """Flatten nested mappings into ROS 2 dotted parameter names (``{'f': {'c': 1}}`` ->
    ``{'f.c': 1}``)."""
    flat: dict[str, Any] = {}
    for key, value in params.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            flat.update(flatten_parameters(value, name + '.'))
        else:
            flat[name] = value
    return flat


#: Plain (unquoted) scalars that rcl's parameter-file parser reads as booleans (YAML 1.1 style).
_RCL_TRUE = frozenset({'Y', 'y', 'yes', 'Yes', 'YES', 'true', 'True', 'TRUE', 'on', 'On', 'ON'})
_RCL_FALSE = frozenset({'N', 'n', 'no', 'No', 'NO', 'false', 'False', 'FALSE', 'off', 'Off',
                        'OFF'})
#: What C's ``strtol(s, &end, 0)`` reads in full (decimal, 0x hex, leading-0 octal).
_C_INT = re.compile(r'\s*[+-]?(?:0[xX][0-9a-fA-F]+|0[0-7]*|[1-9][0-9]*)')
#: What C's ``strtod`` reads in full (decimal, hex float, inf, infinity, nan).
_C_FLOAT = re.compile(
    r'\s*[+-]?(?:(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?'
    r'|0[xX](?:[0-9a-fA-F]+\.?[0-9a-fA-F]*|\.[0-9a-fA-F]+)(?:[pP][+-]?[0-9]+)?'
    r'|(?i:inf(?:inity)?|nan(?:\([0-9A-Za-z_]*\))?))')
_YAML_SPECIAL_FLOATS = {'.nan': math.nan, '.NaN': math.nan, '.NAN': math.nan}
for _s in ('.inf', '.Inf', '.INF'):
    _YAML_SPECIAL_FLOATS.update({_s: math.inf, '+' + _s: math.inf, '-' + _s: -math.inf})


def _rcl_scalar(value: str, quoted: bool):
    """A scalar typed as rcl's parameter-file parser types it (``get_value`` of rcl_yaml_param_
    parser): quoted -> str; else bool (``y``, ``yes``, ``on``, ``true`` ... and their ``n``
    counterparts), int (``strtol`` base 0), float (``strtod``, ``.inf``, ``.nan``), else str."""
    if quoted:
        return value
    if value in _RCL_TRUE:
        return True
    if value in _RCL_FALSE:
        return False
    if _C_INT.fullmatch(value):
        text = value.strip()
        sign = -1 if text.startswith('-') else 1
        digits = text.lstrip('+-')
        if digits[:2] in ('0x', '0X'):
            number = int(digits, 16)
        elif len(digits) > 1 and digits[0] == '0':
            number = int(digits, 8)
        else:
            number = int(digits)
        number *= sign
        if -2 ** 63 <= number < 2 ** 63:    # out of range: strtol fails, strtod reads it
            return number
    if value in _YAML_SPECIAL_FLOATS:
        return _YAML_SPECIAL_FLOATS[value]
    if _C_FLOAT.fullmatch(value):
        text = value.strip()
        body = text.lstrip('+-')
        if body[:2] in ('0x', '0X'):
            number = float.fromhex(body)
        elif body[:3].lower() == 'nan':
            number = math.nan
        else:
            number = float(body)
        return -number if text.startswith('-') else number
    return value


def _bool_hint(value: str) -> str:
    return (f" ({value!r} unquoted is a boolean to ROS 2, as in YAML 1.1: quote it, \"{value}\", "
            "to use it as a name)") if value in _RCL_TRUE | _RCL_FALSE else ''


class _Frame:
    """An open mapping (``key`` pending or ``_NO_KEY``) or list (``first``: its first item's
    type and text) while a parameters file is parsed."""

    __slots__ = ('value', 'key', 'first')

    def __init__(self, value):
        self.value, self.key, self.first = value, _NO_KEY, None


_NO_KEY = object()


def _parse_parameters_yaml(text: str, where: str):
    """Parse a ROS 2 parameters file the way rcl's parser (the nodes' ``--params-file``) does.

    The document becomes nested dicts, lists and typed scalars (see :func:`_rcl_scalar`).
    As rcl, it refuses aliases (``*name``: no recursive alias or alias bomb is ever expanded),
    lists of mixed types (``[x, y]``: unquoted ``y`` is a boolean), lists of lists or
    mappings, and empty unquoted values.
    """
    import yaml

    def fail(event, message):
        raise DescriptionError(f'{where}: line {event.start_mark.line + 1}: {message}')

    stack: list[_Frame] = []
    root: list = []

    def add(event, value, text=None):
        if not stack:
            if root:
                fail(event, 'more than one YAML document (a parameters file has one)')
            root.append(value)
            return
        top = stack[-1]
        if isinstance(top.value, list):
            if isinstance(value, (dict, list)):
                fail(event, 'a list of lists or mappings is not a ROS 2 parameter value')
            if top.first is None:
                top.first = (type(value), text)
            elif top.first[0] is not type(value):
                t0, text0 = top.first
                fail(event, f'a list mixes {t0.__name__} and {type(value).__name__} items, '
                     'which ROS 2 refuses ("Sequence should be of same type")'
                     + _bool_hint(text if isinstance(value, bool) else text0))
            top.value.append(value)
        elif top.key is _NO_KEY:
            if isinstance(value, (dict, list)):
                fail(event, 'a mapping key must be a name, not a list or mapping')
            top.key = text
        else:
            top.value[top.key] = value
            top.key = _NO_KEY

    try:
        for event in yaml.parse(text, Loader=getattr(yaml, 'CSafeLoader', yaml.SafeLoader)):
            if isinstance(event, yaml.AliasEvent):
                fail(event, f'alias *{event.anchor} refused: ROS 2 parameter files do not '
                     'support YAML aliases (write the value out)')
            if isinstance(event, yaml.ScalarEvent):
                is_key = bool(stack) and isinstance(stack[-1].value, dict) \
                    and stack[-1].key is _NO_KEY
                quoted = event.style in ("'", '"')
                if is_key:
                    add(event, event.value, event.value)
                    continue
                if not quoted and event.value == '':
                    fail(event, 'no value (an empty value is not a ROS 2 parameter)')
                add(event, _rcl_scalar(event.value, quoted), event.value)
            elif isinstance(event, (yaml.SequenceStartEvent, yaml.MappingStartEvent)):
                frame = _Frame([] if isinstance(event, yaml.SequenceStartEvent) else {})
                add(event, frame.value)
                stack.append(frame)
            elif isinstance(event, (yaml.SequenceEndEvent, yaml.MappingEndEvent)):
                stack.pop()
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        at = f' at line {mark.line + 1}' if mark is not None else ''
        raise DescriptionError(f'{where}: not valid YAML{at} ({exc.__class__.__name__}: '
                               f'{getattr(exc, "problem", None) or exc})') from None
    return root[0] if root else None


def load_parameters_file(path: str | Path, node: str | None = None) -> dict[str, Any]:
    """Read the flat ``ros__parameters`` of a ROS 2 parameters YAML file.

    Sections apply in the order ROS 2 applies them: the wildcard ``/**`` first, then the
    section of ``node`` (a node name, with or without namespace), whose values win.
    Without ``node``, every section's parameters are merged in file order.

    Values are read as rcl reads them for the nodes (``--ros-args --params-file``), so every
    tool sees the file the way the nodes do: unquoted ``y``, ``n``, ``yes``, ``no``, ``on``,
    ``off`` are booleans; ``1e3`` is a float; aliases are refused; a list holds one type.

    Raises
    ------
    DescriptionError
        If the file cannot be read (or is not a regular file), or is not a parameters file
        rcl would accept; the message names the line.
    """
    path = Path(path)
    try:
        if path.exists() and not path.is_file():
            raise DescriptionError(f'parameters file {str(path)!r} is not a regular file')
        text = path.read_text()
    except OSError as exc:
        raise DescriptionError(f'cannot read parameters file {str(path)!r}: {exc.strerror}') \
            from None
    except UnicodeDecodeError:
        raise DescriptionError(f'{path}: not a text (UTF-8) file') from None
    doc = _parse_parameters_yaml(text, str(path))
    if not isinstance(doc, Mapping):
        raise DescriptionError(f'{path}: expected a mapping of node names to ros__parameters')
    flat: dict[str, Any] = {}
    sections = []
    for key, section in doc.items():
        if not isinstance(section, Mapping) or 'ros__parameters' not in section:
            raise DescriptionError(f"{path}: section {key!r} has no 'ros__parameters'")
        sections.append((str(key), section['ros__parameters'] or {}))
    if node is None:
        chosen = [s for _, s in sections]
    else:
        bare = node.rsplit('/', 1)[-1]
        chosen = [s for k, s in sections if k in ('/**', '**')]
        chosen += [s for k, s in sections if k.lstrip('/') in (node.lstrip('/'), bare)
                   or k.endswith('/' + bare)]
    for section in chosen:
        if not isinstance(section, Mapping):
            raise DescriptionError(f'{path}: ros__parameters must be a mapping')
        flat.update(flatten_parameters(section))
    return flat


def load_description(source: str | Path | Mapping[str, Any],
                     node: str | None = None) -> SystemDescription:
    """Load a :class:`SystemDescription` from a parameters YAML file or a mapping.

    Parameters
    ----------
    source : path or mapping
        A ROS 2 parameters file (``/**: ros__parameters: ...``), or the (flat or nested)
        parameters themselves.
    node : str, optional
        Node name whose section to apply after ``/**`` (see :func:`load_parameters_file`).

    Raises
    ------
    DescriptionError
        With a message naming the key that is missing or invalid.
    """
    if isinstance(source, Mapping):
        params = source
        if 'ros__parameters' in params:
            params = params['ros__parameters']
        elif len(params) == 1 and isinstance(next(iter(params.values())), Mapping) \
                and 'ros__parameters' in next(iter(params.values())):
            params = next(iter(params.values()))['ros__parameters']
        return SystemDescription.from_parameters(params)
    return SystemDescription.from_parameters(load_parameters_file(source, node))
