"""A PI controller in its own servo, its target driven by a DAQ's analog output; GCS supervises off the real-time path."""

from .rig import PiDaqRig, PiDaqSettings

__all__ = ["PiDaqRig", "PiDaqSettings"]
