"""Live 3D rig view (viser): piezo stack, bending cantilever and the fibril coloured by its strain.

Scene units are µm (viser ignores moves below about 1e-8 scene units, so metres would freeze
the picture). The view runs its own thread that reads only the newest row of the ring buffer,
at most `rate_hz` (≤ 30) times a second, and never touches the loop thread. The cantilever's
deflection is sub-micrometre, so it is drawn exaggerated by `deflection_gain`, and the scene
says so.

Geometry (z up): the fibril hangs from the cantilever tip at x = 0 down to its glued end on the
substrate at the origin; its drawn length is L0·(1 + strain). The cantilever is clamped at
x = −`CANTILEVER_UM` on top of the piezo stack, and bends like a tip-loaded beam,
w(s) = δ·s²(3L − s)/(2L³), with δ = gain·f/K_c. The piezo stack's top is the clamp.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from .settings import is_loopback
from .loop import COL, Ring
from .units import NM_PER_UM, PCT_PER_FRACTION, UM_PER_M, UN_PER_N

if TYPE_CHECKING:
    import viser

log = logging.getLogger(__name__)

MAX_RATE_HZ = 30.0
CANTILEVER_UM = 60.0
"""Drawn cantilever length [µm] (schematic)."""
PIEZO_SIDE_UM = 24.0
FIBRIL_RADIUS_UM = 0.8
"""Drawn fibril radius [µm]; a real fibril (50–500 nm across) would be invisible at this scale."""
STRAIN_FULL_SCALE = 0.20
"""Strain drawn in the hottest colour (20 %)."""
SEGMENTS = 24
DEFAULT_LENGTH_UM = 50.0


@dataclass(frozen=True)
class Pose:
    """What one frame of the view shows (µm, µN, dimensionless strain)."""

    seq: int
    force_uN: float
    x_p_um: float
    strain: float
    deflection_um: float
    length_um: float


def strain_colour(strain: float) -> tuple[int, int, int]:
    """RGB for a strain: blue at 0, through green and yellow, red at ≥ STRAIN_FULL_SCALE (grey when compressed)."""
    if not np.isfinite(strain):
        return (128, 128, 128)
    if strain < 0:
        return (150, 150, 170)
    u = min(1.0, strain / STRAIN_FULL_SCALE)
    stops = ((0.0, (40, 90, 230)), (0.35, (30, 190, 120)), (0.7, (240, 200, 30)), (1.0, (220, 40, 30)))
    for (u0, c0), (u1, c1) in zip(stops, stops[1:]):
        if u <= u1:
            w = (u - u0) / (u1 - u0)
            return (int(c0[0] + w * (c1[0] - c0[0])), int(c0[1] + w * (c1[1] - c0[1])), int(c0[2] + w * (c1[2] - c0[2])))
    return stops[-1][1]


def cantilever_points(tip_z_um: float, deflection_um: float) -> NDArray[np.float32]:
    """Line segments (SEGMENTS, 2, 3) of the bent cantilever from the clamp (x = −L) to the tip (x = 0) [µm]."""
    s = np.linspace(0.0, CANTILEVER_UM, SEGMENTS + 1)
    lc = CANTILEVER_UM
    # Tip-loaded cantilever: the tip sits δ below the clamp; w(s) measured down from the clamp height.
    w = deflection_um * s**2 * (3 * lc - s) / (2 * lc**3)
    clamp_z = tip_z_um + deflection_um
    pts = np.stack([s - lc, np.zeros_like(s), clamp_z - w], axis=1)
    return np.stack([pts[:-1], pts[1:]], axis=1).astype(np.float32)


class RigView:
    """A viser server showing the rig live, fed from the ring buffer by its own thread."""

    def __init__(
        self,
        ring: Ring,
        host: str = "127.0.0.1",
        port: int = 8081,
        kc_n_per_m: float = 5.0,
        length_m: Callable[[], float | None] | None = None,
        rate_hz: float = MAX_RATE_HZ,
        deflection_gain: float = 20.0,
    ) -> None:
        if not 0 < rate_hz <= MAX_RATE_HZ:
            raise ValueError(f"rate_hz must be in (0, {MAX_RATE_HZ:g}]")
        self.ring = ring
        self.host = host
        self.port = port
        self.kc_n_per_m = kc_n_per_m
        self.length_m = length_m or (lambda: None)
        self.rate_hz = rate_hz
        self.deflection_gain = deflection_gain
        self.server: viser.ViserServer | None = None
        self.frames = 0
        """Frames drawn so far (scene updates sent)."""
        self.pose: Pose | None = None
        self._seen_head = -1
        self._length_um = DEFAULT_LENGTH_UM
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._h: dict[str, Any] = {}
        self._colour: tuple[int, int, int] | None = None
        self.skip_unwatched = True
        """Draw only while a browser (viser client) is connected."""

    # -- lifecycle -------------------------------------------------------------------------
    def start(self) -> None:
        """Start the viser server, build the scene and the update thread."""
        import viser

        self.server = viser.ViserServer(host=self.host, port=self.port, label="Fibril rig (live)", verbose=False)
        self.port = self.server.get_port()
        self._build(self.server)
        self._thread = threading.Thread(target=self._run, name="fibril-view3d", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the update thread and the viser server; safe to call twice."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        if self.server is not None:
            self.server.stop()
            self.server = None

    @property
    def url(self) -> str:
        """Where a browser on this machine finds the view."""
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        return f"http://{host}:{self.port}/"

    def info(self) -> dict[str, Any]:
        """For Console.state(): URL, port, whether it is reachable only from this machine."""
        return {"url": self.url, "port": self.port, "loopback_only": is_loopback(self.host),
                "deflection_gain": self.deflection_gain, "frames": self.frames}

    # -- drawing ---------------------------------------------------------------------------
    def _build(self, server: viser.ViserServer) -> None:
        scene = server.scene
        scene.set_up_direction("+z")
        server.gui.configure_theme(control_width="small", show_share_button=False)
        server.initial_camera.position = (35.0, -95.0, 50.0)
        server.initial_camera.look_at = (-28.0, 0.0, 26.0)
        server.initial_camera.near = 0.5
        server.initial_camera.far = 5000.0
        scene.add_box("/rig/substrate", color=(200, 200, 205), dimensions=(140.0, 70.0, 4.0), position=(-30.0, 0.0, -2.0))
        scene.add_icosphere("/rig/glue", radius=2.0, color=(230, 220, 160), position=(0.0, 0.0, 0.0))
        h = self._h
        h["piezo"] = scene.add_box("/rig/piezo", color=(90, 95, 110), dimensions=(PIEZO_SIDE_UM, PIEZO_SIDE_UM, 1.0),
                                   position=(-CANTILEVER_UM - PIEZO_SIDE_UM / 2 + 4.0, 0.0, 0.5))
        h["cantilever"] = scene.add_line_segments("/rig/cantilever", cantilever_points(DEFAULT_LENGTH_UM, 0.0),
                                                  colors=(180, 140, 60), thickness=2.0, thickness_units="world")
        h["bead"] = scene.add_icosphere("/rig/bead", radius=2.2, color=(60, 60, 60), position=(0.0, 0.0, DEFAULT_LENGTH_UM))
        h["fibril"] = scene.add_cylinder("/rig/fibril", radius=FIBRIL_RADIUS_UM, height=DEFAULT_LENGTH_UM,
                                         color=strain_colour(0.0), position=(0.0, 0.0, DEFAULT_LENGTH_UM / 2))
        h["label"] = scene.add_label("/rig/note", text="", position=(-CANTILEVER_UM, 0.0, -12.0), font_screen_scale=0.8)
        server.gui.add_markdown(
            f"**Scene in µm.** Cantilever deflection drawn **×{self.deflection_gain:g}** (exaggerated); "
            f"fibril radius not to scale. Fibril colour = strain: blue 0 % → green → yellow → red ≥ {STRAIN_FULL_SCALE * PCT_PER_FRACTION:g} %."
        )
        h["readout"] = server.gui.add_markdown("waiting for ticks")

    def read_pose(self) -> Pose | None:
        """The newest tick in the ring as a pose, or None before the first tick."""
        head = self.ring.head
        if head < 1:
            return None
        row = self.ring.rows(head - 1, head)
        if row.shape[0] != 1:
            return None
        r = row[0]
        f = float(r[COL["f_n"]])
        length = self.length_m()
        if length:
            self._length_um = length * UM_PER_M  # kept after the run ends: its last ticks are drawn at its own scale
        return Pose(seq=int(r[COL["seq"]]), force_uN=f * UN_PER_N, x_p_um=float(r[COL["x_p_m"]]) * UM_PER_M,
                    strain=float(r[COL["strain"]]), deflection_um=f / self.kc_n_per_m * UM_PER_M,
                    length_um=self._length_um)

    def update_once(self) -> bool:
        """Draw the newest tick if the ring moved since the last frame and someone watches; returns whether it drew."""
        head = self.ring.head
        if head == self._seen_head or self.server is None:
            return False
        if self.skip_unwatched and not self.server.get_clients():
            return False  # nobody watches: no work at all (a client that connects gets the newest tick next frame)
        self._seen_head = head
        pose = self.read_pose()
        if pose is None:
            return False
        self._draw(pose)
        self.pose = pose
        self.frames += 1
        return True

    def _draw(self, p: Pose) -> None:
        assert self.server is not None
        h = self._h
        strain = p.strain if np.isfinite(p.strain) else 0.0
        length = max(1.0, p.length_um * (1.0 + strain))
        drawn = p.deflection_um * self.deflection_gain if np.isfinite(p.deflection_um) else 0.0
        clamp_z = length + drawn
        piezo_h = max(1.0, clamp_z)
        with self.server.atomic():
            h["fibril"].height = length
            h["fibril"].position = (0.0, 0.0, length / 2)
            colour = strain_colour(p.strain)
            if colour != self._colour:
                h["fibril"].color = self._colour = colour
            h["bead"].position = (0.0, 0.0, length)
            h["cantilever"].points = cantilever_points(length, drawn)
            h["piezo"].dimensions = (PIEZO_SIDE_UM, PIEZO_SIDE_UM, piezo_h)
            h["piezo"].position = (-CANTILEVER_UM - PIEZO_SIDE_UM / 2 + 4.0, 0.0, clamp_z - piezo_h / 2 - 1.0)
            if self.frames % 6 == 0:  # text at 5 Hz is plenty to read
                text = (f"F = {p.force_uN:.4f} µN · strain = {strain * PCT_PER_FRACTION:.3f} % · x_p = {p.x_p_um:.3f} µm · "
                        f"deflection = {p.deflection_um * NM_PER_UM:.1f} nm (drawn ×{self.deflection_gain:g})")
                h["label"].text = text
                h["readout"].content = f"tick {p.seq}  \n{text}"

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        while not self._stop.wait(period):
            try:
                self.update_once()
            except Exception:  # noqa: BLE001 — a drawing fault must not end the view thread
                log.exception("3D view update failed")
