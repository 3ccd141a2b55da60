"""Exceptions raised by orbitsight; each message names the file and the problem."""


class OrbitsightError(Exception):
    """Base class: an error the user can act on (bad input, bad arguments)."""


class TemplateError(OrbitsightError):
    """A replacing-model template file or its parameters are invalid."""


class RecordingError(OrbitsightError):
    """A recording (rig.json, frames, telemetry) is missing, malformed or inconsistent."""


class CalibrationError(RecordingError):
    """rig.json describes an impossible camera or rig."""
