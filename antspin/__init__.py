"""ANTspin: locate UHF RFID tags with one spinning reader antenna.

The public API, for a notebook or a script::

    import antspin
    capture = antspin.read_capture("captures/paper-2d-sample")
    est = antspin.locate(capture, method="multichannel")
    est.summary()                          # {'located': 40, 'failed': 0, ...}
    antspin.methods()                      # {'paper': 'Shen et al. 2019 ...', ...}
    sim = antspin.simulate("assets/scenes/paper-2d.json", seed=1, read_rate_scale=0.5)

``import antspin`` is light: it imports nothing but this module, and each name below
loads its part of the engine (numpy, scipy, pandas) the first time it is used.

- `read_capture`, `locate`, `simulate`, `load_scene` (functions, documented below);
- ``methods()``: the localization methods, name -> one line (``antspin.methods`` is also
  the registry's package, `antspin.methods.get_method`);
- `Capture`, `CaptureError`, `Estimates`, `Scene`: the types they take and return.

The engine never imports a viewer; ``app/`` holds the command line and viewers.
"""

from __future__ import annotations

import os
import sys
import types
from importlib import import_module

__version__ = "0.1.0"

TYPE_CHECKING = False  # (not typing's: importing typing would cost more than all the rest)
if TYPE_CHECKING:  # for type checkers and editors only: at run time this imports nothing
    from pathlib import Path
    from typing import Any

    from .capture import Capture
    from .estimate import Estimates
    from .scene import Scene
    from .sim import SimParams


def read_capture(path: str | Path) -> Capture:
    """Load and validate a capture folder (``capture.json`` + ``reads.csv``, optionally
    ``motion.csv``). Raises `CaptureError` naming the file, line and field of anything
    wrong; what it read past (unknown columns, rows sorted) is in ``capture.warnings``.
    Example::

        capture = antspin.read_capture("captures/paper-2d-sample")
        len(capture.reads), [s.id for s in capture.scene.spins]   # the reads, the spins
    """
    from .capture.reader import read_capture as read

    return read(path)


def locate(capture_or_path: Capture | str | Path, method: str = "fused", **options: Any) -> Estimates:
    """Locate every target tag of a capture (a `Capture`, or a capture folder's path).

    ``method`` defaults to `antspin.methods.DEFAULT_METHOD` (spelled out here, so that
    importing antspin stays light).

    ``method`` is a registry name (`methods`); ``options`` are that method's options, as
    the method's ``Options`` dataclass names them (e.g. ``paper``: ``branch``,
    ``references``, ``fallback``, ``peaks``...). An option the method does not take
    raises `TypeError` listing the ones it does; a bad value, or an unknown method,
    raises `ValueError`. Example::

        est = antspin.locate("captures/paper-2d-sample", method="paper", fallback=False)
        est.summary()                # located, failed, mean/p90 error where truth is known
        t = est.tags[0]              # one per target tag
        t.position_m, t.flags        # x, y, z in metres (None if not located), why not
        est.write_json("est.json")   # as `antspin locate --json`
    """
    import dataclasses

    from .methods import METHODS, get_method

    if method in METHODS:
        valid = [f.name for f in dataclasses.fields(METHODS[method].Options)]
        unknown = sorted(set(options) - set(valid))
        if unknown:
            raise TypeError(f"method {method!r} takes no option(s) {', '.join(map(repr, unknown))}; "
                            f"its options are: {', '.join(valid)}")
    instance = get_method(method, **options)  # (an unknown name: ValueError naming them all)
    capture = (read_capture(capture_or_path) if isinstance(capture_or_path, str | os.PathLike)
               else capture_or_path)
    return instance.locate(capture)


