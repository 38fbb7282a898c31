"""A quiet Ctrl-C while the ``blocksim`` console script loads its modules.

:func:`blocksim.cli.main` turns a Ctrl-C into one line and exit code 130, but only once it
runs; before that, the console script is still importing :mod:`blocksim.cli`. While it does
(from the first line of ``blocksim/__init__.py`` on), :func:`quiet_interrupts` has
``sys.excepthook`` print the same line instead of a traceback (Python then ends by SIGINT,
which a shell reports as 130). Only when the console script is the program: a program that
imports :mod:`blocksim` keeps its own hook. The interpreter's own start-up and the search
for the ``blocksim`` package, before any module of ours runs, are out of reach.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import signal
import sys
import threading
from collections.abc import Iterator
from types import TracebackType
from typing import NoReturn


def is_console_script() -> bool:
    """Whether the running program is the ``blocksim`` command (``python -m blocksim``
    guards its own import in :mod:`blocksim.__main__`)."""
    main = sys.modules.get("__main__")
    name = os.path.basename(getattr(main, "__file__", None) or "")
    return name in ("blocksim", "blocksim.exe", "blocksim-script.py")


def is_command() -> bool:
    """Whether the running program is the ``blocksim`` command: the console script or
    ``python -m blocksim``."""
    main = sys.modules.get("__main__")
    spec = getattr(main, "__spec__", None)
    return is_console_script() or getattr(spec, "name", None) == "blocksim.__main__"


def exit_now(code: int) -> NoReturn:
    """End the command with exit code ``code`` without the interpreter's teardown.

    The standard streams are flushed and the :mod:`atexit` handlers run as at any exit; what
    is skipped is the teardown after them, which frees every module's objects one by one: once
    numba's compiled modules are loaded that takes about a second (LLVM's code and
    metadata), time in which the command has nothing left to do. When a thread other than
    daemon threads is still running, the process ends the usual way (Python waits for it).
    """
    others = [t for t in threading.enumerate()
              if t is not threading.current_thread() and not t.daemon]
    if others or threading.current_thread() is not threading.main_thread():
        sys.exit(code)
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):  # a closed or broken stream: nothing to flush
            stream.flush()
    atexit._run_exitfuncs()
    os._exit(code)


def _hook(kind: type[BaseException], value: BaseException,
          tb: TracebackType | None) -> None:
    if issubclass(kind, KeyboardInterrupt):
        with contextlib.suppress(Exception):  # a closed stderr: nothing more to say
            sys.stderr.write("\nblocksim: interrupted\n")
        return
    sys.__excepthook__(kind, value, tb)


def quiet_interrupts() -> None:
    """Install the hook (the console script only, and only over Python's default hook)."""
    if sys.excepthook is sys.__excepthook__ and is_console_script():
        sys.excepthook = _hook


def loud_interrupts() -> None:
    """Remove the hook again (:func:`blocksim.cli.main` handles Ctrl-C itself from now on)."""
    if sys.excepthook is _hook:
        sys.excepthook = sys.__excepthook__


@contextlib.contextmanager
def sigint_blocked() -> Iterator[None]:
    """SIGINT blocked in this thread meanwhile (delivered at the end), where there are signal
    masks: a mask survives ``exec``, so a worker process started inside starts with Ctrl-C
    blocked and its parent decides how it stops."""
    block = getattr(signal, "pthread_sigmask", None)
    if block is None or threading.current_thread() is not threading.main_thread():
        yield
        return
    old = block(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        block(signal.SIG_SETMASK, old)


__all__ = ["exit_now", "is_command", "is_console_script", "loud_interrupts", "quiet_interrupts",
           "sigint_blocked"]
