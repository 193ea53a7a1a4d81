"""The exceptions shbake raises, by kind.

=================  ==========================================================================
kind               meaning, and what the command line does with it
=================  ==========================================================================
``InputError``     bad input: a file (or argument) is unusable; the one-line message names it
                   and the problem.  Exit status 2.
``UsageError``     a bad option or argument value, or options that do not go together; the
                   message echoes the value and the allowed range.  Exit status 2.
``OutputError``    an output cannot be written; the message names the path and why.  Exit 2.
``InternalError``  a broken internal contract: a bug in shbake, never the user's input.  The
                   command line prints the traceback and asks for a bug report (exit 1).
=================  ==========================================================================

``InputError`` and ``UsageError`` are ``ValueError`` subclasses, so API callers may catch either
as a ``ValueError``.  Internal contract checks are ``assert`` statements (as pbrt's ``DCHECK``) or
``InternalError``; the command line treats every other exception as internal too.
"""


class InputError(ValueError):
    """Bad input: the message names the file (or argument) and the problem, in one line."""


class UsageError(ValueError):
    """A bad option value or combination: the message echoes it and the allowed values."""


class OutputError(OSError):
    """An output cannot be written: the message names the path and the reason, in one line."""


class InternalError(RuntimeError):
    """A broken internal contract (a bug in shbake): reported with a traceback, exit status 1."""


#: What the command line asks for when it meets an internal error.
BUG_REPORT = ("this is a bug in shbake, not a problem with your input: please report it with the "
              "traceback above and the command you ran")
