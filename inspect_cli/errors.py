"""One exception hierarchy for the whole tool.

Library code raises these; only the CLI turns them into a one-line message and exit code 1.
Each subclass also inherits the matching built-in so callers can catch either.
"""


class InspectError(Exception):
    """Root of every error a user can fix (bad input, bad parameter, a capture that cannot work)."""


class InputDataError(InspectError, ValueError):
    """A file is missing, unreadable, of the wrong format or holds values that cannot be used."""


class ParameterError(InspectError, ValueError):
    """A command-line option or config value is out of range or inconsistent.

    ``parameter`` names the config field or argument at fault (None: none in particular), so that a
    command can name its own flag for it; library messages name parameters, never flags.
    """

    def __init__(self, message: str = "", parameter: str | None = None) -> None:
        super().__init__(message)
        self.parameter = parameter


class SchemaError(InputDataError):
    """A YAML/XML document does not follow the documented schema (docs/formats.md)."""


class CalibrationError(InspectError, RuntimeError):
    """A calibration cannot be solved from the given captures (too few views, degenerate poses)."""


class ConvergenceError(InspectError, RuntimeError):
    """An optimisation did not converge or produced an unusable result."""


class DegenerateCaptureError(InputDataError):
    """A capture is too short, too textureless or too poorly spread to solve the problem."""


class UnreadableImageError(InputDataError):
    """An image file exists but cannot be decoded (truncated, corrupt): a survey skips such a frame."""


class RigError(InputDataError):
    """The rig lacks sensors a stage needs (the message names the rig file and the sensors it needs)."""


class ControlPointError(InputDataError):
    """Control points that cannot adjust the placement: unreadable, too few or off the survey, along a
    line, or disagreeing beyond their sigmas (inspect_cli/control.py)."""
