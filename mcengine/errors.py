"""Errors caused by user input; the CLI prints them as one line and exits with status 2."""

__all__ = ["InputError"]


class InputError(ValueError):
    """Bad user input (a file, a value, an option). ``str(err)`` is the single line to show."""
