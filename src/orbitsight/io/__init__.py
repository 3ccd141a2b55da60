"""Recordings in (rig.json, frames, telemetry) and results out."""

from orbitsight.io.rig import Rig, default_rig, load_rig

__all__ = ["Rig", "default_rig", "load_rig"]
