"""A package's public names loaded on first use (PEP 562 module `__getattr__`), so that importing
the package imports none of its modules."""

import importlib
import sys


def exports(package: str, names: dict):
    """(`__getattr__`, `__dir__`, `__all__`) for package `package`, whose names maps each of its
    modules to the public names it holds: `__getattr__, __dir__, __all__ = exports(__name__, {...})`."""
    where = {name: module for module, module_names in names.items() for name in module_names}

    def __getattr__(name):
        if name in where:
            return getattr(importlib.import_module(f"{package}.{where[name]}"), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__():
        return sorted(set(vars(sys.modules[package])) | set(where))

    return __getattr__, __dir__, sorted(where)
