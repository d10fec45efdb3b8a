"""Replay: what would another recipe (version) have said about the parts already inspected?

``station replay --recipe ID[@VERSION] --since DATE [--part-id GLOB]`` and
``POST /api/v1/replays`` re-run processing + decide of ``ID@VERSION`` (default: the
newest version) on the archived raw acquisitions (``raw.zarr``, :mod:`station.store.archive`)
of every completed result of recipe ``ID`` since ``DATE`` (and whose part id matches
the glob), one Dask work unit per (stored part, recipe), and report:

- a confusion table of old against new verdicts (``confusion[old][new]``, with a
  ``failed`` column for parts that could not be replayed, e.g. archive retired);
- the parts whose verdict changed, each with a link to the stored result and to the
  replayed one.

Nothing in the results store is written: the results database is opened read-only, and
the replay keeps its report (with every replayed result) in ``var/replays/<id>.json``.

Design choice: a work unit reads its archive by URL through fsspec
(``store.archive_url`` or the local artifact folder), so the workers of a remote cluster
read the archive on shared storage; the taught data of the recipe version is shipped
once to every worker (scattered) rather than read per unit.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import re
import sqlite3
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from station.store import archive

__all__ = ["MAX_REPLAY_PARTS", "ReplayStore", "confusion", "parse_recipe_ref", "parse_since",
           "prepare_replay", "replay_unit", "run_replay", "select_parts"]

#: At most this many parts per replay (a bound on one request's work).
MAX_REPLAY_PARTS = 100_000
VERDICTS = ("OK", "NOK")
_REF = re.compile(r"^(?P<id>[A-Za-z0-9][A-Za-z0-9_.-]{0,63})(@(?P<v>[0-9]{1,9}))?$")


def parse_recipe_ref(ref: str) -> tuple[str, int | None]:
    """``"lens-cmd@3"`` → ``("lens-cmd", 3)``; ``"lens-cmd"`` → ``("lens-cmd", None)``."""
    m = _REF.match(ref.strip()) if isinstance(ref, str) else None
    if m is None:
        raise ValueError(f"recipe {ref!r}: expected ID or ID@VERSION (e.g. lens-cmd@3)")
    v = m.group("v")
    if v is not None and int(v) < 1:
        raise ValueError(f"recipe {ref!r}: versions start at 1")
    return m.group("id"), int(v) if v is not None else None


def parse_since(text: str) -> float:
    """``2026-12-01`` or an ISO 8601 time (UTC unless it names a zone) → epoch seconds."""
    if not isinstance(text, str) or len(text) > 64:
        raise ValueError(f"--since {text!r}: expected a date like 2026-12-01 or an ISO time")
    try:
        t = dt.datetime.fromisoformat(text.strip())
    except ValueError:
        raise ValueError(f"--since {text!r}: expected a date like 2026-12-01 or an ISO "
                         "time like 2026-12-01T06:00:00Z") from None
    if t.tzinfo is None:
        t = t.replace(tzinfo=dt.UTC)
    return t.timestamp()


def _check_glob(glob: str | None) -> str | None:
    if glob is None:
        return None
    if not isinstance(glob, str) or not 0 < len(glob) <= 256 or "\x00" in glob:
        raise ValueError(f"--part-id {glob!r}: a glob of 1..256 characters")
    return glob


# ---------------------------------------------------------------------------- selection
def _ro_db(var_dir: Path) -> sqlite3.Connection:
    path = Path(var_dir) / "station.db"
    if not path.is_file():
        raise ValueError(f"no results store at {path}")
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=10.0)
    db.row_factory = sqlite3.Row
    return db


def select_parts(var_dir: Path, recipe_id: str, since: float, part_glob: str | None = None,
                 *, limit: int = MAX_REPLAY_PARTS) -> list[dict[str, Any]]:
    """Completed results of ``recipe_id`` created since ``since`` (oldest first)."""
    part_glob = _check_glob(part_glob)
    sql = ("SELECT job_id, part_id, recipe_id, recipe_version, verdict, reason, created_at"
           " FROM results WHERE result_state='Completed' AND recipe_id=? AND created_at>=?")
    args: list[Any] = [recipe_id, since]
    if part_glob is not None:
        sql += " AND part_id GLOB ?"
        args.append(part_glob)
    sql += " ORDER BY seq LIMIT ?"
    args.append(limit + 1)
    db = _ro_db(var_dir)
    try:
        rows = [dict(r) for r in db.execute(sql, args).fetchall()]
    finally:
        db.close()
    if len(rows) > limit:
        raise ValueError(f"{len(rows) - 1}+ parts match; a replay takes at most {limit} "
                         "(narrow --since or --part-id)")
    return rows


def _recipe_version(var_dir: Path, recipe_id: str, version: int | None) -> dict[str, Any]:
    db = _ro_db(var_dir)
    try:
        rows = db.execute("SELECT version, body FROM recipe_versions WHERE recipe_id=?"
                          " ORDER BY version", (recipe_id,)).fetchall()
    finally:
        db.close()
    if not rows:
        raise ValueError(f"unknown recipe {recipe_id!r} (no version in the store)")
    versions = {r["version"]: json.loads(r["body"]) for r in rows}
    v = version if version is not None else max(versions)
    if v not in versions:
        raise ValueError(f"recipe {recipe_id!r} has no version {v}; versions: "
                         f"{sorted(versions)}")
    return versions[v]


def prepare_replay(var_dir: Path, recipe_ref: str, since: str, part_glob: str | None = None,
                   *, archive_root: str | None = None) -> dict[str, Any]:
    """Everything a replay needs: the recipe version, its taught data, the parts.

    Raises
    ------
    ValueError
        A malformed reference/date/glob, an unknown recipe or version, a recipe version
        that needs teaching and was not taught, or too many parts.
    """
    from station.inspection.recipes import Recipe

    rid, version = parse_recipe_ref(recipe_ref)
    since_ts = parse_since(since)
    recipe = Recipe.model_validate(_recipe_version(var_dir, rid, version))
    taught_path = Path(var_dir) / "taught" / f"{recipe.id}-v{recipe.version}.npz"
    if taught_path.is_file():
        with np.load(taught_path) as f:
            taught = {k: f[k] for k in f.files}
    elif recipe.needs_teach:
        raise ValueError(f"recipe {recipe.id} v{recipe.version} is not prepared: teach it "
                         f"(POST /api/v1/recipes/{recipe.id}/prepare) before replaying")
    else:
        taught = {}
    parts = select_parts(var_dir, rid, since_ts, part_glob)
    root = archive_root or str((Path(var_dir) / "artifacts").resolve())
    for p in parts:
        p["raw_url"] = archive.raw_url(root, p["job_id"])
    if parts and archive_root is None and not any(Path(p["raw_url"]).is_dir() for p in parts):
        # Nothing to re-judge: the station kept no raw acquisitions (the default). Running
        # would "replay" every part as failed.
        raise ValueError(
            f"none of the {len(parts)} parts of {rid} since {since} has its raw acquisition "
            f"archived ({archive.RAW_GROUP}): replay needs store.save_raw: true with "
            "store.raw_format: zarr at inspection time; parts inspected before that cannot "
            "be replayed")
    return {"recipe": recipe.model_dump(mode="json"), "taught": taught, "parts": parts,
            "since": since, "since_ts": since_ts, "part_glob": part_glob}


# ---------------------------------------------------------------------------- one unit
def replay_unit(part: dict[str, Any], recipe_doc: dict[str, Any], taught: dict[str, Any],
                storage_options: dict[str, Any] | None = None) -> dict[str, Any]:
    """Process + decide one archived part with the recipe (on a worker)."""
    from station.inspection.decide import decide
    from station.inspection.methods import get_method
    from station.inspection.recipes import Recipe

    recipe = Recipe.model_validate(recipe_doc)
    acq, _attrs = archive.open_raw(part["raw_url"], storage_options)
    method = get_method(recipe.method)
    processed = method.process(acq, dict(taught), recipe)
    decision = decide(processed, recipe, dict(taught))
    content = decision.content()
    return {"job_id": part["job_id"], "verdict": content["verdict"],
            "reason": content["reason"], "defects": _plain(content["defects"])}


def _plain(x: Any) -> Any:
    return json.loads(json.dumps(x, default=lambda o: o.tolist() if hasattr(o, "tolist")
                                 else str(o)))


def confusion(parts: list[dict[str, Any]], new: list[dict[str, Any] | str]
              ) -> dict[str, dict[str, int]]:
    """``table[old][new]``: counts of old against new verdicts (``failed``: not replayed)."""
    table = {o: {n: 0 for n in (*VERDICTS, "failed")} for o in VERDICTS}
    for p, r in zip(parts, new, strict=True):
        old = p["verdict"] if p["verdict"] in VERDICTS else "NOK"
        col = r["verdict"] if isinstance(r, dict) and r.get("verdict") in VERDICTS \
            else "failed"
        table[old][col] += 1
    return table


# ---------------------------------------------------------------------------- the run
def run_replay(prepared: dict[str, Any], *, replay_id: str | None = None,
               scheduler: str | None = None, workers: int | None = None,
               serial: bool = False, unit_timeout_s: float = 600.0,
               storage_options: dict[str, Any] | None = None, client: Any = None,
               on_progress: Callable[[int, int], None] | None = None,
               progress_bar: bool = False) -> dict[str, Any]:
    """Replay every part of :func:`prepare_replay`'s result; the report (see module doc)."""
    from station.evaluation.engine import ProgressBar, UnitFailure, dask_client, map_units

    replay_id = replay_id or new_replay_id()
    parts, recipe_doc, taught = prepared["parts"], prepared["recipe"], prepared["taught"]
    total = len(parts)
    bar = ProgressBar(total, title="parts") if progress_bar and total else None
    done = [0]

    def on_done(i: int, res: Any) -> None:
        done[0] += 1
        if bar is not None:
            bar.update(parts[i]["part_id"], failed=isinstance(res, UnitFailure))
        if on_progress is not None:
            on_progress(done[0], total)

    t0 = time.perf_counter()
    if serial:
        results: list[Any] = []
        for i, p in enumerate(parts):
            try:
                r: Any = replay_unit(p, recipe_doc, taught, storage_options)
            except Exception as exc:  # recorded per part; the replay goes on
                from station.evaluation.engine import Unit

                r = UnitFailure(Unit("replay", i, "", p["job_id"]), f"{type(exc).__name__}: "
                                f"{exc}")
            results.append(r)
            on_done(i, r)
    else:
        def _map(c: Any) -> list[Any]:
            # one copy of the taught arrays per worker, not one per unit
            shared = c.scatter([taught], broadcast=True)[0] if taught else {}
            keys = [f"replay-{replay_id}-{i:06d}" for i in range(total)]
            return map_units(c, replay_unit, parts, recipe_doc, shared, storage_options,
                             keys=keys, timeout_s=unit_timeout_s, on_done=on_done)

        if client is not None:
            results = _map(client)
        else:
            with dask_client(scheduler, workers=workers) as c:
                results = _map(c)
    wall = time.perf_counter() - t0
    return build_report(replay_id, prepared, results, wall)


