"""Run sequences: an ordered list of protocols (with their controllers) run one after the other.

The same models validate a sequence file on the operator's disk (`fibril run`), the body of
`POST /api/queue`, and the JSON Schema editors check files against (`fibril schema sequence`).
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, StrictBool

from controller import ControllerSettings

from .protocols import Protocol
from .text import FreeText, Line

_ID_MAX = 2**31 - 1  # ids are 32-bit integers on PostgreSQL


class SequenceItem(BaseModel):
    """One run of a sequence."""

    model_config = ConfigDict(extra="forbid")

    protocol: Protocol
    controller: ControllerSettings = ControllerSettings()
    sample: Line | None = Field(None, min_length=1, max_length=200,
                               description="label of the sample for this run (default: the sequence's sample)")
    note: FreeText | None = Field(None, max_length=2000, description="free text kept with the run")
    allow_ruptured: StrictBool = Field(False, description="run even if the sample is marked ruptured by then")


class SequenceFile(BaseModel):
    """A sequence as written in a file: runs in order, the rest between them, what to do on a failure."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    runs: list[SequenceItem] = Field(min_length=1, max_length=1000)
    rest_s: float = Field(0.0, ge=0, le=24 * 3600, strict=True, description="rest at zero command between runs [s]")
    stop_on_failure: StrictBool = Field(True, description="stop the queue when a run ends other than completed")


class QueueItemCreate(BaseModel):
    """One run of a queue, by sample id."""

    model_config = ConfigDict(extra="forbid")

    sample_id: int = Field(ge=1, le=_ID_MAX, strict=True)
    protocol: Protocol | None = None
    protocol_id: int | None = Field(None, ge=1, le=_ID_MAX, strict=True)
    controller: ControllerSettings = ControllerSettings()
    allow_ruptured: StrictBool = Field(False, description="start it even if its sample is marked ruptured (when the queue "
                                 "is created or by the time the item starts)")


class QueueCreate(BaseModel):
    """Body of POST /api/queue."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    items: list[QueueItemCreate] = Field(min_length=1, max_length=1000)
    rest_s: float = Field(0.0, ge=0, le=24 * 3600, strict=True, description="rest between runs [s]")
    stop_on_failure: StrictBool = True
    name: Line | None = Field(None, max_length=200)
