"""/ws/live: the live stream (format in app/live.py)."""

from __future__ import annotations

import asyncio
import contextlib

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

router = APIRouter()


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