def build_report(replay_id: str, prepared: dict[str, Any], results: list[Any],
                 wall_s: float) -> dict[str, Any]:
    parts, recipe = prepared["parts"], prepared["recipe"]
    new: list[Any] = [r if isinstance(r, dict) else getattr(r, "why", str(r)) for r in results]
    changed, failed, replayed = [], [], {}
    for p, r in zip(parts, new, strict=True):
        old_link = f"/api/v1/results/{p['job_id']}"
        if not isinstance(r, dict):
            failed.append({"job_id": p["job_id"], "part_id": p["part_id"], "why": r,
                           "old": {"verdict": p["verdict"], "link": old_link}})
            continue
        replayed[p["job_id"]] = {**r, "part_id": p["part_id"],
                                 "old": {"verdict": p["verdict"], "reason": p["reason"],
                                         "recipe_version": p["recipe_version"]}}
        if r["verdict"] != p["verdict"]:
            changed.append({
                "job_id": p["job_id"], "part_id": p["part_id"],
                "old": {"verdict": p["verdict"], "reason": p["reason"],
                        "recipe_version": p["recipe_version"], "link": old_link},
                "new": {"verdict": r["verdict"], "reason": r["reason"],
                        "recipe_version": recipe["version"],
                        "link": f"/api/v1/replays/{replay_id}/results/{p['job_id']}"}})
    return {
        "replay_id": replay_id, "state": "completed",
        "recipe": {"id": recipe["id"], "version": recipe["version"],
                   "method": recipe["method"]},
        "since": prepared["since"], "part_id": prepared["part_glob"],
        "progress": {"done": len(parts), "total": len(parts)},
        "parts": len(parts), "confusion": confusion(parts, new),
        "changed": changed, "failed": failed, "results": replayed,
        "wall_s": round(wall_s, 3),
        "parts_per_s": round(len(parts) / wall_s, 3) if wall_s > 0 and parts else None,
    }


