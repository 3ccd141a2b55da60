"""The first module the generation helpers' forkserver imports (``generate._helper_context``).

Open3D's package ``__init__`` imports its plotly viewer, and with it the dash web
framework: half a second of every helper start, for a viewer that helpers never
use.  This module puts a stand-in for ``open3d.visualization.draw_plotly`` in
``sys.modules`` before Open3D is imported, so that import finds it instead.  Only
helper processes import this module; everything else gets Open3D as it is.
"""

from __future__ import annotations

import sys
import types

STUB = "open3d.visualization.draw_plotly"


def _absent(*_args, **_kwargs):
    raise RuntimeError("Open3D's plotly viewer is not loaded in orbitsight's render helpers")


def install() -> None:
    """Put the stand-in in place unless Open3D (or the real viewer) is already loaded."""
    if "open3d" in sys.modules or STUB in sys.modules:
        return
    mod = types.ModuleType(STUB, "stand-in for Open3D's plotly viewer in render helpers")
    mod.get_plotly_fig = mod.draw_plotly = mod.draw_plotly_server = _absent
    sys.modules[STUB] = mod


install()
