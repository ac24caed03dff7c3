"""Public names of a package loaded on first use (PEP 562: a module's ``__getattr__``), so that importing the package,
or a light module in it, does not import what its names need (numba, Panel, VTK: seconds).

    __getattr__, __dir__ = lazy_names(__name__, {"load_scene": ".scenes", ...})

A name, once loaded, is kept in the package's namespace, so it is looked up only once.
"""

import importlib
import sys


def lazy_names(package: str, homes: dict):
    """The ``__getattr__`` and ``__dir__`` of ``package`` whose names ``homes`` maps to the (relative) modules that
    define them."""
    def __getattr__(name):
        home = homes.get(name)
        if home is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(home, package), name)
        setattr(sys.modules[package], name, value)
        return value

    def __dir__():
        return sorted(set(vars(sys.modules[package])) | set(homes))

    return __getattr__, __dir__
