"""ROS 2 parameters from the contract (:mod:`pwl_identifier.contract`), for both nodes.

- :func:`descriptor`: the ``ParameterDescriptor`` of a setting of the schema (type, range,
  choices, read-only);
- :func:`declare_description`: declare the system description's parameters
  (:data:`~pwl_identifier.contract.DESCRIPTION_PARAMETERS`) through a node's own ``declare``
  and return them flat, for
  :meth:`~pwl_identifier.method.system.SystemDescription.from_parameters`;
- :func:`declare`: declare one parameter on a node, rclpy's refusals turned into one error
  that names the parameter and says what it must be;
- :func:`range_reason`: why a value is outside a descriptor's range, in words.
"""
from __future__ import annotations

from typing import Callable

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType)
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterException)
from rclpy.parameter import Parameter

from pwl_identifier.contract import DescriptionParameter, Setting, description_parameters

__all__ = ['descriptor', 'declare', 'declare_description', 'range_reason']

_TYPES = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
          float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING,
          list: ParameterType.PARAMETER_STRING_ARRAY}


def descriptor(s: Setting | DescriptionParameter, read_only: bool | None = None
               ) -> ParameterDescriptor:
    """The descriptor of a setting (or of a description parameter: read-only)."""
    ro = getattr(s, 'read_only', True) if read_only is None else read_only
    d = ParameterDescriptor(name=s.name, type=_TYPES[s.type], description=s.description,
                            read_only=ro)
    low, high = getattr(s, 'low', None), getattr(s, 'high', None)
    if s.type is int and low is not None:
        d.integer_range = [IntegerRange(from_value=int(low), to_value=int(high),
                                        step=int(s.step or 1))]
    elif s.type is float and low is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(low),
                                                     to_value=float(high))]
    if getattr(s, 'choices', None):
        d.additional_constraints = 'one of: ' + ', '.join(s.choices)
    return d


def range_reason(d: ParameterDescriptor, got) -> str | None:
    """``'must be in ..., got ...'`` for a value outside ``d``'s range (None: no range)."""
    if d.integer_range:
        r = d.integer_range[0]
        return (f'must be in {r.from_value}..{r.to_value}'
                + (f' in steps of {r.step}' if r.step > 1 else '') + f', got {got!r}')
    if d.floating_point_range:
        r = d.floating_point_range[0]
        return f'must be in [{r.from_value:g}, {r.to_value:g}], got {got!r}'
    return None


_WANT = {Parameter.Type.DOUBLE: 'a double (write 4.0, not 4)',
         Parameter.Type.INTEGER: 'an integer', Parameter.Type.BOOL: 'true or false',
         Parameter.Type.STRING: 'a string', Parameter.Type.STRING_ARRAY: 'a list of names',
         Parameter.Type.DOUBLE_ARRAY: 'a list of doubles'}


def declare(node, name: str, default, d: ParameterDescriptor, error: type = ValueError):
    """``node.declare_parameter(name, default, d)``'s value (None: not given and no default);
    a wrong type or a value outside the range raises ``error`` naming the parameter."""
    try:
        return node.declare_parameter(name, default, d).value
    except InvalidParameterTypeException as exc:
        kind = default if isinstance(default, Parameter.Type) \
            else Parameter.Type.from_parameter_value(default)
        raise error(f"invalid parameter '{name}': must be {_WANT.get(kind, kind.name)} "
                    f'({exc})') from None
    except InvalidParameterValueException as exc:
        given = getattr(node, '_parameter_overrides', {}).get(name)
        got = given.value if given is not None else default
        raise error(f"invalid parameter '{name}': {range_reason(d, got) or exc}") from None
    except (ParameterException, TypeError, ValueError) as exc:
        raise error(f"invalid parameter '{name}': {exc}") from None


def declare_description(declare: Callable, error: type = ValueError) -> dict:
    """Declare the system description's parameters and return them flat.

    ``declare(name, default, descriptor)`` is the node's (it turns rclpy's exceptions into its
    own startup error) and returns the value, None when a parameter without a default was not
    given; ``error`` is raised for a missing or malformed one, naming it.
    """
    flat: dict = {}

    def take(p: DescriptionParameter):
        default = Parameter.Type.STRING_ARRAY if p.type is list else p.default
        v = declare(p.name, default, descriptor(p))
        if v is None:
            if p.default is None:
                raise error(f"missing parameter '{p.name}' (the system description: pass it "
                            f'with --params-file)')
            v = p.default
        flat[p.name] = list(v) if p.type is list else v

    for p in description_parameters():
        take(p)
    for link in flat['links']:
        if not isinstance(link, str) or not link or '.' in link:
            raise error(f"invalid parameter 'links': bad link name {link!r}")
        for p in description_parameters([link]):
            take(p)
    return flat
