"""Query filters shared by the list endpoints, each written once: the sample filters, and the kinds
and states a run or queue can be in (enums, so a wrong value is answered with the allowed ones)."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Annotated, Any

from fastapi import Query
from pydantic import AfterValidator
from sqlalchemy import func

from ..storage.models import Sample
from ..text import single_line
from ..units import M_PER_NM


class RunKind(str, Enum):
    """The kinds of test a run can be (its protocol's kind)."""

    STEP = "step"
    CREEP = "creep"
    DMA = "dma"
    RAMP = "ramp"
    RELAXATION = "relaxation"
    CYCLIC = "cyclic"


@dataclass(frozen=True)
class SampleFilter:
    """Samples whose label contains `label`, of this species and tissue, with a diameter in range (display units)."""

    label: str | None = None
    species: str | None = None
    tissue: str | None = None
    diameter_min_nm: float | None = None
    diameter_max_nm: float | None = None

    def apply(self, q: Any) -> Any:
        """`q` (a select over Sample, or joined with it) narrowed to the samples this filter admits."""
        if self.label:
            q = q.where(func.lower(Sample.label).contains(self.label.lower(), autoescape=True))
        if self.species:
            q = q.where(func.lower(Sample.species) == self.species.lower())
        if self.tissue:
            q = q.where(func.lower(Sample.tissue) == self.tissue.lower())
        if self.diameter_min_nm is not None:
            q = q.where(Sample.diameter_m >= self.diameter_min_nm * M_PER_NM)
        if self.diameter_max_nm is not None:
            q = q.where(Sample.diameter_m <= self.diameter_max_nm * M_PER_NM)
        return q


_Text = Annotated[str | None, Query(max_length=200), AfterValidator(single_line)]
_Nm = Annotated[float | None, Query(ge=0, le=1e6, allow_inf_nan=False)]


def sample_filter(
    label: Annotated[str | None, Query(max_length=200, description="sample label contains (case-insensitive)"),
                     AfterValidator(single_line)] = None,
    species: Annotated[str | None, Query(max_length=200, description="species, exactly (case-insensitive)"),
                       AfterValidator(single_line)] = None,
    tissue: Annotated[str | None, Query(max_length=200, description="tissue, exactly (case-insensitive)"),
                      AfterValidator(single_line)] = None,
    diameter_min_nm: Annotated[_Nm, Query(description="smallest diameter [nm]")] = None,
    diameter_max_nm: Annotated[_Nm, Query(description="largest diameter [nm]")] = None,
) -> SampleFilter:
    """The sample filters of a request's query (a FastAPI dependency)."""
    return SampleFilter(label, species, tissue, diameter_min_nm, diameter_max_nm)
