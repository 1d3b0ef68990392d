"""Localization methods by name.

Like pyroomacoustics' ``doa.algorithms``: one module per method, one base class, and a
registry so the command line, viewers and benchmarks pick a method by its name.

Adding a method is one module and one registry entry: a `Method` subclass with its
``name``, ``summary``, ``Options`` and hooks (`antspin.methods.base`, shared steps in
`antspin.methods.steps`), added to ``_BUILT_IN`` below, or registered at run time with
`register` (`registered` for a test: it unregisters on leaving).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from .base import Method
from .fused import FusedMethod
from .multichannel import MultichannelMethod
from .paper import PaperAoA3D, PaperMethod, PaperSphere3D
from .wang import WangMethod

#: Every method, by its registry name. Change it with `register` / `unregister`, which
#: check what they are given; the command line builds its choices from it when it parses.
METHODS: dict[str, type[Method[Any]]] = {}

#: The method `locate`, the viewers, the studio and `make demo` use unless told otherwise:
#: ours, since it beats the papers' on the nominal and the randomised benches
#: (reports/accuracy.md, reports/stress.md).
DEFAULT_METHOD = "fused"

#: The loop every method runs, which no method may replace (`Method`'s docstring).
_TEMPLATE = ("locate", "estimate", "place")


def register(cls: type[Method[Any]]) -> type[Method[Any]]:
    """Add ``cls`` to `METHODS` under ``cls.name``; returns it, so it works as a class
    decorator. Refuses a name already taken and a class that replaces the loop
    (``locate``, ``estimate``, ``place``), so that every method ends in the plausibility
    check."""
    if not (isinstance(cls, type) and issubclass(cls, Method)):
        raise TypeError(f"{cls!r} is not a Method subclass")
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not name:
        raise TypeError(f"{cls.__name__} has no registry name (class attribute 'name')")
    if name in METHODS:
        raise ValueError(f"a method is already registered as {name!r} ({METHODS[name].__name__})")
    replaced = [h for h in _TEMPLATE if getattr(cls, h) is not getattr(Method, h)]
    if replaced:
        raise TypeError(f"{cls.__name__} overrides {', '.join(replaced)}: a method implements the "
                        "hooks (prepare, observe, locate_2d, locate_3d), not the loop")
    METHODS[name] = cls
    return cls


def unregister(name: str) -> type[Method[Any]]:
    """Remove the method registered as ``name``; returns its class."""
    try:
        return METHODS.pop(name)
    except KeyError:
        raise ValueError(f"no method is registered as {name!r}") from None


@contextmanager
def registered(cls: type[Method[Any]]) -> Iterator[type[Method[Any]]]:
    """``with registered(MyMethod): ...``: registered inside the block, unregistered after
    it, however it is left."""
    register(cls)
    try:
        yield cls
    finally:
        unregister(cls.name)


def get_method(name: str, **options: Any) -> Method[Any]:
    """An instance of the method registered as ``name``, with ``options``."""
    try:
        cls = METHODS[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; available: {', '.join(METHODS)}") from None
    return cls(**options)


_BUILT_IN = (PaperMethod, PaperAoA3D, PaperSphere3D, WangMethod, MultichannelMethod, FusedMethod)
for _cls in _BUILT_IN:
    register(_cls)
del _cls

__all__ = ["DEFAULT_METHOD", "METHODS", "Method", "get_method", "register", "registered", "unregister"]
