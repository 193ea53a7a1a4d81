"""SIGINT/SIGTERM for the command line: deferred while C extensions load, an unwinding
``KeyboardInterrupt`` while a command works (atomic outputs then remove their temporary
files), and ignored again once the command's outputs are committed.

States: ``deferred`` (start-up: remember the signal only; raising inside a C extension's
initialization crashed the process here, SIGSEGV), ``live`` (raise KeyboardInterrupt), and
``committed`` (the outputs are in place: a signal no longer changes the outcome; a SIGINT
that came after the last rename once turned a complete bake into exit -2 here).
"""

from __future__ import annotations

import signal


class Interrupts:
    """The process's interrupt state (one per command-line invocation)."""

    def __init__(self):
        self.interrupted = False
        self.deferred = True
        self.committed = False

    def handler(self, signum, frame):
        self.interrupted = True
        if not self.deferred:
            raise KeyboardInterrupt

    def install(self) -> "Interrupts":
        """Catch SIGINT and SIGTERM (deferred until :meth:`go_live`)."""
        signal.signal(signal.SIGINT, self.handler)
        signal.signal(signal.SIGTERM, self.handler)
        return self

    def go_live(self) -> None:
        """Extensions are loaded: from now on a signal unwinds (a pending one at once)."""
        self.deferred = False
        if self.interrupted:
            raise KeyboardInterrupt

    def commit(self) -> None:
        """The command's outputs are in place: signals are only remembered again."""
        self.deferred = True
        self.committed = True


#: The state of the running command line (reset by :func:`start`).
current = Interrupts()


def start() -> Interrupts:
    """A fresh state with the handlers installed (the command line's first step)."""
    global current
    current = Interrupts().install()
    return current


def commit() -> None:
    """See :meth:`Interrupts.commit` (called by commands once their outputs are renamed)."""
    current.commit()
