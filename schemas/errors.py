"""Exceptions of the project: one root, FleetError, that the CLI maps to a one-line message."""


class FleetError(Exception):
    """Root of every error the project raises on purpose (exit code 1, no traceback)."""


class ConfigError(FleetError):
    """A scenario file or a parameter is wrong: names the file, the field and what was expected."""


class SchemaMismatch(FleetError):
    """A message on a key does not decode as the type that key carries."""


class ReplayDivergence(FleetError):
    """A replayed output differs from the recorded one."""


EXIT_OK = 0
"""The command did what was asked: the run succeeded, the logs are identical, nothing was lost."""
EXIT_ERROR = 1
"""An error: bad input, an unreadable or unwritable file, a process or a peer that failed."""
EXIT_USAGE = 2
"""The command line itself is wrong (argparse's own code)."""
EXIT_FAILED = 3
"""The command ran and the answer is no: the run failed (goal not reached or a collision), a
replay diverged, a log failed validation or lost messages in recovery."""
EXIT_INTERRUPTED = 130
"""Ctrl-C (SIGINT) or SIGTERM, at any point."""
EXIT_BROKEN_PIPE = 141
"""The reader of our output went away (``| head``): we stop quietly, as a shell's SIGPIPE would."""
