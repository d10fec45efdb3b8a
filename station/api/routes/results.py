"""Results: by job, by part, paged lists, artifacts, acknowledgement."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, Query
from fastapi.responses import FileResponse

from station.api import models
from station.api.deps import AccessDep, Operator, ResultsDep, SettingsDep
from station.api.query import instant

#: the longest long poll (``?wait=``), seconds: below common proxy and client timeouts
MAX_WAIT_S = 60.0
_WAIT = ("long poll: answer when {what}, or after this many seconds (at most 60 and "
         "the station's long_poll_max_s; 0: at once)")
_TIME = ("finished {how} this time: epoch seconds or ISO 8601 (2026-12-25T01:00:00Z; UTC "
         "without an offset); leaves out jobs still Processing")

router = APIRouter(prefix="/api/v1/results", tags=["results"])


@router.get("", operation_id="list_results", response_model=models.ResultPage)
async def list_results(
    results: ResultsDep, settings: SettingsDep, caller: Operator,
    part_id: str | None = None, recipe_id: str | None = None,
    verdict: Literal["OK", "NOK"] | None = None,
    limit: int = Query(50, ge=1, le=500),
    before: int | None = Query(None, ge=0, le=2**63 - 1,
                               description="page cursor: 'next' of the previous page"),
    since: str | None = Query(None, max_length=40, description=_TIME.format(how="at or after")),
    until: str | None = Query(None, max_length=40, description=_TIME.format(how="before")),
    wait: float = Query(0.0, ge=0, le=MAX_WAIT_S,
                        description=_WAIT.format(what="the page has a result")),
) -> dict:
    """Newest first; pass ``before=<next>`` for the next page. An MES keeps up with
    ``?since=<finished_at of the newest it has>&wait=30`` (repeat; an empty page after the
    wait means nothing new)."""
    return await results.page(part_id=part_id, recipe_id=recipe_id, verdict=verdict,
                              limit=limit, before_seq=before, since=instant(since, "since"),
                              until=instant(until, "until"),
                              wait_s=min(wait, settings.long_poll_max_s))


@router.get("/{job_id}", operation_id="get_result", response_model=models.Result)
async def get_result(
    job_id: str, results: ResultsDep, settings: SettingsDep, caller: Operator,
    wait: float = Query(0.0, ge=0, le=MAX_WAIT_S,
                        description=_WAIT.format(what="the job is no longer Processing")),
) -> dict:
    """``result_state`` (Processing, Completed, Aborted, Failed) and ``content``.
    ``?wait=30`` after ``POST /api/v1/jobs``: the result as soon as it is there."""
    return await results.get(job_id, wait_s=min(wait, settings.long_poll_max_s))


@router.get("/{job_id}/artifacts/{name}", operation_id="get_artifact")
async def get_artifact(job_id: str, name: str, results: ResultsDep,
                       caller: Operator) -> FileResponse:
    """``score.png`` (pseudo colours, defects outlined; rendered on the first request),
    ``score.npy`` (exact float32 scores), ``overlay.npz`` (mask, labels), ``raw.npz``."""
    path, media_type = await results.artifact(job_id, name)
    return FileResponse(path, media_type=media_type)


@router.post("/{job_id}/acknowledge", operation_id="acknowledge_result",
             response_model=models.Result)
async def acknowledge(job_id: str, results: ResultsDep, access: AccessDep,
                      caller: Operator) -> dict:
    """An operator saw this result (recorded with who and when, audited):
    ``acknowledged_by`` is the token's label with its role and id (``"Anna (operator:tok_…)"``)."""
    return await results.acknowledge(job_id, caller.who,
                                     by=await access.attribution(caller.who, caller.token_id))
