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
