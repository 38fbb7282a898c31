"""``blocksim linearize --loop SIGNAL``: loop transfers, margins, Bode and Nyquist figures."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from blocksim.cli.common import UsageError, split_names

#: A SISO loop with more connected states is not printed as a transfer function.
MAX_POLYNOMIAL = 8


def _suffix(path: str, flag: str) -> Path:
    p = Path(path)
    if p.suffix.lower() not in (".png", ".svg", ".pdf"):
        raise UsageError(f"{flag} {path}: the figure must be .png, .svg or .pdf")
    return p


def transfer_text(L: Any) -> str:
    """A SISO loop as a transfer function (minimal realisation), in python-control's words."""
    import control

    from blocksim.analysis.margins import connected_part

    tf = control.ss2tf(connected_part(L))
    num = np.trim_zeros(np.asarray(tf.num[0][0], dtype=float), "f")
    den = np.asarray(tf.den[0][0], dtype=float)
    lead = den[0] if den.size and den[0] != 0 else 1.0
    return f"({_poly(num / lead)}) / ({_poly(den / lead)})"


def _poly(c: np.ndarray) -> str:
    n = c.size - 1
    terms = []
    for k, v in enumerate(c):
        if abs(v) < 1e-14 * max(1.0, float(np.max(np.abs(c)))):
            continue
        p = n - k
        s = "" if p == 0 else ("s" if p == 1 else f"s^{p}")
        coef = f"{v:.10g}"
        terms.append(coef if not s else (s if coef == "1" else f"{coef} {s}"))
    return " + ".join(terms).replace("+ -", "- ") or "0"


def print_loops(args: argparse.Namespace, name: str, model: Any, loops: list[str],
                x: np.ndarray, t_op: float, where: str) -> None:
    """Print each loop at ``loops`` (broken one at a time, the ``--open`` ones also open),
    its margins with ``--margins``, and draw ``--bode`` / ``--nyquist``."""
    from blocksim.analysis.loops import loop_transfer
    from blocksim.analysis.margins import (
        bode_figure,
        connected_part,
        loop_margins,
        nyquist_figure,
    )

    opens = split_names(getattr(args, "open", None) or [])
    bode = _suffix(args.bode, "--bode") if getattr(args, "bode", None) else None
    nyq = _suffix(args.nyquist, "--nyquist") if getattr(args, "nyquist", None) else None
    Ls = []
    for point in loops:
        L = loop_transfer(model, point, x, openings=opens, t=t_op)
        Ls.append(L)
        opened = f", also open: {', '.join(opens)}" if opens else ""
        print(f"{name}: loop broken at {point} ({L.ninputs} x {L.noutputs}, {L.nstates} "
              f"states{opened}), at {where}; convention: the loop is u = -L u")
        if L.ninputs == 1:
            n = connected_part(L).nstates
            print(f"  L(s) = {transfer_text(L)}" if n <= MAX_POLYNOMIAL else
                  f"  L(s): {n} connected states (a polynomial form above {MAX_POLYNOMIAL} "
                  "states says little; see the margins and the Bode plot)")
        src = L.jacobian_sources
        fd = src["finite_differences"]
        if fd:
            more = f" and {len(fd) - 8} more" if len(fd) > 8 else ""
            print(f"  Jacobians: exact for {len(src['exact'])} blocks, central differences "
                  f"for {len(fd)}: {', '.join(fd[:8])}{more}")
        if getattr(args, "margins", False):
            for line in loop_margins(L, point).lines()[1:]:
                print(line)
        print()
    siso = [L for L in Ls if L.ninputs == 1]
    if bode is not None:
        print(f"Bode plot saved to {bode_figure(Ls, bode)}")
    if nyq is not None:
        if not siso:
            raise UsageError("--nyquist: needs a SISO loop (a scalar signal or one element)")
        print(f"Nyquist plot saved to {nyquist_figure(siso, nyq)}")


__all__ = ["print_loops", "transfer_text"]
