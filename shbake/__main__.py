"""``python -m shbake``: the command line (:mod:`shbake.cli`)."""

from .cli import run

run()
