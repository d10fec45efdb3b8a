"""Raw acquisitions archived in zarr: one group per result, under the artifact store.

Per job, ``<artifacts>/<job_id>/raw.zarr`` is a zarr (v3) group holding every array of
the acquisition (``deflection_map`` uint16 (M, N, J, K), ``psd`` float32 (M, N, 2),
``image`` …), and as attributes their names (``arrays``), the grid ``x_mm`` (N,) and
``y_mm`` (M,), the acquisition metadata (``meta``, ``timings_s``) and the result it
belongs to (``job_id``, ``part_id``, ``recipe`` {id, version, method}, ``created_at``).
It lives in the job's artifact folder, so ``store.keep_artifacts_days`` retires it with
the other artifacts.

Readers open it by path or by any fsspec URL (``file://``, ``memory://``, a shared
file system, an object store), so Dask workers on other machines read the archive
where it lives (``store.archive_url`` names the artifact root as the workers see it).

Design choice: chunks are whole scan lines, ~1 MiB uncompressed each, compressed with
Blosc zstd level 5 and bit-shuffle — counts of a 12-bit ADC in 16-bit words leave the top
bits constant, which bit-shuffle turns into long runs. A reader of one line band reads
only its chunks. The group is written to ``raw.zarr.tmp`` and renamed, so a crash never
leaves a half-written archive behind a result.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from station.inspection.methods.base import Acquisition

__all__ = ["FORMAT", "RAW_GROUP", "job_attrs", "open_raw", "raw_url", "write_raw"]

RAW_GROUP = "raw.zarr"
FORMAT = "station-raw/1"
_CHUNK_BYTES = 1 << 20
#: Bounds of what is archived (a malformed acquisition is refused, not half-written).
MAX_ARRAYS = 16
MAX_ATTR_BYTES = 256 * 1024


def _compressor() -> Any:
    from zarr.codecs import BloscCodec

    return BloscCodec(cname="zstd", clevel=5, shuffle="bitshuffle")


def _json_safe(x: Any) -> Any:
    return json.loads(json.dumps(x, default=_default))


def _default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, (set, frozenset, tuple)):
        return list(o)
    return str(o)


def _line_chunks(shape: tuple[int, ...], itemsize: int) -> tuple[int, ...]:
    if not shape:
        return ()
    per_line = max(1, int(np.prod(shape[1:], dtype=np.int64)) * itemsize)
    lines = max(1, min(shape[0], _CHUNK_BYTES // per_line))
    return (lines, *shape[1:])


def write_raw(folder: Path, acq: Acquisition, attrs: dict[str, Any] | None = None) -> int:
    """Archive ``acq`` as ``folder/raw.zarr``; returns its size on disk in bytes.

    Raises
    ------
    ValueError
        No arrays, too many, a name that is not a plain identifier, or metadata too
        large (nothing is written then).
    """
    import zarr

    if not acq.data or len(acq.data) > MAX_ARRAYS:
        raise ValueError(f"raw archive: an acquisition has 1..{MAX_ARRAYS} arrays, got "
                         f"{len(acq.data)}")
    for name in acq.data:
        if not name.isidentifier():
            raise ValueError(f"raw archive: array name {name!r} is not a plain identifier")
    # The grid's coordinates are attributes (JSON floats round-trip float64 exactly), so a
    # reader opens the group and the arrays it names, nothing else.
    meta = {"format": FORMAT, "arrays": sorted(acq.data),
            "x_mm": np.asarray(acq.x_mm, np.float64).tolist(),
            "y_mm": np.asarray(acq.y_mm, np.float64).tolist(),
            "meta": _json_safe(acq.meta), "timings_s": _json_safe(acq.timings_s),
            **_json_safe(attrs or {})}
    if len(json.dumps(meta)) > MAX_ATTR_BYTES:
        raise ValueError(f"raw archive: metadata over {MAX_ATTR_BYTES} bytes")
    folder.mkdir(parents=True, exist_ok=True)
    final = folder / RAW_GROUP
    tmp = folder / (RAW_GROUP + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        group = zarr.open_group(str(tmp), mode="w")
        for name, arr in acq.data.items():
            arr = np.ascontiguousarray(arr)
            group.create_array(name, shape=arr.shape, dtype=arr.dtype,
                               chunks=_line_chunks(arr.shape, arr.dtype.itemsize),
                               compressors=_compressor())[...] = arr
        group.attrs.update(meta)
        shutil.rmtree(final, ignore_errors=True)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return sum(f.stat().st_size for f in final.rglob("*") if f.is_file())


def raw_url(root: str | Path, job_id: str) -> str:
    """The URL (or path) of ``job_id``'s archive under the artifact root ``root``."""
    return f"{str(root).rstrip('/')}/{job_id}/{RAW_GROUP}"


def open_raw(url: str | Path, storage_options: dict[str, Any] | None = None,
             ) -> tuple[Acquisition, dict[str, Any]]:
    """The archived acquisition at ``url`` (a path or fsspec URL) and its attributes.

    Raises
    ------
    FileNotFoundError
        Nothing archived there (retired by retention, or never saved).
    ValueError
        Not a raw archive of this format, or arrays missing.
    """
    import zarr

    where = str(url)
    if where.startswith("file://") and not storage_options:
        where = where[len("file://"):]  # a local or mounted path: zarr's LocalStore, no fsspec
    try:
        group = zarr.open_group(where, mode="r", storage_options=storage_options)
    except (FileNotFoundError, zarr.errors.GroupNotFoundError) as exc:
        raise FileNotFoundError(f"no raw archive at {url} (retired by "
                                "store.keep_artifacts_days, or store.save_raw was off)") from exc
    attrs: dict[str, Any] = dict(group.attrs)
    if attrs.get("format") != FORMAT:
        raise ValueError(f"{url}: not a raw archive of format {FORMAT!r} "
                         f"(format {attrs.get('format')!r})")
    names = attrs.get("arrays")
    if not isinstance(names, list) or not names or "x_mm" not in attrs or "y_mm" not in attrs:
        raise ValueError(f"{url}: raw archive without its array list or grid")
    data: dict[str, np.ndarray] = {}
    for n in names:
        try:
            node = group[str(n)]
        except KeyError:
            raise ValueError(f"{url}: raw archive lacks array {n!r}") from None
        if not isinstance(node, zarr.Array):
            raise ValueError(f"{url}: {n!r} in the raw archive is not an array")
        data[str(n)] = np.asarray(node[...])
    acq = Acquisition(data=data, x_mm=np.asarray(attrs["x_mm"], np.float64),
                      y_mm=np.asarray(attrs["y_mm"], np.float64),
                      meta=dict(attrs.get("meta") or {}),
                      timings_s=dict(attrs.get("timings_s") or {}))
    return acq, attrs


def job_attrs(job: Any) -> dict[str, Any]:
    """The result a station job's archive belongs to (attributes of its group)."""
    r = job.recipe
    return {"job_id": job.job_id, "part_id": job.part_id, "created_at": job.created_at,
            "recipe": {"id": r.id, "version": r.version, "method": r.method}}