def simulate(scene_or_path: Scene | tuple[Scene, SimParams] | str | Path, seed: int | None = 0,
             **overrides: Any) -> Capture:
    """Simulate every spin of a scene into a `Capture` (in memory; `Capture.path` is None).

    ``scene_or_path`` is a scene file (or capture folder) path, a `Scene`, or what
    `load_scene` returns. The scene's own ``simulation`` parameters are used, with
    ``overrides`` (any field of `antspin.sim.SimParams`, checked as a scene file's are)
    on top. The same scene and seed give the same reads. An unknown parameter raises
    `TypeError`, a bad value `ValueError` naming it. Example::

        sim = antspin.simulate("assets/scenes/paper-2d.json", seed=1, rssi_step_db=1.0)
        antspin.locate(sim).summary()["mean_error_m"]
        from antspin.capture import write_capture
        write_capture("/tmp/c", sim)     # a capture folder, as `antspin simulate --out`
    """
    from .sim import SimParams, load_scene
    from .sim import simulate as run

    params: SimParams | None
    if isinstance(scene_or_path, str | os.PathLike):
        scene, params = load_scene(scene_or_path)
    elif isinstance(scene_or_path, tuple):
        scene, params = scene_or_path
    else:
        scene, params = scene_or_path, None  # None: the scene's own "simulation" object
    if overrides:
        fields = set(SimParams.__dataclass_fields__)
        unknown = sorted(set(overrides) - fields)
        if unknown:
            import difflib

            hints = [f"{u!r} (did you mean {', '.join(map(repr, close))}?)" if close else repr(u)
                     for u in unknown for close in [difflib.get_close_matches(u, fields, n=2)]]
            raise TypeError(f"simulate() got unknown simulation parameter(s) {', '.join(hints)}; "
                            "they are the fields of antspin.sim.SimParams (docs/simulator.md)")
        if params is None:
            sim = scene.extra.get("simulation")
            params = SimParams.from_dict(sim if isinstance(sim, dict) else {})
        params = SimParams.from_dict({**params.to_dict(), **overrides})
    return run(scene, params, seed=seed)


def load_scene(path: str | Path) -> tuple[Scene, SimParams]:
    """A scene file (``assets/scenes/*.json``, or a capture's ``capture.json``) and its
    simulation parameters, validated (`CaptureError` names the file, line and field).
    Example::

        scene, params = antspin.load_scene("assets/scenes/paper-3d.json")
        [a.id for a in scene.antennas], params.tx_power_dbm     # (['A', 'B'], 30.0)
        antspin.simulate((scene, params.replace(tx_power_dbm=27.0)), seed=2)
    """
    from .sim import load_scene as load

    return load(path)


class _MethodsPackage(types.ModuleType):
    """``antspin.methods``: the registry's package, which can also be called (`methods`)."""

    def __call__(self) -> dict[str, str]:
        """The localization methods: registry name -> what it does, in one line. Example::

            for name, what in antspin.methods().items():
                print(f"{name:16s} {what}")        # paper  Shen et al. 2019 (ANTspin): ...
        """
        return {name: self.METHODS.summary(name) for name in self.METHODS}


class _Package(types.ModuleType):
    """This package's module type: when the import system binds the ``methods`` subpackage
    here (``import antspin.methods``, which replaces whatever the name held), the package
    is made callable, so ``antspin.methods()`` keeps working whoever imported it first."""

    def __setattr__(self, name: str, value: Any) -> None:
        if (name == "methods" and isinstance(value, types.ModuleType)
                and value.__name__ == f"{__name__}.methods"
                and type(value) is types.ModuleType):
            value.__class__ = _MethodsPackage
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package

#: The lazily imported names -> where they are defined.
_LAZY = {"Capture": ".capture.types", "CaptureError": ".capture.types",
         "Estimates": ".estimate", "Scene": ".scene"}


def __getattr__(name: str) -> Any:
    if name == "methods":  # (the subpackage, bound here, made callable, by the import)
        return import_module(".methods", __name__)
    home = _LAZY.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(import_module(home, __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY, "methods"})


__all__ = ["Capture", "CaptureError", "Estimates", "Scene", "load_scene", "locate", "methods",
           "read_capture", "simulate", "__version__"]
