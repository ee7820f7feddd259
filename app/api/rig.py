"""/api/rig: the rig's state, e-stop and re-arm; /api/health."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from ..units import UM_PER_M, UN_PER_N
from .deps import ConsoleDep, ManagerDep
from .problems import responses
from ..units import M_PER_UM, N_PER_UN
from .schemas import (
    ConsoleStateRead,
    HealthRead,
    JogCreate,
    ReturnCreate,
    RigCommandRead,
    RigOperationRead,
    TareCreate,
    UnloadCreate,
)

router = APIRouter(tags=["rig"])


@router.get("/api/health", response_model=HealthRead)
def health(console: ConsoleDep) -> dict[str, Any]:
    """Answers as soon as the server takes requests: "ok", or "fault" with the reason when the loop is gone or the rig faulted."""
    loop = console.loop
    alive = bool(loop and loop.is_alive())
    state = loop.state.value if loop is not None else None
    reason = console.manager.last_fault if console.manager is not None else None
    if not alive:
        status_, reason = "fault", reason or "the control loop is not running"
    elif state == "fault":
        status_ = "fault"
    else:
        status_, reason = "ok", None
    return {"status": status_, "loop_alive": alive, "rig": console.rig.backend, "rig_state": state, "reason": reason}


@router.get("/api/rig", response_model=ConsoleStateRead)
def rig_state(console: ConsoleDep) -> dict[str, Any]:
    """Rig state, the latest reading (µN, µm), the active run and its progress."""
    info = console.state()
    info["rig"]["limits"] = {
        "x_min_um": console.rig.limits.x_min_m * UM_PER_M, "x_max_um": console.rig.limits.x_max_m * UM_PER_M,
        "force_max_uN": console.rig.limits.force_max_n * UN_PER_N,
    }
    info["rig"]["period_s"] = console.rig.period_s
    info["rig"]["name"] = console.settings.rig_name
    return info


@router.post("/api/rig/estop", response_model=RigCommandRead)
def estop(manager: ManagerDep, console: ConsoleDep) -> dict[str, Any]:
    """Hold the piezo where it is at the next tick; a running run ends aborted. Re-arm to continue."""
    manager.estop()
    return {"accepted": True, **console.state()}


@router.post("/api/rig/rearm", response_model=RigCommandRead, responses=responses(409))
def rearm(manager: ManagerDep, console: ConsoleDep) -> dict[str, Any]:
    """Leave the e-stopped state."""
    manager.rearm()
    return {"accepted": True, **console.state()}


def _um(v: float | None) -> float | None:
    return None if v is None else v * M_PER_UM


@router.post("/api/rig/jog", response_model=RigOperationRead, status_code=202, responses=responses(409))
def jog(body: JogCreate, manager: ManagerDep, console: ConsoleDep) -> dict[str, Any]:
    """Move the piezo by dx_um or to to_um at a bounded speed (409 while a run or queue holds the rig)."""
    manager.jog(_um(body.dx_um), _um(body.to_um), _um(body.speed_um_per_s))
    return {"accepted": True, **console.state()}


@router.post("/api/rig/unload", response_model=RigOperationRead, status_code=202, responses=responses(409))
def unload(manager: ManagerDep, console: ConsoleDep, body: UnloadCreate | None = None) -> dict[str, Any]:
    """Bring the force to force_uN (0: unloaded) under force control at a bounded rate, then hold there."""
    body = body or UnloadCreate()
    manager.unload(body.force_uN * N_PER_UN, None if body.rate_uN_per_s is None else body.rate_uN_per_s * N_PER_UN)
    return {"accepted": True, **console.state()}


@router.post("/api/rig/return", response_model=RigOperationRead, status_code=202, responses=responses(409))
def return_(manager: ManagerDep, console: ConsoleDep, body: ReturnCreate | None = None) -> dict[str, Any]:
    """The piezo back to the sample's slack position or the last run's start position, at a bounded speed."""
    body = body or ReturnCreate()
    manager.return_to(body.to, _um(body.speed_um_per_s))
    return {"accepted": True, **console.state()}


@router.post("/api/rig/tare", response_model=RigOperationRead, status_code=202, responses=responses(409))
def tare(manager: ManagerDep, console: ConsoleDep, body: TareCreate | None = None) -> dict[str, Any]:
    """Zero the force reading: the mean of n_ticks readings at rest becomes the offset (refused if not at rest)."""
    body = body or TareCreate()
    manager.tare(body.n_ticks)
    return {"accepted": True, **console.state()}
