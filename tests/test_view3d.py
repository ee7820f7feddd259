"""The live 3D rig view: its geometry, and its viser scene following a run, read as a browser would (viser's websocket protocol)."""

from __future__ import annotations

import threading
from array import array
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import msgspec
import numpy as np
import pytest
import viser
import zstandard
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from app.loop import COL, NCOL, Ring
from app.view3d import CANTILEVER_UM, STRAIN_FULL_SCALE, RigView, cantilever_points, strain_colour

from conftest import ServerProcess, start_server, wait_status


def test_cantilever_bends_like_a_tip_loaded_beam() -> None:
    """Clamp δ above the tip, flat at the clamp, and w(L/2) = 5δ/16 (w(s) = δ s²(3L − s)/(2L³))."""
    tip_z, delta = 30.0, 4.0
    seg = cantilever_points(tip_z, delta)
    pts = np.vstack([seg[:, 0], seg[-1:, 1]])
    assert pts[0, 0] == pytest.approx(-CANTILEVER_UM) and pts[-1, 0] == pytest.approx(0.0)
    assert pts[0, 2] == pytest.approx(tip_z + delta) and pts[-1, 2] == pytest.approx(tip_z)
    mid = np.interp(-CANTILEVER_UM / 2, pts[:, 0], pts[:, 2])
    assert mid == pytest.approx(tip_z + delta - 5 * delta / 16, abs=2e-3)
    drop_first = pts[0, 2] - pts[1, 2]
    assert drop_first < 0.01 * delta  # zero slope at the clamp
    assert np.all(np.diff(pts[:, 2]) <= 1e-6)  # monotone down to the tip


def test_strain_colour_runs_from_blue_to_red() -> None:
    cold, hot = strain_colour(0.0), strain_colour(STRAIN_FULL_SCALE)
    assert cold[2] > cold[0] and hot[0] > hot[2]
    assert strain_colour(10 * STRAIN_FULL_SCALE) == hot
    steps = [strain_colour(s) for s in np.linspace(0, 1, 5) * STRAIN_FULL_SCALE]
    assert len(set(steps)) == 5  # 0, 5, 10, 15, 20 % look different
    fine = np.array([strain_colour(s) for s in np.linspace(0, 1, 200) * STRAIN_FULL_SCALE], dtype=float)
    assert np.abs(np.diff(fine, axis=0)).max() <= 4  # continuous: no jumps between neighbouring strains
    assert strain_colour(-0.01) != cold  # compression is not drawn as "unstrained"


def _decode(frame: bytes) -> list[dict[str, Any]]:
    """Messages of one viser websocket frame: [u64 size][u64 compressed size][zstd msgpack][binary buffers]."""
    size = int.from_bytes(frame[:8], "little")
    compressed = int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16:16 + compressed], max_output_size=size)
    return msgspec.msgpack.decode(inner)["messages"]  # type: ignore[no-any-return]


CAMERA = msgspec.msgpack.encode({
    "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [35.0, -95.0, 50.0], "fov": 1.3,
    "near": 0.5, "far": 5000.0, "image_height": 480, "image_width": 640, "look_at": [-28.0, 0.0, 26.0],
    "up_direction": [0.0, 0.0, 1.0],
})


