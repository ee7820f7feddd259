"""Text fields clients send: any Unicode, no control characters (PostgreSQL cannot even store NUL)."""

from __future__ import annotations

import unicodedata
from typing import Annotated

from pydantic import AfterValidator


def _no_controls(v: str, allowed: str = "") -> str:
    for ch in v:
        if ch not in allowed and unicodedata.category(ch) == "Cc":
            raise ValueError(f"must not contain control characters (found U+{ord(ch):04X})")
    return v


def single_line(v: str) -> str:
    """A name or label: any Unicode text without control characters, not blank."""
    _no_controls(v)
    if not v.strip():
        raise ValueError("must not be blank")
    return v


def free_text(v: str) -> str:
    """Notes: any Unicode text; tabs and line breaks are kept, other control characters refused."""
    return _no_controls(v, "\t\n\r")


Line = Annotated[str, AfterValidator(single_line)]
FreeText = Annotated[str, AfterValidator(free_text)]
