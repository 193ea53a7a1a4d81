"""Exceptions shbake raises for bad input and unwritable output.

Both carry a one-line message that names the file and the problem; the command line prints it
on stderr and exits with status 2.
"""


class InputError(ValueError):
    """Bad input: the message names the file (or argument) and the problem, in one line."""


class OutputError(OSError):
    """An output cannot be written: the message names the path and the reason, in one line."""