def new_replay_id() -> str:
    return "rp-" + uuid.uuid4().hex[:12]


def confusion_markdown(report: dict[str, Any]) -> str:
    """The confusion table and the changed parts as Markdown."""
    c = report["confusion"]
    lines = [f"Replay {report['replay_id']}: recipe {report['recipe']['id']} "
             f"v{report['recipe']['version']} on {report['parts']} archived parts since "
             f"{report['since']}" + (f" (part id {report['part_id']})"
                                     if report.get("part_id") else ""), "",
             "| old \\ new | OK | NOK | failed |", "|---|---:|---:|---:|"]
    for old in VERDICTS:
        lines.append(f"| {old} | {c[old]['OK']} | {c[old]['NOK']} | {c[old]['failed']} |")
    lines.append("")
    lines.append(f"{len(report['changed'])} part(s) changed verdict"
                 + (":" if report["changed"] else "."))
    for ch in report["changed"][:200]:
        lines.append(f"- {ch['part_id']} ({ch['job_id']}): {ch['old']['verdict']} → "
                     f"{ch['new']['verdict']} ({ch['new']['reason'] or 'no reason'}); "
                     f"{ch['old']['link']} · {ch['new']['link']}")
    if len(report["changed"]) > 200:
        lines.append(f"- … {len(report['changed']) - 200} more in the JSON report")
    if report["failed"]:
        lines.append(f"\n{len(report['failed'])} part(s) could not be replayed, e.g. "
                     f"{report['failed'][0]['part_id']}: {report['failed'][0]['why']}")
    if report.get("parts_per_s"):
        lines.append(f"\n{report['parts_per_s']:.1f} parts/s ({report['wall_s']:.1f} s)")
    return "\n".join(lines)


