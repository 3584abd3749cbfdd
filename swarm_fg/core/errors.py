"""The one exception family raised by swarm_fg library code.

The CLI turns every :class:`SwarmFGError` into a single line on stderr and a non-zero exit
code; anything else escaping is a bug.
"""

__all__ = [
    "SwarmFGError",
    "InputError",
    "LogFormatError",
    "ConfigError",
    "CalibrationError",
    "EstimationError",
    "UnderDeterminedError",
    "ProtocolError",
]


class SwarmFGError(Exception):
    """Base class: a problem a user can understand and act on (message says what and where)."""

    exit_code = 1


class InputError(SwarmFGError):
    """Bad user input: a missing file, a value out of range, an unknown name."""

    exit_code = 2


class LogFormatError(SwarmFGError):
    """A log file that is not MCAP, is damaged beyond recovery, or has unknown schemas."""

    exit_code = 3


class ConfigError(SwarmFGError):
    """A configuration or calibration file that cannot be parsed or has invalid values."""

    exit_code = 2


class CalibrationError(SwarmFGError):
    """A calibration fit that cannot be made from the data given (too few points, all saturated...)."""

    exit_code = 4


class EstimationError(SwarmFGError):
    """An estimator could not produce an answer (e.g. the optimizer failed)."""

    exit_code = 5


class UnderDeterminedError(EstimationError):
    """The measurements do not determine the configuration; ``robots`` names the free ones."""

    def __init__(self, message: str, robots: tuple[int, ...] = ()) -> None:
        super().__init__(message)
        self.robots = tuple(robots)


class ProtocolError(SwarmFGError):
    """An invalid command or frame the user asked to encode (decoders never raise on input bytes)."""

    exit_code = 2
