"""/api/runs: start (create), list, read, abort, hold and resume, export the data of runs."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Path, Query, status
from fastapi.responses import Response, StreamingResponse
from sqlalchemy import select
from sqlalchemy.orm import selectinload

from ..errors import Conflict, NotFound, Unprocessable
from ..runs.analysis import analyze_run
from ..runs import data, export
from ..runs.manager import read_rows
from ..runs.state import RunStatus
from ..storage.models import Run, RunEvent
from .deps import ConsoleDep, ManagerDep, SessionDep
from .filters import RunKind
from .problems import DB_ID_MAX, responses
from .schemas import RunCreate, RunRead, run_read

router = APIRouter(prefix="/api/runs", tags=["runs"])

RunId = Annotated[int, Path(ge=1, le=DB_ID_MAX, description="run id")]


@router.post("", response_model=RunRead, status_code=status.HTTP_201_CREATED, responses=responses(404, 409))
def start_run(body: RunCreate, manager: ManagerDep, session: SessionDep) -> RunRead:
    """Start a run at once if the rig is idle (409 otherwise)."""
    run_id = manager.start(body.sample_id, body.protocol, body.protocol_id, body.controller,
                           allow_ruptured=body.allow_ruptured)
    run = session.get(Run, run_id)
    assert run is not None
    return run_read(run)


@router.get("", response_model=list[RunRead])
def list_runs(
    session: SessionDep,
    sample_id: Annotated[int | None, Query(ge=1, le=DB_ID_MAX)] = None,
    kind: Annotated[RunKind | None, Query()] = None,
    status_: Annotated[RunStatus | None, Query(alias="status")] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 200,
    offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
) -> list[RunRead]:
    """Runs, newest first, filtered by sample, kind and status."""
    q = select(Run)
    if sample_id is not None:
        q = q.where(Run.sample_id == sample_id)
    if kind:
        q = q.where(Run.kind == kind.value)
    if status_:
        q = q.where(Run.status == status_.value)
    runs = session.scalars(q.order_by(Run.id.desc()).limit(limit).offset(offset)).all()
    return [run_read(r, with_events=False) for r in runs]


def _get(session: SessionDep, run_id: int) -> Run:
    run = session.scalars(select(Run).where(Run.id == run_id).options(selectinload(Run.events))).first()
    if run is None:
        raise NotFound(f"run {run_id} does not exist")
    return run


@router.get("/{run_id}", response_model=RunRead, responses=responses(404))
def get_run(run_id: RunId, session: SessionDep) -> RunRead:
    """A run with its snapshots, status, results, timing and events."""
    return run_read(_get(session, run_id))


@router.post("/{run_id}/abort", response_model=RunRead, responses=responses(404, 409))
def abort_run(run_id: RunId, manager: ManagerDep, session: SessionDep) -> RunRead:
    """End the running run as aborted; the piezo holds and every tick so far is kept."""
    manager.abort(run_id)
    manager.wait_idle(2.0)
    session.expire_all()
    return run_read(_get(session, run_id))


@router.post("/{run_id}/hold", response_model=RunRead, responses=responses(404, 409))
def hold_run(run_id: RunId, manager: ManagerDep, session: SessionDep) -> RunRead:
    """Hold the present force command: the programme's clock stops until resume (a hold event marks the ticks)."""
    manager.hold(run_id)
    return run_read(_get(session, run_id))


@router.post("/{run_id}/resume", response_model=RunRead, responses=responses(404, 409))
def resume_run(run_id: RunId, manager: ManagerDep, session: SessionDep) -> RunRead:
    """Let a held run's programme go on from where it stopped."""
    manager.resume(run_id)
    return run_read(_get(session, run_id))


