"""Rig backend on a PI digital piezo controller (GCS 2 over TCP/IP, RS-232 or USB, through `pipython`)."""

from .rig import GcsRig
from .settings import GcsSettings

__all__ = ["GcsRig", "GcsSettings"]
