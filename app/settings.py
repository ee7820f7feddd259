"""The console's settings: one class, read from `FIBRIL_*` environment variables, reached through `get_settings()`."""

from __future__ import annotations

import ipaddress
import os
import re
from functools import lru_cache
from pathlib import Path
from typing import Literal

from pydantic import AliasChoices, Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class SettingsError(ValueError):
    """Settings that are missing or unsafe; the console refuses to start."""


def is_loopback(host: str) -> bool:
    """True for localhost and loopback addresses."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


_HOST_NAME = re.compile(r"[a-z0-9]([a-z0-9_-]*[a-z0-9])?(\.[a-z0-9]([a-z0-9_-]*[a-z0-9])?)*")


def split_host(value: str) -> tuple[str, int | None] | None:
    """(name, port) of a Host header or an allowed-host entry, the name in lower case (an IPv6 address in brackets,
    `[::1]`); port None when none is given; None for anything else (a scheme, a path, a wildcard, a bad port)."""
    value = value.strip().lower()
    if value.startswith("["):
        name, sep, rest = value.partition("]")
        name += sep
        try:
            ipaddress.IPv6Address(name[1:-1])
        except ValueError:
            return None
    else:
        name, sep, port = value.partition(":")
        rest = sep + port
        if not _HOST_NAME.fullmatch(name):
            return None
    if not rest:
        return name, None
    port_text = rest[1:]
    if rest[0] != ":" or not port_text.isdigit() or len(port_text) > 5 or int(port_text) > 65535:
        return None
    return name, int(port_text)


def host_name(address: str) -> str:
    """An address as a Host header names it: an IPv6 address in brackets."""
    try:
        if isinstance(ipaddress.ip_address(address), ipaddress.IPv6Address):
            return f"[{address.lower()}]"
    except ValueError:
        pass
    return address.lower()


class Settings(BaseSettings):
    """Console settings (SI units)."""

    model_config = SettingsConfigDict(env_prefix="FIBRIL_", extra="ignore")

    host: str = Field("127.0.0.1", description="address the HTTP server binds")
    port: int = Field(8000, ge=0, le=65535, description="HTTP port (0 = any free port)")
    data_dir: Path = Field(Path("fibril-data"), description="directory for the SQLite database and exports")
    database_url: str | None = Field(
        None, validation_alias=AliasChoices("FIBRIL_DATABASE_URL", "database_url"),
        description="SQLAlchemy URL (FIBRIL_DATABASE_URL or DATABASE_URL; postgresql:// uses psycopg 3); default a SQLite file in data_dir",
    )
    rig_backend: Literal["sim", "gcs", "daq", "pi_daq"] = Field(
        "sim", description="rig backend: sim (the twin), gcs (a PI controller over GCS), daq (a piezo amplifier on a "
        "DAQ card), pi_daq (a PI controller in its own servo, its target on a DAQ's analog output)")
    rig_name: str = Field("twin", min_length=1, max_length=100,
                          description="name of this rig; its selected calibration record is used for every run")
    rig_settings_file: Path | None = Field(None, description="JSON file with the gcs, daq or pi_daq backend's connection settings")
    loop_period_s: float = Field(1e-3, ge=2e-4, le=0.1, description="control loop period [s]")
    api_token: str | None = Field(None, min_length=8, description="bearer token required for mutating requests and websockets")
    protect_reads: bool | None = Field(
        None, description="require the token for GET /api/* too (default: only when bound off loopback)"
    )
    allowed_hosts: list[str] = Field(
        default_factory=list,
        description="further names (a Host header's host or host:port) the console answers to, besides the loopback "
                    "names and its own host on its port; every other Host is refused (DNS rebinding)",
    )
    allowed_origins: list[str] = Field(
        default_factory=list,
        description="other browser origins (scheme://host:port) allowed to call the API (CORS); the origins of the allowed "
                    "hosts always are",
    )
    max_body_bytes: int = Field(1 << 20, ge=1024, le=64 << 20, description="largest request body accepted [bytes]")
    http_request_timeout_s: float = Field(
        10.0, ge=0.5, le=300, description="a connection must deliver a whole request (headers and body) this soon after "
                                          "it opens or after its previous response, or it is closed [s]")
    http_keep_alive_s: int = Field(5, ge=1, le=300, description="an idle keep-alive connection is closed after this long [s]")
    http_max_header_bytes: int = Field(16384, ge=4096, le=1 << 20, description="most bytes of a request line and "
                                       "headers buffered while they arrive (400 beyond it) [bytes]")
    ws_frame_hz: float = Field(25.0, ge=1, le=100, description="live websocket frames per second")
    ws_client_queue: int = Field(64, ge=2, le=10_000, description="frames buffered per websocket client before it is skipped")
    writer_interval_s: float = Field(0.1, gt=0, le=0.2, description="how often ticks are flushed to the database [s]")
    db_busy_timeout_s: float = Field(
        30.0, ge=0.05, le=600, description="how long one SQLite write waits for a lock another program holds [s]; "
        "after it the recorder keeps the run's events and ticks and tries again every writer interval")
    ring_seconds: float = Field(120.0, ge=10, le=3600, description="ring buffer length [s of ticks]")
    loop_process: bool = Field(True, description="run the control loop in a process of its own (no GIL shared with "
                                                 "the console's other threads); false keeps it a thread of the console")
    realtime_priority: bool = Field(True, description="ask for SCHED_FIFO for the loop thread")
    loop_priority: int = Field(80, ge=2, le=98, description="SCHED_FIFO priority of the loop thread (above "
                                                        "console_priority); see docs/realtime-loop.md")
    loop_cpu: int | Literal["auto", "none"] = Field(
        "auto", description="CPU of the loop's process, the console's other threads keeping to the others: a CPU number, "
                            "'auto' (the last CPU the console may use, when it may use two or more) or 'none'")
    loop_spin_us: float | None = Field(None, ge=0, le=1000, description="spin this long before each deadline instead of "
                                       "sleeping [µs]; unset: 60 (see app/loop/thread.py SPIN_NS)")
    console_priority: int = Field(5, ge=0, le=98, description="SCHED_FIFO priority of the console's other threads, below "
                                                        "the loop's (0 = ordinary scheduling); see app/loop/priority.py")
    viser_enabled: bool = Field(True, description="serve the live 3D rig view")
    viser_host: str = Field("127.0.0.1", description="address the 3D view binds")
    viser_port: int = Field(8081, ge=0, le=65535, description="port of the 3D view (0 = any free port)")
    twin_seed: int = Field(0, ge=0, description="noise seed of the simulated twin")
    twin_time_scale: float = Field(
        1.0, ge=1.0, le=100.0, allow_inf_nan=False,
        description="run the twin on a virtual clock this many times faster than real time (1 = real time): the "
                    "console's whole path (loop, ring, recorder, database, live hub) at that pace, for long test runs; "
                    "the twin only (refused with a real rig)")
    twin_model: Literal["paper", "realistic"] = Field(
        "realistic", description="fibril of the twin: the nonlinear viscoelastic one with rupture (built from each run's "
                                 "sample diameter and length), or the paper's linear model for reproducing the paper (its "
                                 "tan δ ≈ 1 and 25 % plastic strain in 30 s are no plausible material)")
    strain_limit_pct: float = Field(60.0, gt=0, le=500, description="strain limit of every run [%] (a protocol may tighten it)")
    admission_overshoot_pct: float | None = Field(
        10.0, gt=0, le=1000, description="a run whose controller is predicted to overshoot a step by more than this [% of "
                                         "the step] on its sample is refused (None: refuse only a predicted instability)")
    admission_modulus_mpa: tuple[float, float] = Field(
        (30.0, 3000.0), description="Young's modulus range [MPa] a fibril may show, over which admission predicts the "
                                    "step and from whose top `auto` takes its prior")
    watchdog_s: float = Field(0.02, ge=0.002, le=5, description="a loop stalled this long during a run fails it and stops the rig [s]")
    slew_max_um_per_s: float = Field(2000.0, gt=0, le=1e6, description="largest piezo command rate [µm/s]")
    retract_um_per_s: float = Field(2.0, gt=0, le=1000, description="piezo speed of the 'retract' safe state [µm/s]")
    stuck_ticks: int = Field(500, ge=0, le=1_000_000, description="identical readings in a row that count as a stuck sensor (0 = off)")

    @field_validator("allowed_hosts")
    @classmethod
    def _explicit_hosts(cls, v: list[str]) -> list[str]:
        for host in v:
            if split_host(host) is None:
                raise ValueError(f"allowed host {host!r} must be a name or address, optionally with :port "
                                 "(IPv6 in brackets; no scheme, no path, no wildcard)")
        return v

    @field_validator("allowed_origins")
    @classmethod
    def _explicit_origins(cls, v: list[str]) -> list[str]:
        for origin in v:
            if not re.fullmatch(r"https?://[^/\s*]+", origin):
                raise ValueError(f"allowed origin {origin!r} must be scheme://host[:port] (no wildcard, no path)")
        return v

    def resolved_loop_cpu(self) -> int | None:
        """The CPU the loop's process is pinned to, None for no pinning."""
        allowed = sorted(os.sched_getaffinity(0))
        if self.loop_cpu == "none" or not self.loop_process:
            return None
        if self.loop_cpu == "auto":
            return allowed[-1] if len(allowed) >= 2 else None
        return self.loop_cpu

    @model_validator(mode="after")
    def _loop_cpu_available(self) -> Settings:
        allowed = sorted(os.sched_getaffinity(0))
        if isinstance(self.loop_cpu, int) and (self.loop_cpu not in allowed or len(allowed) < 2):
            raise ValueError(f"loop_cpu {self.loop_cpu}: the console may use CPUs {allowed}; the loop needs one of them and "
                             "the console at least one other (or set 'auto' or 'none')")
        return self

    @property
    def loop_spin_ns(self) -> int | None:
        """loop_spin_us in ns (None: the loop chooses by its priority)."""
        return None if self.loop_spin_us is None else int(round(self.loop_spin_us * 1000))

    @field_validator("admission_overshoot_pct", mode="before")
    @classmethod
    def _no_overshoot_limit(cls, v: object) -> object:
        # The environment has no None: an empty value, "null" or "none" turns the overshoot limit off.
        if isinstance(v, str) and v.strip().lower() in ("", "null", "none"):
            return None
        return v

    @model_validator(mode="after")
    def _modulus_range(self) -> Settings:
        lo, hi = self.admission_modulus_mpa
        if not 0 < lo <= hi <= 1e6:
            raise ValueError(f"admission_modulus_mpa ({lo:g}, {hi:g}): give 0 < low ≤ high ≤ 1e6 MPa")
        return self

    @model_validator(mode="after")
    def _time_scale_only_with_the_twin(self) -> Settings:
        if self.twin_time_scale != 1.0 and self.rig_backend != "sim":
            raise ValueError(f"twin_time_scale {self.twin_time_scale:g}: only the twin (rig_backend 'sim') runs faster than "
                             f"real time; a {self.rig_backend} rig runs in real time (unset FIBRIL_TWIN_TIME_SCALE or set it to 1)")
        return self

    @model_validator(mode="after")
    def _loop_above_the_rest(self) -> Settings:
        if self.console_priority >= self.loop_priority:
            raise ValueError(f"console_priority ({self.console_priority}) must stay below loop_priority "
                             f"({self.loop_priority}): the loop must preempt the console's other threads")
        return self

    @model_validator(mode="after")
    def _safe_bind(self) -> Settings:
        if not is_loopback(self.host) and not self.api_token:
            raise SettingsError(
                f"refusing to bind {self.host}: a non-loopback address needs FIBRIL_API_TOKEN set "
                "(at least 8 characters), or bind 127.0.0.1"
            )
        if self.viser_enabled and not is_loopback(self.viser_host):
            # The 3D view is viser's own server: it checks neither the API token nor the browser's origin.
            raise SettingsError(
                f"refusing to serve the 3D view on {self.viser_host}: the 3D view checks neither FIBRIL_API_TOKEN nor "
                "the browser's origin, so it serves loopback only; keep FIBRIL_VISER_HOST=127.0.0.1 (reach it from "
                "another machine through an SSH tunnel) or set FIBRIL_VISER_ENABLED=false"
            )
        return self

    @property
    def reads_need_token(self) -> bool:
        """True when GET /api/* needs the token as well as mutating requests and websockets."""
        if not self.api_token:
            return False
        return self.protect_reads if self.protect_reads is not None else not is_loopback(self.host)

    @property
    def resolved_database_url(self) -> str:
        """The database URL in force."""
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'fibril.sqlite').resolve()}"


@lru_cache
def get_settings() -> Settings:
    """Settings from the environment (cached)."""
    return Settings()