# ---------------------------------------------------------------------------- storage
class ReplayStore:
    """Replay reports as ``var/replays/<id>.json`` (written atomically; never the results DB)."""

    _ID = re.compile(r"^rp-[0-9a-f]{12}$")

    def __init__(self, var_dir: Path) -> None:
        self.dir = Path(var_dir) / "replays"
        self._lock = threading.Lock()

    def path(self, replay_id: str) -> Path:
        if not self._ID.match(replay_id):
            raise KeyError(replay_id)
        return self.dir / f"{replay_id}.json"

    def save(self, doc: dict[str, Any]) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        path = self.path(doc["replay_id"])
        tmp = path.with_name(path.name + f".{os.getpid()}.{threading.get_ident()}.tmp")
        with self._lock:
            tmp.write_text(json.dumps(doc))
            os.replace(tmp, path)

    def get(self, replay_id: str) -> dict[str, Any] | None:
        try:
            return json.loads(self.path(replay_id).read_text())
        except (KeyError, FileNotFoundError):
            return None

    def list(self, limit: int = 50) -> list[dict[str, Any]]:
        if not self.dir.is_dir():
            return []
        files = sorted(self.dir.glob("rp-*.json"), key=lambda p: p.stat().st_mtime,
                       reverse=True)[:limit]
        out = []
        for f in files:
            try:
                d = json.loads(f.read_text())
            except (OSError, ValueError):
                continue
            out.append({k: d.get(k) for k in ("replay_id", "state", "recipe", "since",
                                               "part_id", "progress", "confusion", "error")})
        return out

