"""``python -m blocksim``: the command line (see :mod:`blocksim.cli`)."""

from .cli import main

raise SystemExit(main())
