"""The viewers: Rerun for recordings and live spins (`rerun_view`, `live`), Viser for the
interactive studio (`studio`); `cli.register` adds ``antspin view`` and ``antspin studio``.

Rerun and Viser are imported inside the functions that need them, so ``import app.viewer``
(and the engine's command line) works without either installed. See docs/viewer.md.
"""
