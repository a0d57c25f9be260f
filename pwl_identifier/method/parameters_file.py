"""The ROS 2 parameters file: read as the nodes read it (rcl's ``--params-file`` parser).

A system description (:mod:`pwl_identifier.method.system`) and the nodes' settings are kept in
one ROS 2 parameters YAML file (``/**: ros__parameters: ...``), so that every tool reads the
very file the nodes read, and reads it the same way: the values are typed as rcl types them
(unquoted ``y``, ``n``, ``yes``, ``no``, ``on``, ``off`` are booleans; ``1e3`` is a float;
integers as ``strtol`` reads them), YAML aliases are refused, a list holds one type, and the
sections apply in the order ROS 2 applies them (the wildcard ``/**`` first, then the node's).
"""
from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any, Mapping

from pwl_identifier.method.system import DescriptionError, SystemDescription, flatten_parameters

__all__ = ['load_parameters_file', 'load_description']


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


class _Document:
    """The nested values of a parameters file, built from its YAML events as rcl's parser
    takes them (:func:`_parse_parameters_yaml`); ``root`` holds the document once closed."""

    def __init__(self, where: str):
        self.where = where
        self.stack: list[_Frame] = []
        self.root: list = []

    def fail(self, event, message):
        raise DescriptionError(f'{self.where}: line {event.start_mark.line + 1}: {message}')

    def scalar(self, event):
        """A scalar event: a mapping's key, or a value typed as rcl types it."""
        top = self.stack[-1] if self.stack else None
        if top is not None and isinstance(top.value, dict) and top.key is _NO_KEY:
            self.add(event, event.value, event.value)
            return
        quoted = event.style in ("'", '"')
        if not quoted and event.value == '':
            self.fail(event, 'no value (an empty value is not a ROS 2 parameter)')
        self.add(event, _rcl_scalar(event.value, quoted), event.value)

    def open(self, event, value):
        """The start of a list or mapping ``value`` (empty), which the events that follow fill."""
        frame = _Frame(value)
        self.add(event, frame.value)
        self.stack.append(frame)

    def close(self):
        self.stack.pop()

    def add(self, event, value, text=None):
        """``value`` (``text``: as written) into the open list or mapping, or as the document."""
        if not self.stack:
            if self.root:
                self.fail(event, 'more than one YAML document (a parameters file has one)')
            self.root.append(value)
            return
        top = self.stack[-1]
        if isinstance(top.value, list):
            self._append(top, event, value, text)
        elif top.key is _NO_KEY:
            if isinstance(value, (dict, list)):
                self.fail(event, 'a mapping key must be a name, not a list or mapping')
            top.key = text
        else:
            top.value[top.key] = value
            top.key = _NO_KEY

    def _append(self, top, event, value, text):
        """An item of the list ``top``: a scalar of the type of the list's first item."""
        if isinstance(value, (dict, list)):
            self.fail(event, 'a list of lists or mappings is not a ROS 2 parameter value')
        if top.first is None:
            top.first = (type(value), text)
        elif top.first[0] is not type(value):
            t0, text0 = top.first
            self.fail(event, f'a list mixes {t0.__name__} and {type(value).__name__} items, '
                      'which ROS 2 refuses ("Sequence should be of same type")'
                      + _bool_hint(text if isinstance(value, bool) else text0))
        top.value.append(value)


def _parse_parameters_yaml(text: str, where: str):
    """Parse a ROS 2 parameters file the way rcl's parser (the nodes' ``--params-file``) does.

    The document becomes nested dicts, lists and typed scalars (see :func:`_rcl_scalar`).
    As rcl, it refuses aliases (``*name``: no recursive alias or alias bomb is ever expanded),
    lists of mixed types (``[x, y]``: unquoted ``y`` is a boolean), lists of lists or
    mappings, and empty unquoted values.
    """
    import yaml

    doc = _Document(where)
    try:
        for event in yaml.parse(text, Loader=getattr(yaml, 'CSafeLoader', yaml.SafeLoader)):
            if isinstance(event, yaml.AliasEvent):
                doc.fail(event, f'alias *{event.anchor} refused: ROS 2 parameter files do not '
                         'support YAML aliases (write the value out)')
            if isinstance(event, yaml.ScalarEvent):
                doc.scalar(event)
            elif isinstance(event, (yaml.SequenceStartEvent, yaml.MappingStartEvent)):
                doc.open(event, [] if isinstance(event, yaml.SequenceStartEvent) else {})
            elif isinstance(event, (yaml.SequenceEndEvent, yaml.MappingEndEvent)):
                doc.close()
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        at = f' at line {mark.line + 1}' if mark is not None else ''
        raise DescriptionError(f'{where}: not valid YAML{at} ({exc.__class__.__name__}: '
                               f'{getattr(exc, "problem", None) or exc})') from None
    return doc.root[0] if doc.root else None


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
    doc = _parse_parameters_yaml(_read_text(path), str(path))
    if not isinstance(doc, Mapping):
        raise DescriptionError(f'{path}: expected a mapping of node names to ros__parameters')
    flat: dict[str, Any] = {}
    for section in _applied_sections(_sections(doc, path), node):
        if not isinstance(section, Mapping):
            raise DescriptionError(f'{path}: ros__parameters must be a mapping')
        flat.update(flatten_parameters(section))
    return flat


def _read_text(path: Path) -> str:
    """The text of the file at ``path``; :class:`DescriptionError` if it cannot be read."""
    try:
        if path.exists() and not path.is_file():
            raise DescriptionError(f'parameters file {str(path)!r} is not a regular file')
        return path.read_text()
    except OSError as exc:
        raise DescriptionError(f'cannot read parameters file {str(path)!r}: {exc.strerror}') \
            from None
    except UnicodeDecodeError:
        raise DescriptionError(f'{path}: not a text (UTF-8) file') from None


def _sections(doc: Mapping, path: Path) -> list:
    """``[(node key, ros__parameters), ...]`` of every section, in file order."""
    sections = []
    for key, section in doc.items():
        if not isinstance(section, Mapping) or 'ros__parameters' not in section:
            raise DescriptionError(f"{path}: section {key!r} has no 'ros__parameters'")
        sections.append((str(key), section['ros__parameters'] or {}))
    return sections


def _applied_sections(sections: list, node: str | None) -> list:
    """The parameters of the sections that apply to ``node`` (all without one), in the order
    ROS 2 applies them: the wildcard first, then the node's own."""
    if node is None:
        return [s for _, s in sections]
    bare = node.rsplit('/', 1)[-1]
    chosen = [s for k, s in sections if k in ('/**', '**')]
    chosen += [s for k, s in sections if k.lstrip('/') in (node.lstrip('/'), bare)
               or k.endswith('/' + bare)]
    return chosen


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
