"""``--help`` of the ROS 2 node executables: their parameters, descriptions and defaults.

ROS-free, so that ``pwl_identifier_node --help`` answers before (and without) ``rclpy.init``.
"""
from __future__ import annotations

import textwrap
from typing import Iterable, Sequence

from pwl_identifier.contract import DESCRIPTION_PARAMETERS as _DESCRIPTION

__all__ = ['DESCRIPTION_PARAMETERS', 'REQUIRED', 'Text', 'wants_help', 'parameters_help',
           'settings_help']

#: The default shown for a parameter that has none (it must be given).
REQUIRED = object()


class Text(str):
    """A default shown as written (not quoted as a string value)."""


#: The system description's parameters, declared by both nodes
#: (:data:`pwl_identifier.contract.DESCRIPTION_PARAMETERS`): ``(name, default, description)``.
DESCRIPTION_PARAMETERS = tuple((p.name, REQUIRED if p.default is None else p.default,
                                p.description) for p in _DESCRIPTION)


def settings_help(settings: Iterable) -> list:
    """``(name, default, description)`` of settings of a schema
    (:class:`pwl_identifier.contract.Setting`), read-only ones said so."""
    return [(s.name, s.default, s.description + (' Read-only.' if s.read_only else ''))
            for s in settings]


def wants_help(argv: Sequence[str]) -> bool:
    """Whether ``-h`` / ``--help`` is among the arguments before ``--ros-args``."""
    args = list(argv)
    if '--ros-args' in args:
        args = args[:args.index('--ros-args')]
    return '-h' in args or '--help' in args


def _fmt(value) -> str:
    if value is REQUIRED:
        return 'required'
    if isinstance(value, Text):
        return str(value)
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(_fmt(v) for v in value) + ']'
    return f'{value:g}' if isinstance(value, float) else str(value)


def parameters_help(prog: str, summary: str, parameters: Iterable[tuple], *,
                    epilog: str = '') -> str:
    """The help text: usage, ``summary``, then one entry per parameter.

    Parameters
    ----------
    parameters : iterable of (name, default, description)
        ``default`` :data:`REQUIRED` for one that must be given.
    """
    lines = [f'usage: {prog} [-h] [--ros-args [-p NAME:=VALUE ...] [--params-file FILE] '
             '[-r FROM:=TO ...]]', '', *textwrap.wrap(summary, 99, break_on_hyphens=False), '',
             'parameters (name  [default]  description):']
    for name, default, description in parameters:
        lines.append(f'  {name}  [{_fmt(default)}]')
        lines += textwrap.wrap(description, 99, break_on_hyphens=False, initial_indent=' ' * 6,
                               subsequent_indent=' ' * 6)
    for para in epilog.split('\n') if epilog else []:
        lines += textwrap.wrap(para, 99) or ['']
    return '\n'.join(lines) + '\n'
