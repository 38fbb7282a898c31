"""Which path a run takes: the compiled fast path when it can, the plain path otherwise.

``fast=True`` requires the compiled path, ``False`` runs the plain one, ``"auto"`` the
compiled one when numba is installed and every block compiles. The process default comes
from :func:`fast_default` (the CLI's ``--fast/--no-fast``) or ``$BLOCKSIM_FAST``.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from typing import TYPE_CHECKING, Any

from blocksim.errors import DiagramError, FastPathError, FastPathWarning
from blocksim.run.settings import FIXED_STEP

if TYPE_CHECKING:
    from blocksim.compile import CompiledModel

FastMode = bool | str  # True, False or "auto"
_FAST_DEFAULT: ContextVar[FastMode | None] = ContextVar("blocksim_fast_default", default=None)
_FAST_WORDS = {"auto": "auto", "1": True, "true": True, "yes": True, "on": True,
               "0": False, "false": False, "no": False, "off": False}


def parse_fast(value: Any) -> FastMode:
    """``True``, ``False`` or ``"auto"`` from a bool or a word (``"auto"``, ``"1"``, ``"off"``)."""
    if isinstance(value, bool):
        return value
    word = _FAST_WORDS.get(str(value).strip().lower())
    if word is None:
        raise DiagramError(f"fast must be True, False or 'auto', got {value!r}")
    return word


def default_fast() -> FastMode:
    """What ``simulate(fast=None)`` means: the innermost :func:`fast_default`, else the
    ``BLOCKSIM_FAST`` environment variable, else ``"auto"``."""
    mode = _FAST_DEFAULT.get()
    if mode is None:
        mode = parse_fast(os.environ.get("BLOCKSIM_FAST", "auto"))
    return mode


@contextmanager
def fast_default(mode: Any) -> Iterator[None]:
    """Within the ``with`` block, ``simulate(fast=None)`` means ``mode`` (the CLI's
    ``--fast/--no-fast`` reach the runs a scenario runner makes this way)."""
    token = _FAST_DEFAULT.set(parse_fast(mode))
    try:
        yield
    finally:
        _FAST_DEFAULT.reset(token)


def choose_path(model: CompiledModel, fast: Any, solver: str) -> tuple[Any, dict[str, Any]]:
    """The compiled plan to run (or ``None`` for the plain path) and the words saying why.

    ``fast``: ``True`` requires the fast path (:class:`~blocksim.errors.FastPathError` with
    the reason if impossible), ``False`` runs the plain path, ``"auto"`` the fast path when
    numba is installed and every block compiles (with a :class:`FastPathWarning` naming the
    blocks that held it back otherwise), ``None`` the process default (:func:`default_fast`).
    """
    from blocksim.backends.numba import numba_available

    mode = default_fast() if fast is None else parse_fast(fast)
    if mode is False:
        return None, {"used": False, "reason": "disabled (fast=False)"}
    if not numba_available():
        why = "numba is not installed (pip install 'blocksim[fast]')"
        if mode is True:
            raise FastPathError(f"{model.name}: the fast path was required but {why}")
        return None, {"used": False, "reason": why}
    try:
        plan = model.fast_plan(solver)  # a cold build compiles its loop meanwhile
        if solver in FIXED_STEP:
            plan.prepare_loop()
        elif model.plan.n_guards:
            pass  # events, adaptive: scipy's stepped solver on the compiled functions
        elif solver == "RK45":
            plan.prepare_rk45()  # compiled RK45 loop: compile now, not inside the run's time
        else:
            plan.prepare_finite()  # scipy's solvers on the compiled right-hand side
    except FastPathError as err:
        if mode is True:
            raise
        warnings.warn(f"{err}; running on the plain path", FastPathWarning, stacklevel=3)
        return None, {"used": False, "reason": str(err), "blocks": err.blocks}
    return plan, dict(plan.info)


__all__ = ["FastMode", "choose_path", "default_fast", "fast_default", "parse_fast"]
