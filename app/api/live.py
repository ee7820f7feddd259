"""/ws/live: the live stream (format in app/live.py), and the tick columns its frames and exports carry."""

from __future__ import annotations

import asyncio
import contextlib

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from pydantic import BaseModel, Field

from ..loop import column_table

router = APIRouter()


class TickColumn(BaseModel):
    """One column of the tick record where it leaves the console (live frames, CSV and NPZ exports)."""

    name: str = Field(description="display name, its unit as the suffix (f_uN)")
    si_column: str = Field(description="the column inside the console, SI (f_n)")
    scale_from_si: float = Field(description="display value = SI value × this")
    unit: str = Field(description="display unit; empty for counts and strain (a fraction)")


@router.get("/api/ticks/columns", response_model=list[TickColumn], tags=["runs"])
def tick_columns() -> list[dict[str, object]]:
    """The tick columns, in the order of the CSV export and of a live frame (which omits seq)."""
    return column_table()


@router.websocket("/ws/live")
async def live(ws: WebSocket) -> None:
    console = ws.app.state.console
    await ws.accept()
    client = console.hub.add_client()

    async def sender() -> None:
        while True:
            await ws.send_text(await client.queue.get())

    send_task = asyncio.create_task(sender())
    try:
        # Reading keeps the disconnect visible; clients send nothing we act on.
        while True:
            recv = asyncio.create_task(ws.receive())
            done, _ = await asyncio.wait({recv, send_task}, return_when=asyncio.FIRST_COMPLETED)
            if send_task in done:
                recv.cancel()
                break
            msg = recv.result()
            if msg["type"] == "websocket.disconnect":
                break
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        console.hub.remove_client(client)
        send_task.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await send_task
