"""Errors caused by user input; the CLI prints them as one line and exits with status 2."""

__all__ = ["InputError", "RunError"]


class InputError(ValueError):
    """Bad user input (a file, a value, an option). ``str(err)`` is the single line to show."""


class RunError(RuntimeError):
    """A run that cannot go on (disk full, a lost worker, a cluster that did not start).

    ``str(err)`` is the single line to show: what failed and what was kept. The CLI exits
    with status 1.
    """
