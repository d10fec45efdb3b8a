"""On-disk cache of renders, keyed by a hash of scene, setup and tracer version.

Design choice: one ``.npz`` per render (numpy only, no pickles), written to a
temporary file in the cache folder and moved into place with
:func:`os.replace`, so concurrent renders of the same key never leave a torn
file: the last complete write wins and every reader sees a whole file.
``LFINSPECT_CACHE_DIR`` selects the folder (default ``<repo>/.cache/renders``).

Shared by workers: ``LFINSPECT_CACHE_URL`` names the cache as an fsspec URL instead
(``file:///mnt/shared/renders``, ``memory://renders``, an object store …), so the Dask
workers of a bench or replay run on several machines render each part once. The keys
are content addresses, so sharing needs no coordination: a file:// URL keeps the
temporary-file-and-rename write; other file systems write the object under a temporary
name and move it into place (an object store's put is atomic by itself).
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

__all__ = ["cache_dir", "cache_key", "cache_path", "cache_url", "load", "save"]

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


def cache_url() -> str | None:
    """The shared cache's fsspec URL (``LFINSPECT_CACHE_URL``), or None for the folder."""
    url = os.environ.get("LFINSPECT_CACHE_URL", "").strip()
    return url.rstrip("/") or None


def cache_path(kind: str, name: str, key: str) -> Path | str:
    """Where the render lives: a path in :func:`cache_dir`, or a URL under :func:`cache_url`."""
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in name)[:60]
    fname = f"{kind}-{safe}-{key}.npz"
    url = cache_url()
    if url is None:
        return cache_dir() / fname
    if url.startswith("file://"):
        return Path(url[len("file://"):]) / fname
    return f"{url}/{fname}"


def load(path: Path | str) -> dict[str, np.ndarray] | None:
    """The arrays stored at ``path``, or ``None`` when absent or unreadable (then re-render)."""
    if isinstance(path, str):
        import fsspec

        try:
            with fsspec.open(path, "rb") as fh, np.load(fh, allow_pickle=False) as f:
                return {k: f[k] for k in f.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError):
            return None
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as f:
            return {k: f[k] for k in f.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError):
        return None


def save(path: Path | str, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` to ``path`` atomically (temporary file + rename)."""
    if isinstance(path, str):
        import io
        import uuid

        import fsspec

        fs, where = fsspec.core.url_to_fs(path)
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        tmp = f"{where}.{uuid.uuid4().hex}.tmp"
        fs.makedirs(where.rsplit("/", 1)[0], exist_ok=True)
        fs.pipe_file(tmp, buf.getvalue())
        fs.mv(tmp, where)
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.stem + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