@router.post("/{run_id}/analyze", response_model=RunRead, responses=responses(404, 409))
def analyze(run_id: RunId, console: ConsoleDep, session: SessionDep) -> RunRead:
    """Redo the analysis of a finished run from its stored ticks with the present analysis version."""
    run = _get(session, run_id)
    if not RunStatus(run.status).finished:
        raise Conflict(f"run {run_id} is {run.status}; analyse it once it has ended")
    assert console.sessions is not None
    rows = read_rows(console.sessions, run.id)
    used = run.rig.get("calibration_in_use") or {}
    kc = float(used.get("kc_effective_n_per_m") or used.get("kc_n_per_m") or run.rig.get("kc_n_per_m") or 0.0)
    if kc <= 0:
        raise Conflict(f"run {run_id} stored no cantilever calibration to analyse with")
    results = dict(run.results or {})
    rupture_seq = None
    if run.outcome == "ruptured":
        seqs = [e.seq for e in run.events if e.kind == "ruptured" and e.seq is not None]
        rupture_seq = seqs[0] if seqs else rows.shape[0] - 1
    results["analysis"] = analyze_run(run.kind, run.protocol, rows, run.sample_snapshot, kc, rupture_seq,
                                      used or None)
    run.results = results
    session.add(RunEvent(run_id=run.id, seq=None, kind="analyzed", message=f"analysis version {results['analysis']['version']}"))
    session.commit()
    session.expire(run)  # the answer carries the event just recorded
    return run_read(_get(session, run_id))


@router.get("/{run_id}/data", response_model=None, responses={
    **responses(404, 500),
    200: {"description": "the ticks as CSV (default), JSON columns or a Parquet file, each with the run's metadata",
          "content": {"text/csv": {"schema": {"type": "string"}},
                      "application/json": {"schema": {"type": "object"}},
                      "application/vnd.apache.parquet": {"schema": {"type": "string", "format": "binary"}}}},
})
def run_data(
    run_id: RunId,
    console: ConsoleDep,
    session: SessionDep,
    format: Annotated[Literal["csv", "json", "parquet"], Query(description="csv, json or parquet")] = "csv",
    t0_s: Annotated[float | None, Query(ge=0, le=1e9, allow_inf_nan=False,
                                        description="window start [s] (default: the run's first tick)")] = None,
    t1_s: Annotated[float | None, Query(ge=0, le=1e9, allow_inf_nan=False,
                                        description="window end [s], included (default: the run's last tick)")] = None,
    max_points: Annotated[int | None, Query(ge=2, le=10_000_000, description=(
        "at most this many points per column: a window of more ticks is cut into buckets that each keep "
        "every column's minimum and maximum; default: every tick"))] = None,
) -> Response:
    """The stored ticks of a run (or of the window t0_s … t1_s) in display units, with the run's metadata.

    Columns: seq, t_s, f_cmd_uN, f_uN, x_p_cmd_um, x_p_um, strain (a fraction), x_ff_um, x_fb_um, f_cmp_uN,
    late_us, strain_pct, stress_MPa. With `max_points` the answer says how many ticks each point stands for.
    """
    if t0_s is not None and t1_s is not None and t1_s < t0_s:
        raise Unprocessable(("query", "t1_s"), f"the window ends (t1_s = {t1_s:g} s) before it starts (t0_s = {t0_s:g} s)")
    run = _get(session, run_id)
    assert console.sessions is not None
    sessions = console.sessions
    w = data.window(run.period_s, run.stored_ticks, t0_s, t1_s)
    v = data.view(sessions, run.id, run.stored_ticks, w, max_points if max_points is not None else max(2, w.ticks))
    area = export.area_m2(run)
    meta = export.metadata(run)
    meta["window"] = {"t0_s": w.t0_s, "t1_s": w.t1_s, "ticks": w.ticks, "max_points": max_points,
                      "decimated": v.decimation.decimated, "bucket_ticks": v.decimation.bucket, "source": v.source}
    blocks: Iterator[Any] = (export.display_block(b, area) for b in data.rebatch(v.rows, export.BLOCK))
    # The first block is read before the answer starts, so damaged data there is a 500 naming it (CorruptData);
    # a damaged chunk further in ends the stream early, logged in one line.
    first = next(blocks, None)
    blocks = itertools.chain([first], blocks) if first is not None else iter(())
    name = f"run-{run.id}" + (f"-{w.t0_s:g}-{w.t1_s:g}s" if t0_s is not None or t1_s is not None else "")
    if format == "json":
        head = {"run_id": run.id, "status": run.status, "metadata": meta, "window": meta["window"]}
        return StreamingResponse(export.stream_json(head, blocks), media_type="application/json")
    if format == "parquet":
        return StreamingResponse(export.stream_parquet(meta, blocks), media_type="application/vnd.apache.parquet",
                                 headers={"Content-Disposition": f'attachment; filename="{name}.parquet"'})
    return StreamingResponse(export.stream_csv(meta, blocks), media_type="text/csv",
                             headers={"Content-Disposition": f'attachment; filename="{name}.csv"'})
