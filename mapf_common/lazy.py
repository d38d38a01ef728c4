"""The lazy public face of a package (PEP 562): names imported from their modules on first use.

A package's ``__init__`` lists where each public name lives and hands the list to
`lazy_attributes`; ``from package import name`` then imports the name's module only when the
name is asked for, so that importing the package stays light (no torch, no SB3). This is
the one implementation of that face for every package of the project.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Iterable, Mapping
from typing import Any


def lazy_attributes(package: str, homes: Mapping[str, str] | None = None,
                    submodules: Iterable[str] = ()
                    ) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """The module ``__getattr__`` and ``__dir__`` of `package`'s lazy face.

    Args:
        package: the package's ``__name__``.
        homes: public name → the module that defines it; the name is imported from there on
            first access and then kept in the package's namespace.
        submodules: submodules that are attributes of the package, imported on first access.

    An unknown name raises AttributeError as a module does.
    """
    homes = dict(homes or {})
    submodules = tuple(submodules)
    namespace = sys.modules[package].__dict__

    def __getattr__(name: str) -> Any:  # noqa: N807 (PEP 562's name)
        if name in homes:
            value = getattr(importlib.import_module(homes[name]), name)
            namespace[name] = value
            return value
        if name in submodules:
            return importlib.import_module(f"{package}.{name}")
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__() -> list[str]:  # noqa: N807
        return sorted({*namespace, *homes, *submodules})

    return __getattr__, __dir__
