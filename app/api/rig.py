"""/api/rig: the rig's state, e-stop and re-arm; /api/health."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from ..units import UM_PER_M, UN_PER_N
from .deps import ConsoleDep, ManagerDep
from .problems import responses
from .schemas import ConsoleStateRead, HealthRead, RigCommandRead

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
