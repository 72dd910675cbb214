"""Exception tree of mrac-telemetry.

Every error the project raises on purpose derives from :class:`MracTelemetryError`,
and each also subclasses the built-in it refines (``ValueError``, ``TypeError``,
``KeyError``, ``RuntimeError``), so callers can catch either the project's class or the familiar one.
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


class SweepSpecError(ConfigError):
    """A sweep grid file is malformed."""


class UnknownNameError(MracTelemetryError, KeyError):
    """A name looked up in one of the project's fixed tables (schemas, margin keys) is not in it.

    ``args[0]`` is the name, as with a plain ``KeyError``.
    """


class ArgumentError(MracTelemetryError, ValueError):
    """A library function was called with a value it cannot work with (the message says which and why)."""


class AuditUsageError(MracTelemetryError, ValueError):
    """The audit command was given arguments it cannot work with (the message says which)."""


class SerializationError(MracTelemetryError, TypeError):
    """A value has no form in the output format (TOML, JSON); ``json``'s ``default`` hook expects a TypeError."""


class SchemaError(MracTelemetryError, TypeError):
    """A record layout has a field the wire format or the word-wise comparison cannot express."""


class MalformedDataError(MracTelemetryError, ValueError):
    """Bytes that do not parse as their format.

    Raised by the low-level decoders, which do not know the file; the readers catch it and
    report a :class:`LogFormatError` naming the file and the offset.
    """


class RecordError(MalformedDataError):
    """An MCAP record whose body does not parse as its opcode's fields."""


class ChunkError(MalformedDataError):
    """An MCAP chunk that cannot be decompressed or fails its checksum."""


class WireFormatError(MalformedDataError):
    """A protobuf message or an RRF2 (Rerun) stream that breaks its wire format."""


class SeedCsvFieldError(MalformedDataError):
    """A field of the seed lesson's CSV log that is not a number, or a header line that is not CSV."""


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
