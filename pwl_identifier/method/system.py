"""The description of a lumped mechanical system, shared by every part of the project.

A system is a set of degrees of freedom (DOFs, each a point mass moving along one axis) and a
set of links. Every link joins two DOFs, or a DOF and the ground, with a spring and a linear
viscous damper in parallel (Eq. 22 of Cao et al.). The spring is one of the registered spring
types (:mod:`pwl_identifier.method.springs`): by default symmetric piecewise linear
(``pwl``, Eq. 1: primary stiffness ``k1`` inside ``|delta| <= xs``, secondary stiffness
``k2`` outside), or linear (``linear``, stiffness ``k``). External forces act, and are
measured, at the ``forced`` DOFs.

The description is kept in a ROS 2 parameters YAML file, so that the nodes read the very same
file with ``--ros-args --params-file`` (the tools read it the same way:
:func:`pwl_identifier.method.parameters_file.load_description`)::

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
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Mapping

import numpy as np

from pwl_identifier.method.springs import DEFAULT_KIND, SpringType, spring_kinds, spring_type

__all__ = ['GROUND', 'DescriptionError', 'Link', 'SystemDescription', 'flatten_parameters']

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
