"""A small Python client of the console's REST and websocket API (display units, as the API speaks).

Importing it starts nothing; every call is one HTTP request to a running `fibril serve`. Errors
come back as `ConsoleError` subclasses carrying the server's own message::

    from app.client import Console
    from app.protocols import CreepProtocol

    con = Console("http://127.0.0.1:8000")
    sample = con.get_or_create_sample("tendon-07", length_um=50, diameter_nm=180)
    run = con.start_run(sample, CreepProtocol(hold_uN=1.0, hold_s=30))
    run = con.wait_run(run["id"])
    data = con.data(run["id"])          # RunData: numpy columns t_s, f_uN, strain, ...
    df = con.run_data(run["id"]).to_pandas()   # a DataFrame, the run's metadata in df.attrs (pandas extra)
    rows = con.result_rows("creep", species="mouse")   # GET /api/results: analysed runs with ± columns
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import httpx
import numpy as np
import orjson
from numpy.typing import NDArray

if TYPE_CHECKING:  # the models pull in scipy through `controller`; imported where used so `fibril runs` starts fast
    from pydantic import BaseModel

    from controller import ControllerSettings

    from .protocols import AnyProtocol
    from .sequences import QueueCreate, SequenceFile

RUN_FINISHED = frozenset({"completed", "aborted", "failed", "interrupted"})
QUEUE_FINISHED = frozenset({"completed", "cancelled", "failed"})

_OPERATING = {"jogging", "returning", "unloading", "taring", "finding_slack"}
"""The rig's states while one of its operations runs."""


def queue_settled(queue: Mapping[str, Any]) -> bool:
    """True once a queue has ended and none of its items is still running (a cancelled queue's run ends just after)."""
    return queue["status"] in QUEUE_FINISHED and not any(i["status"] == "running" for i in queue["items"])


SampleRef = int | str | Mapping[str, Any]
"""A sample given by id, by label, or as the dict the API returned."""


class ConsoleError(RuntimeError):
    """The console refused a request or could not be reached; `message` is what it said."""

    def __init__(self, message: str, status_code: int | None = None, detail: Any = None) -> None:
        super().__init__(message)
        self.message = message
        self.status_code = status_code
        self.detail = detail


class AuthError(ConsoleError):
    """401/403: the API token is missing or wrong, or the origin is refused."""


class NotFoundError(ConsoleError):
    """404: the sample, run or queue does not exist."""


class ConflictError(ConsoleError):
    """409: not possible in the present state (the rig is busy, a queue holds it, the run has ended)."""


class InvalidRequest(ConsoleError):
    """422: the server rejected a field; `errors` lists (field path, message) pairs."""

    def __init__(self, message: str, status_code: int | None, detail: Any, errors: list[tuple[str, str]]) -> None:
        super().__init__(message, status_code, detail)
        self.errors = errors


class WaitTimeout(ConsoleError, TimeoutError):
    """A run or queue did not finish within the time given."""


