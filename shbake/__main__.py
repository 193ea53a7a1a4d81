"""``python -m shbake``: the command line (:mod:`shbake.cli`)."""

from .cli import main

raise SystemExit(main())
