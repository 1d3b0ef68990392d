"""Localization methods by name.

Like pyroomacoustics' ``doa.algorithms``: one module per method, one base class, and a
registry so the command line, viewers and benchmarks pick a method by its name.
"""

from __future__ import annotations

from .base import Method
from .multichannel import MultichannelMethod
from .paper import PaperAoA3D, PaperMethod, PaperSphere3D
from .wang import WangMethod

#: Every method, by its registry name.
METHODS: dict[str, type[Method]] = {
    cls.name: cls for cls in (PaperMethod, PaperAoA3D, PaperSphere3D, WangMethod, MultichannelMethod)
}


def get_method(name: str, **options) -> Method:
    """An instance of the method registered as ``name``, with ``options``."""
    try:
        cls = METHODS[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; available: {', '.join(METHODS)}") from None
    return cls(**options)


__all__ = ["METHODS", "Method", "get_method"]