def field_path(loc: Iterable[str | int]) -> str:
    """A pydantic/FastAPI error location as a path: ('runs', 1, 'protocol', 'hold_uN') → runs[1].protocol.hold_uN."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _errors_of(detail: Any) -> list[tuple[str, str]]:
    if isinstance(detail, list):
        errs = []
        for e in detail:
            if isinstance(e, Mapping):
                loc = [p for p in e.get("loc", ()) if p != "body"]
                errs.append((field_path(loc), str(e.get("msg", "")).removeprefix("Value error, ")))
        return errs
    return []


def _raise_for(r: httpx.Response) -> None:
    if r.is_success:
        return
    try:
        detail: Any = r.json().get("detail", r.text)
    except (ValueError, AttributeError):
        detail = r.text
    where = f"{r.request.method} {r.request.url.path}"
    code = r.status_code
    if code == 422:
        errors = _errors_of(detail)
        text = "; ".join(f"{p}: {m}" if p else m for p, m in errors) or str(detail)
        raise InvalidRequest(f"{where}: {text}", code, detail, errors)
    cls = {401: AuthError, 403: AuthError, 404: NotFoundError, 409: ConflictError}.get(code, ConsoleError)
    raise cls(f"{where}: {detail if isinstance(detail, str) else orjson.dumps(detail).decode()} (HTTP {code})", code, detail)


def _window_params(fmt: str, t0_s: float | None, t1_s: float | None, max_points: int | None) -> dict[str, Any]:
    params: dict[str, Any] = {"format": fmt, "t0_s": t0_s, "t1_s": t1_s, "max_points": max_points}
    return {k: v for k, v in params.items() if v is not None}


@dataclass(frozen=True)
class RunData:
    """Every stored tick of a run as numpy columns, in the export's display units."""

    run_id: int
    status: str
    seq: NDArray[np.int64]
    t_s: NDArray[np.float64]
    f_cmd_uN: NDArray[np.float64]
    f_uN: NDArray[np.float64]
    x_p_cmd_um: NDArray[np.float64]
    x_p_um: NDArray[np.float64]
    strain: NDArray[np.float64]
    """dimensionless (0.01 = 1 %)"""
    x_ff_um: NDArray[np.float64]
    x_fb_um: NDArray[np.float64]
    f_cmp_uN: NDArray[np.float64]
    late_us: NDArray[np.float64]
    metadata: Mapping[str, Any] = field(default_factory=dict)
    """What the run was (`Console.run_data`: `run_metadata`): sample, calibration, protocol, analysis; {} from `data`."""

    @classmethod
    def columns(cls) -> tuple[str, ...]:
        """Names of the per-tick columns, in export order."""
        return tuple(f.name for f in fields(cls) if f.name not in ("run_id", "status", "metadata"))

    @classmethod
    def from_export(cls, doc: Mapping[str, Any]) -> RunData:
        """From the JSON document of GET /api/runs/{id}/data?format=json."""
        data = doc["data"]
        cols: dict[str, Any] = {}
        for name in cls.columns():
            dtype = np.int64 if name == "seq" else np.float64
            cols[name] = np.asarray(data.get(name, ()), dtype=dtype)
        return cls(run_id=int(doc["run_id"]), status=str(doc["status"]), **cols)

    def __len__(self) -> int:
        return int(self.seq.size)

    def as_array(self) -> NDArray[np.float64]:
        """One (n, 11) float array with the columns in `columns()` order."""
        return np.column_stack([getattr(self, c).astype(np.float64) for c in self.columns()])

    def to_pandas(self) -> Any:
        """The ticks as a pandas DataFrame (one column per `columns()`, display units in the names; `strain` a
        fraction), the run's metadata in `DataFrame.attrs` (`run_id`, `status` and `metadata`'s keys).

        pandas is an optional extra: `pip install 'fibril-console[pandas]'`.
        """
        try:
            import pandas as pd
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise ImportError("RunData.to_pandas needs pandas: pip install 'fibril-console[pandas]'") from exc
        df = pd.DataFrame({c: getattr(self, c) for c in self.columns()})
        df.attrs.update({"run_id": self.run_id, "status": self.status, **dict(self.metadata)})
        return df


