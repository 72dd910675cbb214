"""Exception tree of mrac-telemetry.

Every error the project raises on purpose derives from :class:`MracTelemetryError`,
and each also subclasses the built-in it refines (``ValueError``, ``TypeError``,
``KeyError``), so callers can catch either the project's class or the familiar one.
The CLI turns any of them into one message on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations


class MracTelemetryError(Exception):
    """Root of every error raised on purpose by mrac-telemetry."""


class ConfigError(MracTelemetryError, ValueError):
    """A configuration value breaks a rule; the message names field, rule and value."""


class ConfigTypeError(ConfigError, TypeError):
    """A configuration value has the wrong type."""


class UnknownConfigKeyError(ConfigError, KeyError):
    """A configuration key is not known (usually a misspelling)."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class ScenarioError(MracTelemetryError, ValueError):
    """A scenario name or scenario parameter is invalid."""


class LogFormatError(MracTelemetryError, ValueError):
    """A log file is malformed; the message names the file, the place and what was expected."""

    def __init__(self, message: str, *, path: str | None = None, offset: int | None = None):
        where = ""
        if path is not None:
            where = f"{path}"
            if offset is not None:
                where += f" at offset {offset}"
            where += ": "
        super().__init__(where + message)
        self.path = path
        self.offset = offset


class TelemetryError(MracTelemetryError, RuntimeError):
    """A telemetry sink failed."""


class OutputPathError(MracTelemetryError, ValueError):
    """An output path may not be written: it is an input's alias, a link, a folder, or holds an earlier run."""


class RunInterrupted(MracTelemetryError):
    """A run stopped early on SIGINT or SIGTERM after closing its files; ``exit_code`` is 128 + the signal."""

    def __init__(self, message: str, *, signal_number: int):
        super().__init__(message)
        self.signal_number = signal_number
        self.exit_code = 128 + signal_number
