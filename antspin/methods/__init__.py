"""Localization methods by name.

Like pyroomacoustics' ``doa.algorithms``: one module per method, one base class, and a
registry so the command line, viewers and benchmarks pick a method by its name.

Adding a method is one module and one registry entry: a `Method` subclass with its
``name``, ``summary``, ``Options`` and hooks (`antspin.methods.base`, shared steps in
`antspin.methods.steps`), added to ``_BUILT_IN`` below, or registered at run time with
`register` (`registered` for a test: it unregisters on leaving).

The built-in methods are imported when first looked up, not with this package: the
command line lists them (names and summaries) and parses its arguments without loading
numpy or scipy.
"""

from __future__ import annotations

from collections.abc import Iterator, MutableMapping
from contextlib import contextmanager
from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .base import Method

#: The built-in methods: registry name -> (module, class, its ``summary``: the class reads
#: it from here, `built_in_summary`, so that it is listed without importing the class).
_BUILT_IN = {
    "paper": (".paper", "PaperMethod",
              "Shen et al. 2019 (ANTspin): RSSI peak + reference path loss; 3-D by Eq. 16-18"),
    "paper-3d-aoa": (".paper", "PaperAoA3D",
                     "ANTspin with §5.6 idea 1: bearings cross in x-y, distance gives z"),
    "paper-3d-sphere": (".paper", "PaperSphere3D",
                        "ANTspin with §5.6 idea 2: two distance spheres meet in a loop, then 2-D"),
    "wang": (".wang", "WangMethod",
             "Wang et al.: interrogation-zone + max-RSS bearing, dual-frequency phase range"),
    "multichannel": (".multichannel", "MultichannelMethod",
                     "our first: ANTspin bearing (all references) + phase slope across the hopping channels"),
    "fused": (".fused", "FusedMethod",
              "ours: whole-lobe bearing, reference-calibrated timing, path loss and phase, one robust solve"),
}


def built_in_summary(name: str) -> str:
    """The one-line summary of the built-in method ``name`` (its class's ``summary``)."""
    return _BUILT_IN[name][2]


class MethodRegistry(MutableMapping):
    """Registry name -> `Method` subclass, in registration order. A built-in is a (module,
    class, summary) entry until it is first looked up; `summary` answers without importing."""

    def __init__(self) -> None:
        self._entries: dict[str, Any] = {}

    def __getitem__(self, name: str) -> type[Method[Any]]:
        entry = self._entries[name]
        if isinstance(entry, tuple):
            entry = getattr(import_module(entry[0], __name__), entry[1])
            self._entries[name] = entry
        return entry

    def __setitem__(self, name: str, cls: type[Method[Any]] | tuple[str, str, str]) -> None:
        self._entries[name] = cls

    def __delitem__(self, name: str) -> None:
        del self._entries[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:
        return f"MethodRegistry({list(self._entries)})"

    def summary(self, name: str) -> str:
        """What the method does, in one line."""
        entry = self._entries[name]
        return entry[2] if isinstance(entry, tuple) else entry.summary


#: Every method, by its registry name. Change it with `register` / `unregister`, which
#: check what they are given; the command line builds its choices from it when it parses.
METHODS = MethodRegistry()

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
    from .base import Method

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


for _name, _entry in _BUILT_IN.items():
    METHODS[_name] = _entry
del _name, _entry


def __getattr__(name: str) -> Any:
    if name == "Method":
        from .base import Method

        return Method
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = ["DEFAULT_METHOD", "METHODS", "Method", "built_in_summary", "get_method", "register", "registered",
           "unregister"]