def run_metadata(run: Mapping[str, Any]) -> dict[str, Any]:
    """What a run was, from GET /api/runs/{id}: kind, status and outcome, times, the sample as the run took it (SI
    snapshot, with its diameter's uncertainty), the calibration in use, protocol and controller, the analysis version
    and its uncertainty inputs, and the column units."""
    rig = run.get("rig") or {}
    analysis = (run.get("results") or {}).get("analysis") or {}
    return {
        "kind": run.get("kind"), "outcome": run.get("outcome"), "controller_kind": run.get("controller_kind"),
        "started_at": run.get("started_at"), "ended_at": run.get("ended_at"), "period_s": run.get("period_s"),
        "stored_ticks": run.get("stored_ticks"), "expected_ticks": run.get("expected_ticks"),
        "sample": dict(run.get("sample") or {}), "calibration": dict(rig.get("calibration_in_use") or {}),
        "protocol": dict(run.get("protocol") or {}), "controller": dict(run.get("controller") or {}),
        "analysis_version": analysis.get("version"),
        "uncertainty_inputs": (analysis.get("uncertainty") or {}).get("inputs"),
        "units": {"t_s": "s", "f_cmd_uN": "µN", "f_uN": "µN", "x_p_cmd_um": "µm", "x_p_um": "µm", "strain": "1 (fraction)",
                  "x_ff_um": "µm", "x_fb_um": "µm", "f_cmp_uN": "µN", "late_us": "µs"},
    }


def _dump(model: BaseModel | Mapping[str, Any] | None) -> Any:
    if model is None:
        return None
    if hasattr(model, "model_dump"):
        return model.model_dump(mode="json")
    return dict(model)