class ViserReader(threading.Thread):
    """Reads a viser server like its browser client does; keeps (arrival time, message)."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.url = url.replace("http://", "ws://")
        self.messages: list[tuple[float, dict[str, Any]]] = []
        self.stop = threading.Event()
        self.ready = threading.Event()

    def run(self) -> None:
        with connect(self.url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None, open_timeout=10) as ws:  # type: ignore[list-item]
            ws.send(CAMERA)  # a browser reports its camera first; viser counts it as a client from then on
            self.ready.set()
            while not self.stop.is_set():
                try:
                    frame = ws.recv(timeout=0.1)
                except TimeoutError:
                    continue
                except ConnectionClosed:
                    return
                now = time.monotonic()
                assert isinstance(frame, bytes)
                self.messages.extend((now, m) for m in _decode(frame))

    def updates(self, name: str, prop: str) -> list[tuple[float, Any]]:
        return [(t, m["updates"][prop]) for t, m in self.messages
                if m["type"] == "SceneNodeUpdateMessage" and m["name"] == name and prop in m["updates"]]


def _push(ring: Ring, k: int, force_n: float, strain: float) -> None:
    row = np.zeros(NCOL)
    row[COL["seq"]], row[COL["f_n"]], row[COL["strain"]], row[COL["x_p_m"]] = k, force_n, strain, 12e-6
    ring.data[(ring.head % ring.capacity) * NCOL:(ring.head % ring.capacity + 1) * NCOL] = array("d", row.tolist())
    ring.head += 1


def test_view_draws_only_while_watched_and_from_the_newest_tick() -> None:
    """No viser client: no drawing work at all; once a browser connects, the newest tick is drawn at ≤ 30 Hz."""
    ring = Ring(100)
    view = RigView(ring, port=0, length_m=lambda: 40e-6)
    view.start()
    try:
        for k in range(20):
            _push(ring, k, 0.2e-6, 0.01 * k)
            time.sleep(0.01)
        time.sleep(0.2)
        assert view.frames == 0
        reader = ViserReader(view.url)
        reader.start()
        assert reader.ready.wait(10)
        deadline = time.monotonic() + 5
        while view.frames == 0 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert view.frames >= 1 and view.pose is not None and view.pose.seq == 19
        time.sleep(0.3)
        reader.stop.set()
        reader.join(5)
        heights = [h for _, h in reader.updates("/rig/fibril", "height")]
        assert heights and heights[-1] == pytest.approx(40.0 * (1 + 0.19))
    finally:
        view.stop()
    view.stop()  # safe twice


@pytest.fixture
def view_server(tmp_path: Path) -> Iterator[ServerProcess]:
    # A long watchdog: on a loaded test machine a stall must not end the run this test watches.
    srv = start_server(tmp_path / "data", {"FIBRIL_WATCHDOG_S": "5", "FIBRIL_VISER_ENABLED": "true"})
    try:
        yield srv
    finally:
        srv.stop()


def test_viser_scene_exists_and_follows_a_run(view_server: ServerProcess) -> None:
    """The scene has the rig's parts; during a run the fibril and piezo move, at ≤ 30 Hz, and end where the stored ticks say."""
    with view_server.client() as c:
        _scene_follows_a_run(c)


def _scene_follows_a_run(c: httpx.Client) -> None:
    view = c.get("/api/rig").json()["view"]
    assert view is not None and view["loopback_only"] is True
    assert view["url"].startswith("http://127.0.0.1:")
    assert c.get(view["url"]).status_code == 200  # the viser page a browser (or the dashboard's iframe) loads

    reader = ViserReader(view["url"])
    reader.start()
    assert reader.ready.wait(10)
    time.sleep(0.5)
    created = {m["name"]: m["type"] for _, m in reader.messages if "props" in m and "name" in m}
    assert created.get("/rig/fibril") == "CylinderMessage"
    assert created.get("/rig/piezo") == "BoxMessage"
    assert created.get("/rig/cantilever") == "LineSegmentsMessage"
    assert "/rig/note" in created  # the note that says the deflection is exaggerated

    length_um = 20.0
    sid = c.post("/api/samples", json={"label": "view-test", "length_um": length_um}).json()["id"]
    t_start = time.monotonic()
    rid = c.post("/api/runs", json={"sample_id": sid, "protocol": {"kind": "step", "step_uN": 0.5, "step_at_s": 0.4,
                                                                    "duration_s": 1.5}}).json()["id"]
    run = wait_status(c, rid, {"completed", "aborted", "failed"})
    assert run["status"] == "completed", run.get("failure_reason")
    time.sleep(0.5)  # the view's next frame draws the run's last tick
    reader.stop.set()
    reader.join(5)
    t_end = time.monotonic()

    heights = [(t, h) for t, h in reader.updates("/rig/fibril", "height") if t >= t_start]
    assert len(heights) >= 10, "the scene did not follow the run"
    hs = np.array([h for _, h in heights])
    assert hs.max() - hs.min() > 0.5  # the step stretches the fibril visibly (µm scene units)
    assert len(heights) <= 30 * (t_end - t_start) + 5  # at most 30 updates a second
    assert len({tuple(c) for _, c in reader.updates("/rig/fibril", "color")}) >= 2  # strain colours it

    # The last frame shows the run's last stored tick: L0 (1 + strain), piezo top = fibril + gain · f/Kc.
    data = c.get(f"/api/runs/{rid}/data", params={"format": "json"}).json()["data"]
    strain, f_uN = data["strain"][-1], data["f_uN"][-1]
    kc = run["rig"]["kc_n_per_m"]
    drawn_length = length_um * (1 + strain)
    assert hs[-1] == pytest.approx(drawn_length, rel=1e-9)
    piezo = [d for _, d in reader.updates("/rig/piezo", "dimensions")][-1]
    deflection_um = f_uN * 1e-6 / kc * 1e6
    assert piezo[2] == pytest.approx(drawn_length + view["deflection_gain"] * deflection_um, rel=1e-6)
