"""Errors caused by user input; the CLI prints them as one line and exits with status 2."""
import errno
import re

__all__ = ["InputError", "RunError", "WriteDenied", "write_failure"]


class InputError(ValueError):
    """Bad user input (a file, a value, an option). ``str(err)`` is the single line to show."""


class RunError(RuntimeError):
    """A run that cannot go on (disk full, a lost worker, a cluster that did not start).

    ``str(err)`` is the single line to show: what failed and what was kept. The CLI exits
    with :attr:`status`.
    """

    #: the CLI's exit status
    status = 1


class WriteDenied(RunError):
    """The output folder refused a write during a run (its permissions, a read-only mount).

    The fix is the user's, as for a folder refused before the run starts, so the CLI exits
    with 2 as it does there; what was written stays.
    """

    status = 2


#: errno values of a folder that refuses writes, and of a full disk or quota
DENIED = (errno.EACCES, errno.EPERM, errno.EROFS)
NO_SPACE = (errno.ENOSPC, errno.EDQUOT)


def _errno(exc):
    """``exc.errno``, or the ``[Errno N]`` netCDF4 puts in a RuntimeError's text."""
    code = getattr(exc, "errno", None)
    if code is None:
        m = re.search(r"\[Errno (\d+)\]", str(exc))
        code = int(m.group(1)) if m else None
    return code


def write_failure(exc, what: str, kept: str, folder: str, then: str) -> RunError:
    """The one line for a failed write during a run, with the remedy that fits its cause.

    Parameters
    ----------
    exc : OSError or RuntimeError
        What the write raised.
    what : str
        What could not be written (``the checkpoint <path>``).
    kept : str
        What is kept (``2 finished chunk(s) kept in <folder>/chunks``).
    folder : str
        The folder that refused it (named in the permission remedy).
    then : str
        What to do once fixed (``rerun the same command to resume``).

    Returns
    -------
    RunError
        :class:`WriteDenied` (exit 2) for a refused write, else a RunError (exit 1).
    """
    text = str(exc).strip().splitlines()
    cause = getattr(exc, "strerror", None) or (text[0] if text else type(exc).__name__)
    code = _errno(exc)
    line = f"cannot write {what} ({cause}); {kept} — "
    if code in DENIED:
        return WriteDenied(f"{line}check that you may write to {folder} (its permissions, a "
                           f"read-only mount), then {then}")
    if code in NO_SPACE:
        return RunError(f"{line}free space and {then}")
    if code == errno.EFBIG:
        return RunError(f"{line}the file is larger than this process may write (ulimit -f) "
                        f"or the file system allows; raise the limit and {then}")
    return RunError(f"{line}{then}")
