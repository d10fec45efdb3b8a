"""On-disk cache of renders, keyed by a hash of scene, setup and tracer version.

Design choice: one ``.npz`` per render (numpy only, no pickles), written to a
temporary file in the cache folder and moved into place with
:func:`os.replace`, so concurrent renders of the same key never leave a torn
file: the last complete write wins and every reader sees a whole file.
``LFINSPECT_CACHE_DIR`` selects the folder (default ``<repo>/.cache/renders``).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["cache_dir", "cache_key", "cache_path", "load", "save"]

_REPO = Path(__file__).resolve().parent.parent


def cache_dir() -> Path:
    """The render cache folder (``LFINSPECT_CACHE_DIR`` or ``<repo>/.cache/renders``)."""
    env = os.environ.get("LFINSPECT_CACHE_DIR")
    return Path(env) if env else _REPO / ".cache" / "renders"


def cache_key(kind: str, scene_json: dict[str, Any], setup: dict[str, Any], version: str) -> str:
    """Hex digest of everything a render depends on."""
    text = json.dumps({"kind": kind, "scene": scene_json, "setup": setup, "tracer": version},
                      sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def cache_path(kind: str, name: str, key: str) -> Path:
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in name)[:60]
    return cache_dir() / f"{kind}-{safe}-{key}.npz"


def load(path: Path) -> dict[str, np.ndarray] | None:
    """The arrays stored at ``path``, or ``None`` when absent or unreadable (then re-render)."""
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as f:
            return {k: f[k] for k in f.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError):
        return None


def save(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` to ``path`` atomically (temporary file + rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.stem + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
