"""Exceptions with messages meant for the user: each names the file, parameter or
element at fault."""


class ConfigError(ValueError):
    """A parameter, robot description or configuration file is invalid."""


class WorldError(ValueError):
    """A world file (SDF or map image YAML) is malformed; the message names file and element."""


class MapFileError(ValueError):
    """A saved NDT map is malformed or incompatible; the message names the file."""


class TrajectoryError(ValueError):
    """A trajectory file (TUM) is malformed, or two trajectories cannot be compared; the
    message names the file and line."""


class LogFormatError(ValueError):
    """A recorded log or bag is truncated or corrupt; the message names the line or message."""


class InputRejected(ValueError):
    """An input (a message, a log line, a bag record) that is not used; ``reason`` is a
    short name it is counted under (``ndt2d_mapping.validation``)."""

    def __init__(self, reason, message: str):
        super().__init__(message)
        self.reason = getattr(reason, "value", reason)     # a Reason's name (ndt2d_mapping.reasons), as counted


class UntrustedFileError(ValueError):
    """A file that breaks a limit before it is parsed (size, nesting, aliases, tags,
    line length); the message names the file (and line)."""


class WriteRefused(ValueError):
    """An output that was not written, or would not replace the file already there: it
    did not load back, or is worse (e.g. an empty map over one with cells).  The
    message names the file; the target is left as it was."""