class Console:
    """Client of one console at `url` (e.g. http://127.0.0.1:8000); `token` is FIBRIL_API_TOKEN if it has one."""

    def __init__(self, url: str = "http://127.0.0.1:8000", token: str | None = None, timeout_s: float = 30.0,
                 transport: httpx.BaseTransport | None = None) -> None:
        self.url = url.rstrip("/")
        self.token = token
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self._http = httpx.Client(base_url=self.url, headers=headers, timeout=timeout_s, transport=transport)

    # -- plumbing ----------------------------------------------------------------------------
    def close(self) -> None:
        """Close the HTTP connection pool."""
        self._http.close()

    def __enter__(self) -> Console:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    def request(self, method: str, path: str, **kw: Any) -> httpx.Response:
        """One request; raises ConsoleError (or a subclass) unless the answer is 2xx."""
        try:
            r = self._http.request(method, path, **kw)
        except httpx.TransportError as exc:
            raise ConsoleError(f"cannot reach the console at {self.url}: {exc}") from exc
        _raise_for(r)
        return r

    def _get(self, path: str, params: Mapping[str, Any] | None = None) -> Any:
        clean = {k: v for k, v in (params or {}).items() if v is not None}
        return self.request("GET", path, params=clean).json()

    def _post(self, path: str, body: Any = None) -> Any:
        r = self.request("POST", path, json=body) if body is not None else self.request("POST", path)
        return r.json() if r.content else None

    # -- console -----------------------------------------------------------------------------
    def health(self) -> dict[str, Any]:
        """GET /api/health."""
        return self._get("/api/health")

    def rig(self) -> dict[str, Any]:
        """Rig state, limits and the active run's progress (GET /api/rig)."""
        return self._get("/api/rig")

    # -- the rig's operations between runs ------------------------------------------------------
    def _operate(self, path: str, body: Mapping[str, Any], wait: bool, timeout_s: float) -> dict[str, Any]:
        state = self._post(path, {k: v for k, v in body.items() if v is not None})
        op = (state.get("rig") or {}).get("operation") or {}
        return self.wait_operation(op.get("id"), timeout_s) if wait else state

    def wait_operation(self, op_id: int | None = None, timeout_s: float = 120.0, poll_s: float = 0.05) -> dict[str, Any]:
        """Poll until the rig's operation (`op_id`, default the latest) has ended and the rig is idle; returns it
        (status done, refused, limit, failed, estop or fault, with its reason and result). WaitTimeout after
        `timeout_s`."""
        deadline = time.monotonic() + timeout_s
        while True:
            rig = self.rig()["rig"]
            op = rig.get("operation")
            if op is not None and (op_id is None or op.get("id") == op_id) and op["status"] != "running" \
                    and rig["state"] not in _OPERATING:
                return op
            if time.monotonic() > deadline:
                raise WaitTimeout(f"the rig's operation is still {op} ({rig['state']}) after {timeout_s:g} s")
            time.sleep(poll_s)

    def jog(self, dx_um: float | None = None, *, to_um: float | None = None, speed_um_per_s: float | None = None,
            wait: bool = True, timeout_s: float = 120.0) -> dict[str, Any]:
        """Move the piezo by `dx_um` or to `to_um` at a bounded speed (POST /api/rig/jog); with `wait`, the ended
        operation, else the console's state. ConflictError while a run or queue holds the rig."""
        return self._operate("/api/rig/jog", {"dx_um": dx_um, "to_um": to_um, "speed_um_per_s": speed_um_per_s},
                             wait, timeout_s)

    def unload(self, force_uN: float = 0.0, *, rate_uN_per_s: float | None = None, wait: bool = True,
               timeout_s: float = 120.0) -> dict[str, Any]:
        """Bring the force to `force_uN` under force control at a bounded rate, then hold (POST /api/rig/unload)."""
        return self._operate("/api/rig/unload", {"force_uN": force_uN, "rate_uN_per_s": rate_uN_per_s}, wait, timeout_s)

    def return_to(self, to: str | None = None, *, speed_um_per_s: float | None = None, wait: bool = True,
                  timeout_s: float = 120.0) -> dict[str, Any]:
        """The piezo back to the sample's slack position (`"slack"`) or the last run's start (`"run_start"`)
        (POST /api/rig/return)."""
        return self._operate("/api/rig/return", {"to": to, "speed_um_per_s": speed_um_per_s}, wait, timeout_s)

    def tare(self, n_ticks: int | None = None) -> dict[str, Any]:
        """Zero the force reading on the mean of `n_ticks` at rest (POST /api/rig/tare); ConflictError with the
        figures if the signal is not at rest. Returns the operation (its result holds the offset)."""
        state = self._post("/api/rig/tare", {"n_ticks": n_ticks} if n_ticks is not None else {})
        return (state.get("rig") or {}).get("operation") or {}

    def find_slack(self, sample: SampleRef, *, length_at_um: float | None = None, backoff_um: float | None = None,
                   speed_um_per_s: float | None = None, max_travel_um: float | None = None, wait: bool = True,
                   timeout_s: float = 180.0) -> dict[str, Any]:
        """Find the sample's slack position and length L0 (POST /api/samples/{id}/find-slack); with `wait`, the
        ended operation (its result: slack_x_p_um, slack_length_um, uncertainty_um)."""
        sid = self.sample_id(sample)
        return self._operate(f"/api/samples/{sid}/find-slack",
                             {"length_at_um": length_at_um, "backoff_um": backoff_um, "speed_um_per_s": speed_um_per_s,
                              "max_travel_um": max_travel_um}, wait, timeout_s)

    def hold_run(self, run_id: int) -> dict[str, Any]:
        """Hold the running run's force; its programme's clock stops (POST /api/runs/{id}/hold)."""
        return self._post(f"/api/runs/{int(run_id)}/hold")

    def resume_run(self, run_id: int) -> dict[str, Any]:
        """Let a held run go on (POST /api/runs/{id}/resume)."""
        return self._post(f"/api/runs/{int(run_id)}/resume")

    # -- samples -----------------------------------------------------------------------------
    def samples(self, label: str | None = None, species: str | None = None, tissue: str | None = None,
                diameter_min_nm: float | None = None, diameter_max_nm: float | None = None,
                has_run_kind: str | None = None, limit: int = 200, offset: int = 0) -> list[dict[str, Any]]:
        """Samples matching every filter given (`label` matches a part of the label, any case)."""
        return self._get("/api/samples", dict(label=label, species=species, tissue=tissue,
                                              diameter_min_nm=diameter_min_nm, diameter_max_nm=diameter_max_nm,
                                              has_run_kind=has_run_kind, limit=limit, offset=offset))

    def sample(self, sample: SampleRef) -> dict[str, Any]:
        """One sample with its runs; by id, label or dict (NotFoundError if there is none)."""
        return self._get(f"/api/samples/{self.sample_id(sample)}")

    def find_sample(self, label: str) -> dict[str, Any] | None:
        """The sample with exactly this label, or None."""
        for s in self.samples(label=label, limit=1000):
            if s["label"] == label:
                return s
        return None

    def create_sample(self, label: str, *, length_um: float | None = None, diameter_nm: float | None = None,
                      species: str | None = None, tissue: str | None = None, donor_age: str | None = None,
                      notes: str | None = None) -> dict[str, Any]:
        """Register a sample (ConflictError if the label exists)."""
        body = {k: v for k, v in dict(label=label, length_um=length_um, diameter_nm=diameter_nm, species=species,
                                      tissue=tissue, donor_age=donor_age, notes=notes).items() if v is not None}
        return self._post("/api/samples", body)

    def get_or_create_sample(self, label: str, **fields_: Any) -> dict[str, Any]:
        """The sample labelled `label`, registered with `fields_` if it does not exist yet (an existing one is not changed)."""
        found = self.find_sample(label)
        return found if found is not None else self.create_sample(label, **fields_)

    def sample_id(self, sample: SampleRef) -> int:
        """The id of a sample given by id, label or dict (NotFoundError for an unknown label)."""
        if isinstance(sample, Mapping):
            return int(sample["id"])
        if isinstance(sample, bool):
            raise TypeError("a sample is an id, a label or a sample dict")
        if isinstance(sample, int):
            return sample
        found = self.find_sample(sample)
        if found is None:
            raise NotFoundError(f"no sample is labelled {sample!r}", 404)
        return int(found["id"])

    # -- runs --------------------------------------------------------------------------------
    def runs(self, sample: SampleRef | None = None, kind: str | None = None, status: str | None = None,
             limit: int = 200, offset: int = 0) -> list[dict[str, Any]]:
        """Runs, newest first, filtered by sample, kind and status."""
        sid = None if sample is None else self.sample_id(sample)
        return self._get("/api/runs", dict(sample_id=sid, kind=kind, status=status,
                                           limit=limit, offset=offset))

    def run(self, run_id: int) -> dict[str, Any]:
        """One run: snapshots, status, results (SI), key_results (display units), timing, events."""
        return self._get(f"/api/runs/{int(run_id)}")

    def start_run(self, sample: SampleRef, protocol: AnyProtocol | Mapping[str, Any],
                  controller: ControllerSettings | Mapping[str, Any] | None = None,
                  allow_ruptured: bool = False) -> dict[str, Any]:
        """Start a run now (ConflictError if the rig is busy, a queue holds it or the sample is marked ruptured
        without `allow_ruptured`); returns it, pending or running."""
        body: dict[str, Any] = {"sample_id": self.sample_id(sample), "protocol": _dump(protocol)}
        if controller is not None:
            body["controller"] = _dump(controller)
        if allow_ruptured:
            body["allow_ruptured"] = True
        return self._post("/api/runs", body)

    def abort_run(self, run_id: int) -> dict[str, Any]:
        """Abort the running run (ConflictError if it is not running)."""
        return self._post(f"/api/runs/{int(run_id)}/abort")

    def wait_run(self, run_id: int, timeout_s: float | None = None, poll_s: float = 0.2) -> dict[str, Any]:
        """Poll until the run has ended (any status); WaitTimeout after `timeout_s` (default: its length + 60 s)."""
        run = self.run(run_id)
        if timeout_s is None:
            timeout_s = run["expected_ticks"] * run["period_s"] + 60.0
        deadline = time.monotonic() + timeout_s
        while run["status"] not in RUN_FINISHED:
            if time.monotonic() > deadline:
                raise WaitTimeout(f"run {run_id} is still {run['status']} after {timeout_s:g} s")
            time.sleep(poll_s)
            run = self.run(run_id)
        return run

    def results(self, run_id: int) -> dict[str, Any]:
        """A run's key results in display units (max_force_uN, creep_strain_end_pct, overshoot_pct, ...).

        Step overshoot_* and settling_time_s (in ±settling_band_uN) are the raw force against the
        command; smoothed_* are the paper's figures on a moving average of smoothed_window_ms.
        """
        return dict(self.run(run_id)["key_results"])

    def data(self, run_id: int, t0_s: float | None = None, t1_s: float | None = None,
             max_points: int | None = None) -> RunData:
        """The stored ticks of a run (or of its window t0_s … t1_s, both included) as numpy arrays.

        With `max_points` a window of more ticks comes back as at most that many points per column, each
        bucket of ticks giving its minimum and maximum of every column (so no spike is lost).
        """
        r = self.request("GET", f"/api/runs/{int(run_id)}/data",
                         params=_window_params("json", t0_s, t1_s, max_points))
        return RunData.from_export(orjson.loads(r.content))

    def run_data(self, run_id: int) -> RunData:
        """Every stored tick of a run with what the run was (`RunData.metadata`, `run_metadata`): `.to_pandas()`
        gives a DataFrame with that metadata in its `attrs`."""
        data = self.data(run_id)
        return RunData(**{f.name: getattr(data, f.name) for f in fields(RunData) if f.name != "metadata"},
                       metadata=run_metadata(self.run(run_id)))

    def result_rows(self, kind: str, *, status: str = "completed", sample: SampleRef | None = None,
                    **filters: Any) -> list[dict[str, Any]]:
        """Analysed runs of one kind across samples (GET /api/results; DMA: a row per run and frequency), display
        units in the names, each figure's standard uncertainty beside it (`modulus_MPa`, `modulus_u_MPa`).

        `status`: completed (default), aborted, failed, interrupted or any; `filters`: label, species, tissue,
        diameter_min_nm, diameter_max_nm, controller.
        """
        params: dict[str, Any] = {"kind": kind, "status": status, **{k: v for k, v in filters.items() if v is not None}}
        if sample is not None:
            params["sample_id"] = self.sample_id(sample)
        return list(self._get("/api/results", params)["rows"])

    def results_csv(self, kind: str, *, status: str = "completed", **filters: Any) -> str:
        """The same rows as `result_rows`, as the CSV the Results page downloads."""
        params = {"kind": kind, "status": status, "format": "csv", **{k: v for k, v in filters.items() if v is not None}}
        return self.request("GET", "/api/results", params=params).text

    def data_csv(self, run_id: int, t0_s: float | None = None, t1_s: float | None = None,
                 max_points: int | None = None) -> str:
        """The run's ticks as the CSV export (for a spreadsheet): `# key: JSON` metadata lines, then the columns."""
        return self.request("GET", f"/api/runs/{int(run_id)}/data",
                            params=_window_params("csv", t0_s, t1_s, max_points)).text

    def data_parquet(self, run_id: int, path: str | Path, t0_s: float | None = None, t1_s: float | None = None,
                     max_points: int | None = None) -> Path:
        """Write the run's ticks as a Parquet file at `path` (the metadata under `fibril` in its schema); returns it."""
        out = Path(path)
        params = _window_params("parquet", t0_s, t1_s, max_points)
        try:
            with self._http.stream("GET", f"/api/runs/{int(run_id)}/data", params=params) as r:
                if not r.is_success:
                    r.read()
                    _raise_for(r)
                with out.open("wb") as fh:
                    for piece in r.iter_bytes():
                        fh.write(piece)
        except httpx.TransportError as exc:
            raise ConsoleError(f"cannot reach the console at {self.url}: {exc}") from exc
        return out

    # -- the rig -----------------------------------------------------------------------------
    def estop(self) -> dict[str, Any]:
        """E-stop: the piezo holds where it is and a running run ends aborted (its ticks kept). The rig's answer."""
        return dict(self._post("/api/rig/estop"))

    def rearm(self) -> dict[str, Any]:
        """Re-arm an e-stopped or faulted rig (ConflictError while the cause persists)."""
        return dict(self._post("/api/rig/rearm"))

    # -- calibrations ------------------------------------------------------------------------
    def calibrations(self, rig_name: str | None = None) -> list[dict[str, Any]]:
        """The calibration records (newest calibration first), of one rig when `rig_name` is given."""
        return list(self._get("/api/calibrations", {"rig_name": rig_name} if rig_name else None))

    def calibration(self, calibration_id: int) -> dict[str, Any]:
        return dict(self._get(f"/api/calibrations/{int(calibration_id)}"))

    def add_calibration(self, record: BaseModel | Mapping[str, Any], select: bool = False) -> dict[str, Any]:
        """Store a calibration record (`hardware.Calibration` or its fields, SI), selected for its rig if `select`."""
        r = self.request("POST", "/api/calibrations", json=_dump(record), params={"select": "true"} if select else None)
        return dict(orjson.loads(r.content))

    def select_calibration(self, calibration_id: int) -> dict[str, Any]:
        """Make this record the one its rig's next runs use."""
        return dict(self._post(f"/api/calibrations/{int(calibration_id)}/select"))

    # -- queues ------------------------------------------------------------------------------
    def queue_body(self, sequence: SequenceFile, sample: SampleRef | None = None,
                   name: str | None = None) -> QueueCreate:
        """The POST /api/queue body of a sequence: its sample labels resolved to ids (NotFoundError if unknown)."""
        from .sequences import QueueCreate, QueueItemCreate

        ids: dict[str, int] = {}
        default = None if sample is None else self.sample_id(sample)
        items = []
        for i, item in enumerate(sequence.runs):
            if item.sample is not None:
                if item.sample not in ids:
                    found = self.find_sample(item.sample)
                    if found is None:
                        raise NotFoundError(f"runs[{i}].sample: no sample is labelled {item.sample!r}", 404)
                    ids[item.sample] = int(found["id"])
                sid = ids[item.sample]
            elif default is not None:
                sid = default
            else:
                raise ValueError(f"runs[{i}] names no sample and no default sample was given")
            items.append(QueueItemCreate(sample_id=sid, protocol=item.protocol, controller=item.controller,
                                         allow_ruptured=item.allow_ruptured))
        return QueueCreate(items=items, rest_s=sequence.rest_s, stop_on_failure=sequence.stop_on_failure, name=name)

    def start_queue(self, runs: SequenceFile | QueueCreate | Iterable[AnyProtocol], sample: SampleRef | None = None,
                    rest_s: float = 0.0, stop_on_failure: bool = True, name: str | None = None,
                    controller: ControllerSettings | None = None) -> dict[str, Any]:
        """Queue runs one after another: a SequenceFile, a ready QueueCreate, or protocols all on `sample`."""
        from controller import ControllerSettings

        from .sequences import QueueCreate, QueueItemCreate, SequenceFile

        if isinstance(runs, QueueCreate):
            body = runs
        elif isinstance(runs, SequenceFile):
            body = self.queue_body(runs, sample, name)
        else:
            if sample is None:
                raise ValueError("give the sample the protocols run on")
            sid = self.sample_id(sample)
            ctrl = controller or ControllerSettings()
            body = QueueCreate(items=[QueueItemCreate(sample_id=sid, protocol=p, controller=ctrl) for p in runs],
                               rest_s=rest_s, stop_on_failure=stop_on_failure, name=name)
        return self._post("/api/queue", body.model_dump(mode="json", exclude_none=True))

    def queues(self, status: str | None = None) -> list[dict[str, Any]]:
        """Queues, filtered by status."""
        return self._get("/api/queue", {"status": status})

    def queue(self, queue_id: int) -> dict[str, Any]:
        """One queue with its items (each with its run_id once started)."""
        return self._get(f"/api/queue/{int(queue_id)}")

    def pause_queue(self, queue_id: int) -> dict[str, Any]:
        """Start no further run (the running one goes on)."""
        return self._post(f"/api/queue/{int(queue_id)}/pause")

    def resume_queue(self, queue_id: int) -> dict[str, Any]:
        """Carry on with the next pending run."""
        return self._post(f"/api/queue/{int(queue_id)}/resume")

    def cancel_queue(self, queue_id: int) -> dict[str, Any]:
        """Cancel the runs not started yet."""
        return self._post(f"/api/queue/{int(queue_id)}/cancel")

    def wait_queue(self, queue_id: int, timeout_s: float | None = None, poll_s: float = 0.25,
                   on_change: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
        """Poll until the queue is completed, cancelled or failed and its last run has ended; `on_change` sees every new state."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        q = self.queue(queue_id)
        seen: Any = None
        while True:
            key = (q["status"], [(i["status"], i.get("run_id")) for i in q["items"]])
            if key != seen and on_change is not None:
                on_change(q)
            seen = key
            if queue_settled(q):
                return q
            if deadline is not None and time.monotonic() > deadline:
                raise WaitTimeout(f"queue {queue_id} is still {q['status']} after {timeout_s:g} s")
            time.sleep(poll_s)
            q = self.queue(queue_id)

    def queue_runs(self, queue: Mapping[str, Any] | int) -> list[dict[str, Any]]:
        """The runs a queue started, in queue order."""
        q = self.queue(queue) if isinstance(queue, int) else queue
        return [self.run(i["run_id"]) for i in sorted(q["items"], key=lambda i: i["position"]) if i.get("run_id")]

    # -- live stream -------------------------------------------------------------------------
    @property
    def ws_url(self) -> str:
        """The /ws/live address."""
        return self.url.replace("https://", "wss://", 1).replace("http://", "ws://", 1) + "/ws/live"

    def live(self, open_timeout_s: float = 10.0) -> LiveStream:
        """Open /ws/live; iterate the stream's frames as dicts (format in app/live.py)."""
        return LiveStream(self.ws_url, self.token, open_timeout_s)


class LiveStream:
    """A connection to /ws/live; `recv(timeout_s)` or iteration yields decoded frames."""

    def __init__(self, url: str, token: str | None, open_timeout_s: float) -> None:
        from websockets.exceptions import InvalidHandshake, InvalidURI
        from websockets.sync.client import connect

        headers = {"Authorization": f"Bearer {token}"} if token else None
        try:
            self._ws = connect(url, additional_headers=headers, open_timeout=open_timeout_s, max_size=None)
        except (OSError, InvalidHandshake, InvalidURI, TimeoutError) as exc:
            raise ConsoleError(f"cannot open the live stream {url}: {exc}") from exc

    def recv(self, timeout_s: float | None = None) -> dict[str, Any] | None:
        """The next frame, or None if none came within `timeout_s`; ConsoleError once the stream is closed."""
        from websockets.exceptions import ConnectionClosed

        try:
            msg = self._ws.recv(timeout=timeout_s)
        except TimeoutError:
            return None
        except ConnectionClosed as exc:
            reason = exc.rcvd.reason if exc.rcvd else ""
            raise ConsoleError(f"the live stream closed{': ' + reason if reason else ''}") from exc
        return orjson.loads(msg)

    def __iter__(self) -> Iterator[dict[str, Any]]:
        while True:
            msg = self.recv()
            if msg is not None:
                yield msg

    def close(self) -> None:
        """Close the connection."""
        self._ws.close()

    def __enter__(self) -> LiveStream:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()
