"""Package exports imported on first use (PEP 562), so that importing a light subpackage or
a command-line tool does not import every module (and numpy, scipy) first."""
from __future__ import annotations

import importlib

__all__ = ['lazy_exports']


def lazy_exports(namespace: dict, exports: dict):
    """``(__getattr__, __dir__)`` for a package whose ``namespace`` (its ``globals()``) exports
    ``exports`` (name -> submodule, relative to the package)."""
    package = namespace['__name__']

    def __getattr__(name):
        module = exports.get(name)
        if module is None:
            raise AttributeError(f'module {package!r} has no attribute {name!r}')
        value = getattr(importlib.import_module(f'.{module}', package), name)
        namespace[name] = value
        return value

    def __dir__():
        return sorted(set(namespace) | set(exports))

    return __getattr__, __dir__
