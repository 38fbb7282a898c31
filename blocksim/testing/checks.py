"""The declaration checks: sizes and dtypes, purity, and direct feedthrough."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from blocksim.model.block import Block
from blocksim.testing.evaluation import (
    block_name,
    flat_derivatives,
    flat_guards,
    flat_outputs,
    fmt,
    state_function,
)
from blocksim.testing.points import as_generator, random_port, samples, where


class FeedthroughWarning(UserWarning):
    """An output is declared to read an input but never changed when that input moved."""


def check_shapes(
    block: Block,
    *,
    rng: np.random.Generator | int | None = 0,
    n_samples: int = 5,
    **sample_kw: Any,
) -> None:
    """Check declared sizes at random points.

    The declarations themselves must be consistent (``x0`` of ``n_states`` elements, one state
    name per state, ``reads`` naming existing inputs) and at every sample the output function
    returns exactly the declared number of elements, the derivative function (a discrete
    block's update) ``n_states``, the guard function ``n_guards`` and each reset ``n_states``,
    and values of ``int64`` / ``bool`` ports are integral / 0 or 1. ``sample_kw`` goes to
    :func:`samples` (``t_range``, ``x_nominal``, ``x_scale``, ``u_nominal``, ``u_scale``,
    ``fixed_inputs``, ``p``).

    Raises:
        AssertionError: naming the block, the port and the sample.
    """
    name = block_name(block)
    x0 = np.asarray(block.x0).reshape(-1)
    assert x0.size == block.n_states, (
        f"{name}: x0 has {x0.size} elements but n_states is {block.n_states}")
    assert len(block.state_names) == block.n_states, (
        f"{name}: {len(block.state_names)} state names for {block.n_states} states")
    for oname in block.output_ports:
        for r in block.reads(oname):
            assert r in block.input_ports, f"{name}: output {oname!r} reads unknown input {r!r}"
    for s in samples(block, as_generator(rng), n_samples, **sample_kw):
        y = flat_outputs(block, s.t, s.x.copy(), s.u.copy(), s.p.copy())
        flat_derivatives(block, s.t, s.x.copy(), s.u.copy(), s.p.copy())
        if block.n_guards:
            flat_guards(block, s.t, s.x.copy(), s.u.copy(), s.p.copy())
            for k in range(block.n_guards):
                xr = np.asarray(block.reset(s.t, s.x.copy(), s.u.copy(), s.p.copy(), k),
                                dtype=float).reshape(-1)
                assert xr.size == block.n_states, (
                    f"{name}: reset after guard {block.guard_label(k)!r} returned {xr.size} "
                    f"element(s) for {block.n_states} state(s) at {where(s)}")
        for oname, port in block.output_ports.items():
            v = y[block.output_slice(oname)]
            fin = v[np.isfinite(v)]
            if port.dtype == "bool":
                assert np.all((fin == 0) | (fin == 1)), (
                    f"{name}: bool output {oname!r} = {fmt(v)} is not 0/1 at {where(s)}")
            elif port.dtype == "int64":
                assert np.all(fin == np.round(fin)), (
                    f"{name}: int64 output {oname!r} = {fmt(v)} is not integral at "
                    f"{where(s)}")


def check_pure(
    block: Block,
    *,
    rng: np.random.Generator | int | None = 0,
    n_samples: int = 5,
    **sample_kw: Any,
) -> None:
    """Check that the functions leave their arguments alone and are repeatable.

    A function that writes into ``x``, ``u`` or ``p`` would corrupt the engine's shared state
    vector, input buffers or parameter vector; one that answers differently to the same call
    keeps hidden state, which breaks fixed-step stages, linearisation and trimming.

    Raises:
        AssertionError: naming the function, the argument and the sample.
    """
    name = block_name(block)
    fns = [("output", block.output_function()), state_function(block)]
    if block.n_guards:
        fns.append(("guard", block.guard_function()))
    for s in samples(block, as_generator(rng), n_samples, **sample_kw):
        for kind, fn in fns:
            args = (s.x.copy(), s.u.copy(), s.p.copy())
            first = np.asarray(fn(s.t, *args), dtype=float).reshape(-1).copy()
            for arg_name, before, after in zip("xup", (s.x, s.u, s.p), args):
                assert np.array_equal(before, after, equal_nan=True), (
                    f"{name}: the {kind} function modified its argument {arg_name} in place "
                    f"({fmt(before)} -> {fmt(after)}) at {where(s)}")
            second = np.asarray(fn(s.t, *args), dtype=float).reshape(-1)
            assert np.array_equal(first, second, equal_nan=True), (
                f"{name}: the {kind} function is not repeatable: {fmt(first)} then "
                f"{fmt(second)} for the same arguments at {where(s)} (hidden state?)")


def check_feedthrough(
    block: Block,
    *,
    rng: np.random.Generator | int | None = 0,
    n_samples: int = 5,
    n_perturbations: int = 3,
    perturbation: float = 1.0,
    rtol: float = 1e-12,
    warn_unused: bool = True,
    **sample_kw: Any,
) -> list[tuple[str, str]]:
    """Check the declared direct feedthrough (``Port(reads=...)``) of every output.

    For each output and each input it is declared *not* to read, the input is perturbed by
    random values (``n_perturbations`` times per sample, relative size ``perturbation``) with
    everything else fixed; the output must not change (beyond ``rtol`` relative round-off).
    A wrong declaration here is serious: the engine would schedule the output before its
    input is computed and silently use a stale value, or miss an algebraic loop.

    With ``warn_unused`` it also reports, as a :class:`FeedthroughWarning`, each output that
    is declared to read an input but never moved when it did (over all samples): such a
    declaration is only conservative, but it can create false algebraic loops.

    Samples where the unperturbed output is not finite are skipped.

    Returns:
        The ``(output, input)`` pairs declared as feedthrough that never moved.

    Raises:
        AssertionError: an output moved with an input it is declared not to read; the message
            names the output, the input, both values and the sample.
    """
    name = block_name(block)
    gen = as_generator(rng)
    moved: dict[tuple[str, str], bool] = {}
    n_finite = 0
    for s in samples(block, gen, n_samples, **sample_kw):
        y0 = flat_outputs(block, s.t, s.x.copy(), s.u.copy(), s.p.copy())
        if not np.all(np.isfinite(y0)):
            continue
        n_finite += 1
        for iname, iport in block.input_ports.items():
            isl = block.input_slice(iname)
            for _ in range(n_perturbations):
                u = s.u.copy()
                # Relative to each element's size, so a plant input near its trim stays in range.
                scale = perturbation * np.maximum(1.0, np.abs(u[isl]))
                if iport.dtype == "float64":
                    u[isl] = u[isl] + random_port(gen, iport, scale)
                else:  # int/bool inputs: draw a fresh admissible value instead
                    u[isl] = random_port(gen, iport, scale)
                y = flat_outputs(block, s.t, s.x.copy(), u, s.p.copy())
                for oname in block.output_ports:
                    osl = block.output_slice(oname)
                    a, b = y0[osl], y[osl]
                    changed = not np.allclose(a, b, rtol=rtol, atol=rtol, equal_nan=True)
                    if iname in block.reads(oname):
                        moved[(oname, iname)] = moved.get((oname, iname), False) or changed
                    elif changed:
                        raise AssertionError(
                            f"{name}: output {oname!r} is declared not to read input {iname!r} "
                            f"(reads={block.reads(oname)!r}) but changed from {fmt(a)} to "
                            f"{fmt(b)} when {iname!r} went from {fmt(s.u[isl])} to "
                            f"{fmt(u[isl])} at t={s.t:g}, x={fmt(s.x)}; declare it in "
                            f"Port(reads=...) or stop the output using that input")
    if block.input_ports and block.output_ports:
        assert n_finite > 0, (
            f"{name}: no sample gave finite outputs; pass fixed_inputs=, t_range= or x_scale= "
            "to sample where the block is defined")
    unused = [pair for pair, m in moved.items() if not m]
    if warn_unused and n_finite:
        for oname, iname in unused:
            warnings.warn(f"{name}: output {oname!r} is declared to read input {iname!r} but "
                          f"never changed when it moved ({n_finite} samples); if it truly does "
                          f"not read it, declare Port(reads=...) without it to avoid false "
                          f"algebraic loops", FeedthroughWarning, stacklevel=2)
    return unused

