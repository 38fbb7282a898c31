"""Suite-wide set-up: the existing tests exercise the plain path unless told otherwise.

``simulate(fast=None)`` follows ``$BLOCKSIM_FAST`` ("auto" when unset). The engine, AHV, I/O
and CLI tests pin down the plain path's behaviour, and compiling every small diagram they build
would double the suite's time; ``tests/fast`` runs the compiled path explicitly and checks it
against the plain one. Run the whole suite on the fast path with ``BLOCKSIM_FAST=auto pytest``.
"""

from __future__ import annotations

import os

os.environ.setdefault("BLOCKSIM_FAST", "0")
