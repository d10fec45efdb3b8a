"""Hardware simulator: scenes, a purpose-built ray tracer, cached renders, and
device simulators that speak the drivers' wire protocols on 127.0.0.1.

The public names are imported lazily so that ``import sim`` stays cheap.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "load_scene": "sim.scene",
    "Scene": "sim.scene",
    "SceneError": "sim.scene",
    "render_scanner": "sim.render",
    "render_camera": "sim.render",
    "DefectTruth": "sim.render",
    "ScannerRender": "sim.render",
    "CameraRender": "sim.render",
    "EMITTERS": "sim.render",
    "SETUPS": "sim.render",
    "render_setup": "sim.render",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'sim' has no attribute {name!r}")
