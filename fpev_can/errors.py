"""Exceptions that reach the user as a clear message and exit code 2."""


class FpevError(Exception):
    """Base class: bad input that the user must fix (config, DBC, log, arguments)."""


class ConfigError(FpevError):
    """A configuration file or value is wrong; the message names the file and the key."""


class DbcError(FpevError):
    """The DBC lacks a message or signal the service needs, or disagrees with the config."""


class LogFormatError(FpevError):
    """A log file cannot be read at all (as opposed to single bad lines, which are counted)."""
