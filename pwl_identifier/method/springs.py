"""The registry of spring types, with every built-in type registered: what the other modules ask.

A link's spring (``<link>.spring`` in the system description) names a registered
:class:`~pwl_identifier.method.spring_types.SpringType`. The base class and the symmetric
types (``pwl``, Eq. 1; ``linear``) are in :mod:`pwl_identifier.method.spring_types`, the
asymmetric ones (``bilinear``, ``asymmetric``) in
:mod:`pwl_identifier.method.asymmetric_springs`; this module registers them all, so that
importing it is enough to know every kind. A new kind is one subclass registered with
:func:`register` (``test/test_spring_registry.py`` defines one in a test).
"""
from __future__ import annotations

from pwl_identifier.method.asymmetric_springs import AsymmetricSpring, BilinearSpring
from pwl_identifier.method.spring_types import (DEFAULT_KIND, LinearSpring, PwlSpring,
                                                SpringType, piecewise_affine_energy, register,
                                                resolve, spring_kinds, spring_type,
                                                unregister)

__all__ = ['SpringType', 'PwlSpring', 'LinearSpring', 'BilinearSpring', 'AsymmetricSpring',
           'register', 'unregister', 'resolve', 'spring_type', 'spring_kinds', 'DEFAULT_KIND',
           'piecewise_affine_energy']

for _type in (PwlSpring, LinearSpring, BilinearSpring, AsymmetricSpring):
    register(_type)
