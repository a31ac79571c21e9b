"""Exceptions of the project: one root, FleetError, that the CLI maps to a one-line message."""


class FleetError(Exception):
    """Root of every error the project raises on purpose (exit code 1, no traceback)."""


class ConfigError(FleetError):
    """A scenario file or a parameter is wrong: names the file, the field and what was expected."""


class SchemaMismatch(FleetError):
    """A message on a key does not decode as the type that key carries."""


class ReplayDivergence(FleetError):
    """A replayed output differs from the recorded one."""
