"""ANTspin studio: an interactive web app (Viser) to set up a spin, run it and see why a tag
landed where it did.

    antspin studio [--port 8080] [--host 127.0.0.1]

The 3-D scene is the one the Rerun viewer draws (shelves, antennas on turntables with
their beam, reference tags, ground truth, located tags coloured by quality, error lines,
bearing rays). The control panel opens a capture (``captures/`` or a path) or a scene
(``assets/scenes/*.json``), spins it (simulated, live: the antenna turns and tags appear as
the beam passes them), picks the method, toggles layers, and exports the estimates. Click
a tag for its RSSI trace with the §5.2 fit and its numbers; tick *Move antennas &
references* to drag them with gizmos, then *Re-run* (a scene is simulated again with the
same seed; a recorded capture is located again with the edited geometry).

`Studio` is also an API (tests drive it without a browser): `load_capture`, `load_scene`,
`spin`, `relocate`, `select`, `move_antenna`, `move_reference`, `export`, `stop`."""

from .core import Studio
from .serve import serve
from .texts import NONE, SIMULATED, TAG_HINT

__all__ = ["NONE", "SIMULATED", "TAG_HINT", "Studio", "serve"]
