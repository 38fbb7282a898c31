"""``blocksim linearize``: A, B, C, D and the poles at an operating point."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from blocksim.cli.common import EXIT_OK, UsageError, load_spec, overrides_of, split_names


def cmd_linearize(args: argparse.Namespace) -> int:
    """Linearise at an operating point and print A, B, C, D and the poles."""
    from blocksim.analysis.linearize import linearize

    spec = load_spec(args)
    overrides = overrides_of(args)
    model = spec.build(args.param_set, overrides)
    inputs, outputs = split_names(args.inputs or []), split_names(args.outputs or [])
    loops = split_names(getattr(args, "loop", None) or [])
    opens = split_names(getattr(args, "open", None) or [])
    if not loops:
        for flag in ("bode", "nyquist"):
            if getattr(args, flag, None):
                raise UsageError(f"--{flag}: needs --loop SIGNAL (the point the loop is "
                                 "broken at)")
        if getattr(args, "margins", False):
            raise UsageError("--margins: needs --loop SIGNAL (the point the loop is broken at)")
    if not outputs and not loops:
        raise UsageError("--outputs: name at least one signal (e.g. plant.y), or a loop "
                         "with --loop SIGNAL")
    t_op, x, where = operating_point(args, spec, model, overrides)
    if loops:
        from blocksim.cli.loops import print_loops

        print_loops(args, spec.name, model, loops, x, t_op, where)
        if not outputs:
            return EXIT_OK
    probe = inputs
    if not inputs:
        # python-control cannot hold a system with no inputs: linearise with one input port
        # perturbed and drop its (irrelevant) B and D columns.
        ports = [f"{model.leaves[i]}.{p}" for i, b in enumerate(model.blocks)
                 for p in b.input_ports if b.input_size()]
        if not ports:
            raise UsageError("--inputs: the model has no input port to linearise about")
        probe = ports[:1]
    sys_ = linearize(model, x, inputs=probe, outputs=outputs, openings=opens, t=t_op)
    _print_matrices(args, spec.name, model, sys_, inputs, outputs, x, t_op, where)
    return EXIT_OK


def operating_point(args: argparse.Namespace, spec, model,
                    overrides) -> tuple[float, np.ndarray, str]:
    """``(t, x, words)`` of the ``--at`` operating point."""
    from blocksim.run.results import SimulationResult
    from blocksim.run.simulate import simulate

    at = args.at or "initial"
    t_op = 0.0
    x = model.initial_state()
    if at == "initial":
        where = "the initial state"
    elif at.startswith("t="):
        settings = spec.solver_settings(args.param_set, overrides)
        try:
            t_op = float(at[2:])
        except ValueError:
            raise UsageError(f"--at {at}: expected t=SECONDS") from None
        if not t_op > settings.t_start:
            raise UsageError(f"--at {at}: the time must be after t_start ({settings.t_start:g})")
        res = simulate(model, t_op, **settings.simulate_kwargs())
        x = res.X[-1].copy()
        where = f"the state reached at t = {t_op:g} s"
    else:
        fname, _, tpart = at.partition(":")
        p = Path(fname)
        if p.suffix != ".npz" or not p.is_file():
            raise UsageError(f"--at {at}: expected 'initial', 't=SECONDS' or a result file "
                             "'result.npz[:SECONDS]' that exists")
        try:
            res = SimulationResult.load(p)
        except (OSError, ValueError, KeyError) as e:
            raise UsageError(f"--at {at}: cannot read {p}: {e}") from None
        if res.X.shape[1] != model.n_states or list(res.state_names) != list(model.state_names):
            raise UsageError(f"--at {at}: the result's states ({res.X.shape[1]}) do not match "
                             f"the model's ({model.n_states}: {', '.join(model.state_names)})")
        k = len(res.t) - 1
        if tpart:
            try:
                k = int(np.argmin(np.abs(res.t - float(tpart))))
            except ValueError:
                raise UsageError(f"--at {at}: '{tpart}' is not a time") from None
        t_op = float(res.t[k])
        x = res.X[k].copy()
        where = f"the state of {p} at t = {t_op:g} s"
    return t_op, x, where


def _print_matrices(args: argparse.Namespace, name: str, model, sys_, inputs: list[str],
                    outputs: list[str], x: np.ndarray, t_op: float, where: str) -> None:
    from blocksim.analysis.linearize import output_index, resolve_inputs

    A, B, C, D = (np.asarray(M, dtype=float) for M in (sys_.A, sys_.B, sys_.C, sys_.D))
    if not inputs:
        B, D = B[:, :0], D[:, :0]
    opened = getattr(args, "open", None)
    print(f"{name}: linearised at {where}: {A.shape[0]} states, {B.shape[1]} inputs, "
          f"{C.shape[0]} outputs" + (f" (open: {', '.join(split_names(opened))})"
                                     if opened else ""))
    # Our own names: python-control rewrites dots in signal names.
    snames = list(model.state_names)
    inames = resolve_inputs(model, inputs).names
    onames = output_index(model, outputs)[1]
    for label, M, rows, cols in (("A", A, snames, snames), ("B", B, snames, inames),
                                 ("C", C, onames, snames), ("D", D, onames, inames)):
        print(f"\n{label} ({M.shape[0]} x {M.shape[1]}):")
        print(_matrix_text(M, rows, cols))
    poles = np.linalg.eigvals(A) if A.size else np.zeros(0, dtype=complex)
    print("\npoles:")
    if not poles.size:
        print("  (no states)")
    order = np.lexsort((poles.imag, poles.real))
    for lam in poles[order]:
        wn = abs(lam)
        zeta = -lam.real / wn if wn > 0 else float("nan")
        re_im = f"{lam.real:+.6g}" + (f" {lam.imag:+.6g}j" if abs(lam.imag) > 0 else "")
        zs = f"{zeta:.4g}" if math.isfinite(zeta) else "-"
        print(f"  {re_im:<28} damping {zs:>8}   natural frequency {wn:.6g} rad/s")
    if args.save:
        from blocksim.run.results import atomic_path

        path = Path(args.save)
        if path.suffix != ".npz":
            path = path.with_suffix(".npz")
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, A=A, B=B, C=C, D=D, poles=poles, x=x, t=np.array(t_op),
                     states=np.array(snames), inputs=np.array(inames),
                     outputs=np.array(onames))
        print(f"\nsaved A, B, C, D, poles, x, t and names to {path}")


def _matrix_text(M: np.ndarray, rows: list[str], cols: list[str]) -> str:
    if M.size == 0:
        return "  (empty)"
    cells = [[f"{v:.6g}" for v in row] for row in M]
    cw = max(12, *(len(c) for c in cols), *(len(c) for r in cells for c in r))
    rw = max(len(r) for r in rows)
    out = ["  " + " " * rw + " " + "".join(f"{c:>{cw + 1}}" for c in cols)]
    for name, row in zip(rows, cells, strict=True):
        out.append("  " + f"{name:<{rw}} " + "".join(f"{c:>{cw + 1}}" for c in row))
    return "\n".join(out)
