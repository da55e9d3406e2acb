"""Error types with messages that name the problem (file, column, row, field)."""

from __future__ import annotations


class JexoError(Exception):
    """Base class: anything jexo raises on bad input. The CLI prints it without traceback."""


class LogFormatError(JexoError, ValueError):
    """A log file (CSV or sidecar) is malformed; the message names file, column and row."""


class CheckpointError(JexoError):
    """A controller artefact is corrupt, incompatible or does not match its config."""


class ConfigError(JexoError, ValueError):
    """A configuration or command is invalid."""


class DistributedError(JexoError, RuntimeError):
    """The processes of a distributed run could not join (the message names the coordinator)."""
