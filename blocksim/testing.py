"""Block-level test harness: evaluate one block alone and check its declarations automatically.

A block is a pure description (ports, state size, parameters) plus two pure functions, so it
can be tested without building a diagram::

    from blocksim.testing import evaluate_block, check_block

    y, dx = evaluate_block(MyBlock(), t=0.0, x=[1.0, 0.0], u={"r": 2.0})
    check_block(MyBlock())          # raises AssertionError naming what is wrong

The checks (each raises :class:`AssertionError` with a message naming the block, the port and
the sample that failed):

* :func:`check_shapes` -- the output function returns exactly the declared number of elements
  (the sum of the output port sizes) as a tuple or array (not a bare scalar), the derivative
  function ``n_states`` elements, values of ``int64``/``bool`` ports are integral / 0-1;
* :func:`check_pure` -- the functions do not write into their ``x``/``u``/``p`` arguments and
  give the same answer when called twice;
* :func:`check_feedthrough` -- an output declared as not reading an input (``Port(reads=...)``)
  does not change when that input is perturbed; an output declared as reading an input that
  never moves with it is reported with a :class:`FeedthroughWarning` (a declaration that is
  merely conservative costs a false algebraic loop at worst, so it is not a failure);
* :func:`check_jacobian` -- an analytic :meth:`~blocksim.block.Block.jacobian` matches central
  finite differences;
* :func:`check_block` -- all of the above with a seeded random generator.

Points are drawn around the block's ``x0`` and zero inputs by default; a block defined only
away from the origin (a plant near its trim) is sampled with ``x_nominal``/``x_scale`` and
``u_nominal``/``u_scale`` (see :func:`samples`), a divisor kept away from zero with
``fixed_inputs``.

Wrong inputs to the harness itself (an unknown port name, a value of the wrong size) raise
:class:`ValueError`, so a broken test is not mistaken for a broken block.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .block import Block
from .errors import suggest
from .ports import Port

ArrayLike = Any
#: Input values: ``{"port": value}`` (missing ports are zero) or one flat vector.
Inputs = Mapping[str, ArrayLike] | Sequence[float] | np.ndarray | None
#: Parameter values: ``{"param": value}`` overrides or one flat vector.
Params = Mapping[str, ArrayLike] | Sequence[float] | np.ndarray | None

_JACOBIAN_KEYS = ("dy_dx", "dy_du", "dx_dx", "dx_du")


class FeedthroughWarning(UserWarning):
    """An output is declared to read an input but never changed when that input moved."""


# -- evaluation -------------------------------------------------------------------------------
def _name(block: Block) -> str:
    return getattr(block, "type_name", type(block).__name__)


def state_vector(block: Block, x: ArrayLike | None = None) -> np.ndarray:
    """``x`` as the flat float64 state the block's functions receive (default ``block.x0``)."""
    if x is None:
        return np.array(block.x0, dtype=float).reshape(-1)
    v = np.array(x, dtype=float).reshape(-1)
    if v.size != block.n_states:
        raise ValueError(f"{_name(block)}: x has {v.size} elements, the block has "
                         f"{block.n_states} states")
    return v


def input_vector(block: Block, u: Inputs = None) -> np.ndarray:
    """``u`` as the flat float64 input vector (ports in declaration order, each flattened).

    ``u`` may be ``None`` (all zero), a mapping ``{"port": value}`` (ports not named are zero;
    a scalar value broadcasts over a port) or one flat vector of ``block.input_size()``.
    """
    n = block.input_size()
    if u is None:
        return np.zeros(n)
    if isinstance(u, Mapping):
        out = np.zeros(n)
        for name, value in u.items():
            if name not in block.input_ports:
                raise ValueError(f"{_name(block)}: no input port {name!r}"
                                 + suggest(name, block.input_ports))
            out[block.input_slice(name)] = _port_value(block, name, block.input_ports[name],
                                                       value)
        return out
    v = np.array(u, dtype=float).reshape(-1)
    if v.size != n:
        raise ValueError(f"{_name(block)}: u has {v.size} elements, the inputs have {n} "
                         f"({_port_list(block.input_ports)})")
    return v


def param_vector(block: Block, p: Params = None) -> np.ndarray:
    """``p`` as the flat parameter vector: ``None`` (the block's own), overrides or a vector."""
    base = block.param_vector().astype(float)
    if p is None:
        return base
    if isinstance(p, Mapping):
        slices = block.param_slices()
        for name, value in p.items():
            if name not in slices:
                raise ValueError(f"{_name(block)}: no parameter {name!r}"
                                 + suggest(name, slices))
            sl, shape = slices[name]
            v = np.broadcast_to(np.asarray(value, dtype=float), shape).reshape(-1)
            base[sl] = v
        return base
    v = np.array(p, dtype=float).reshape(-1)
    if v.size != base.size:
        raise ValueError(f"{_name(block)}: p has {v.size} elements, the block's parameters "
                         f"have {base.size}")
    return v


def _port_value(block: Block, name: str, port: Port, value: ArrayLike) -> np.ndarray:
    v = np.asarray(value, dtype=float)
    if v.size == 1:
        return np.full(port.size, float(v.reshape(-1)[0]))
    if v.size != port.size:
        raise ValueError(f"{_name(block)}: input {name!r} is {_shape_text(port.shape)} "
                         f"({port.size} elements), got {v.size} elements")
    return v.reshape(-1)


def _port_list(ports: Mapping[str, Port]) -> str:
    return ", ".join(f"{k}: {_shape_text(p.shape)}" for k, p in ports.items()) or "none"


def _shape_text(shape: tuple[int, ...]) -> str:
    return "scalar" if shape == () else str(shape)


def _check_not_bare_scalar(block: Block, kind: str, raw: Any, t: float, x: np.ndarray,
                           u: np.ndarray) -> None:
    # The contract is "tuples/arrays out": the compiled plan stores a one-element result as
    # value[0] (the cheapest store from Python), which a bare float cannot do.
    if np.ndim(raw) == 0:
        raise AssertionError(
            f"{_name(block)}: the {kind} function returned a bare scalar ({raw!r}); return a "
            f"tuple or an array, e.g. (value,), as the engine indexes the result "
            f"(at t={t:g}, x={_fmt(x)}, u={_fmt(u)})")


def flat_outputs(block: Block, t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray
                 ) -> np.ndarray:
    """The block's outputs as one flat vector, checked against the declared total size."""
    raw = block.output_function()(float(t), x, u, p)
    _check_not_bare_scalar(block, "output", raw, t, x, u)
    y = np.asarray(raw, dtype=float).reshape(-1)
    n = block.output_size()
    if y.size != n:
        raise AssertionError(
            f"{_name(block)}: the output function returned {y.size} element(s), the declared "
            f"outputs ({_port_list(block.output_ports)}) have {n} in total "
            f"(at t={t:g}, x={_fmt(x)}, u={_fmt(u)})")
    return y


def flat_derivatives(block: Block, t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray
                     ) -> np.ndarray:
    """The block's state derivative as a flat vector, checked against ``n_states``."""
    raw = block.derivative_function()(float(t), x, u, p)
    _check_not_bare_scalar(block, "derivative", raw, t, x, u)
    d = np.asarray(raw, dtype=float).reshape(-1)
    if d.size != block.n_states:
        raise AssertionError(
            f"{_name(block)}: the derivative function returned {d.size} element(s), the block "
            f"declares {block.n_states} state(s) (at t={t:g}, x={_fmt(x)}, u={_fmt(u)})")
    return d


def split_outputs(block: Block, y: np.ndarray) -> dict[str, np.ndarray]:
    """Split a flat output vector into ``{"port": array of the declared shape}``."""
    return {name: y[block.output_slice(name)].reshape(port.shape).copy()
            for name, port in block.output_ports.items()}


def evaluate_block(
    block: Block,
    t: float = 0.0,
    x: ArrayLike | None = None,
    u: Inputs = None,
    p: Params = None,
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Evaluate one block at fixed ``t``, state, inputs and parameters.

    Args:
        block: the block under test.
        t: time.
        x: state (default ``block.x0``).
        u: inputs, ``{"port": value}`` or one flat vector (default zeros).
        p: parameters, ``{"param": value}`` overrides or one flat vector (default the block's).

    Returns:
        ``(outputs, dx)``: outputs by port name, each an array of the port's declared shape
        (0-d for a scalar port), and the state derivative (length ``n_states``).

    Raises:
        AssertionError: the functions return the wrong number of elements.
        ValueError: the arguments do not fit the block.
    """
    xv, uv, pv = state_vector(block, x), input_vector(block, u), param_vector(block, p)
    y = flat_outputs(block, t, xv.copy(), uv.copy(), pv.copy())
    d = flat_derivatives(block, t, xv.copy(), uv.copy(), pv.copy())
    return split_outputs(block, y), d


# -- sampling ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Sample:
    """One evaluation point (flat vectors)."""

    t: float
    x: np.ndarray
    u: np.ndarray
    p: np.ndarray


def _random_port(rng: np.random.Generator, port: Port, scale: ArrayLike) -> np.ndarray:
    if port.dtype == "bool":
        return rng.integers(0, 2, port.size).astype(float)
    if port.dtype == "int64":
        return rng.integers(-5, 6, port.size).astype(float)
    return scale * rng.standard_normal(port.size)


def random_inputs(block: Block, rng: np.random.Generator, scale: ArrayLike = 1.0,
                  fixed: Mapping[str, ArrayLike] | None = None,
                  nominal: Mapping[str, ArrayLike] | None = None) -> np.ndarray:
    """Random flat inputs: ``nominal`` (default 0) plus normal noise of size ``scale``.

    ``scale`` is a scalar or one value per flat input element; ports named in ``fixed`` take
    the given value. ``bool``/``int64`` ports get admissible random values instead.
    """
    scales = np.broadcast_to(np.asarray(scale, dtype=float), (block.input_size(),))
    parts = []
    for name, port in block.input_ports.items():
        sl = block.input_slice(name)
        if fixed and name in fixed:
            parts.append(_port_value(block, name, port, fixed[name]))
        elif port.dtype != "float64":
            parts.append(_random_port(rng, port, 1.0))
        else:
            centre = (_port_value(block, name, port, nominal[name])
                      if nominal and name in nominal else np.zeros(port.size))
            parts.append(centre + scales[sl] * rng.standard_normal(port.size))
    return np.concatenate(parts) if parts else np.zeros(0)


def samples(
    block: Block,
    rng: np.random.Generator,
    n: int = 5,
    *,
    t_range: tuple[float, float] = (0.0, 10.0),
    x_nominal: ArrayLike | None = None,
    x_scale: ArrayLike = 1.0,
    u_nominal: Mapping[str, ArrayLike] | None = None,
    u_scale: ArrayLike = 1.0,
    fixed_inputs: Mapping[str, ArrayLike] | None = None,
    p: Params = None,
) -> list[Sample]:
    """``n`` evaluation points: uniform ``t``, normal states and inputs around nominal values.

    States are ``x_nominal`` (default ``block.x0``) plus normal noise of size ``x_scale``,
    inputs ``u_nominal`` (``{"port": value}``, default 0) plus noise of size ``u_scale``;
    the scales are scalars or one value per element, so a plant can be sampled near its trim
    (``x_scale=0.01 * abs(x_trim)``). Ports in ``fixed_inputs`` keep the given value. The
    first point is the nominal state and inputs at ``t_range[0]``, the others random.
    """
    for label, ports in (("fixed_inputs", fixed_inputs), ("u_nominal", u_nominal)):
        for name in ports or ():
            if name not in block.input_ports:
                raise ValueError(f"{_name(block)}: {label} names no input port {name!r}"
                                 + suggest(name, block.input_ports))
    pv = param_vector(block, p)
    x_c = state_vector(block, x_nominal)
    x_s = np.broadcast_to(np.asarray(x_scale, dtype=float), x_c.shape)
    out = [Sample(float(t_range[0]), x_c.copy(),
                  random_inputs(block, rng, 0.0, fixed_inputs, u_nominal), pv)]
    for _ in range(max(n, 1) - 1):
        t = float(rng.uniform(*t_range))
        x = x_c + x_s * rng.standard_normal(block.n_states)
        out.append(Sample(t, x, random_inputs(block, rng, u_scale, fixed_inputs, u_nominal),
                          pv))
    return out


def _rng(rng: np.random.Generator | int | None) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def _fmt(v: np.ndarray) -> str:
    return np.array2string(np.asarray(v), precision=6, max_line_width=200, threshold=12)


def _where(s: Sample) -> str:
    return f"t={s.t:g}, x={_fmt(s.x)}, u={_fmt(s.u)}"


# -- checks -----------------------------------------------------------------------------------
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
    returns exactly the declared number of elements, the derivative function ``n_states``, and
    values of ``int64`` / ``bool`` ports are integral / 0 or 1. ``sample_kw`` goes to
    :func:`samples` (``t_range``, ``x_nominal``, ``x_scale``, ``u_nominal``, ``u_scale``,
    ``fixed_inputs``, ``p``).

    Raises:
        AssertionError: naming the block, the port and the sample.
    """
    name = _name(block)
    x0 = np.asarray(block.x0).reshape(-1)
    assert x0.size == block.n_states, (
        f"{name}: x0 has {x0.size} elements but n_states is {block.n_states}")
    assert len(block.state_names) == block.n_states, (
        f"{name}: {len(block.state_names)} state names for {block.n_states} states")
    for oname in block.output_ports:
        for r in block.reads(oname):
            assert r in block.input_ports, f"{name}: output {oname!r} reads unknown input {r!r}"
    for s in samples(block, _rng(rng), n_samples, **sample_kw):
        y = flat_outputs(block, s.t, s.x.copy(), s.u.copy(), s.p.copy())
        flat_derivatives(block, s.t, s.x.copy(), s.u.copy(), s.p.copy())
        for oname, port in block.output_ports.items():
            v = y[block.output_slice(oname)]
            fin = v[np.isfinite(v)]
            if port.dtype == "bool":
                assert np.all((fin == 0) | (fin == 1)), (
                    f"{name}: bool output {oname!r} = {_fmt(v)} is not 0/1 at {_where(s)}")
            elif port.dtype == "int64":
                assert np.all(fin == np.round(fin)), (
                    f"{name}: int64 output {oname!r} = {_fmt(v)} is not integral at "
                    f"{_where(s)}")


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
    name = _name(block)
    fns = (("output", block.output_function()), ("derivative", block.derivative_function()))
    for s in samples(block, _rng(rng), n_samples, **sample_kw):
        for kind, fn in fns:
            args = (s.x.copy(), s.u.copy(), s.p.copy())
            first = np.asarray(fn(s.t, *args), dtype=float).reshape(-1).copy()
            for arg_name, before, after in zip("xup", (s.x, s.u, s.p), args):
                assert np.array_equal(before, after, equal_nan=True), (
                    f"{name}: the {kind} function modified its argument {arg_name} in place "
                    f"({_fmt(before)} -> {_fmt(after)}) at {_where(s)}")
            second = np.asarray(fn(s.t, *args), dtype=float).reshape(-1)
            assert np.array_equal(first, second, equal_nan=True), (
                f"{name}: the {kind} function is not repeatable: {_fmt(first)} then "
                f"{_fmt(second)} for the same arguments at {_where(s)} (hidden state?)")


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
    name = _name(block)
    gen = _rng(rng)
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
                    u[isl] = u[isl] + _random_port(gen, iport, scale)
                else:  # int/bool inputs: draw a fresh admissible value instead
                    u[isl] = _random_port(gen, iport, scale)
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
                            f"(reads={block.reads(oname)!r}) but changed from {_fmt(a)} to "
                            f"{_fmt(b)} when {iname!r} went from {_fmt(s.u[isl])} to "
                            f"{_fmt(u[isl])} at t={s.t:g}, x={_fmt(s.x)}; declare it in "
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


def finite_difference_jacobian(
    block: Block, t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray, eps: float = 1e-6
) -> dict[str, np.ndarray]:
    """Central-difference ``dy_dx, dy_du, dx_dx, dx_du`` at one point (step ``eps*max(1,|v|)``)."""
    ny, nx, nu = block.output_size(), block.n_states, u.size
    J = {"dy_dx": np.zeros((ny, nx)), "dy_du": np.zeros((ny, nu)),
         "dx_dx": np.zeros((nx, nx)), "dx_du": np.zeros((nx, nu))}
    for var, n, ky, kx in (("x", nx, "dy_dx", "dx_dx"), ("u", nu, "dy_du", "dx_du")):
        base = x if var == "x" else u
        for j in range(n):
            h = eps * max(1.0, abs(float(base[j])))
            vp, vm = base.copy(), base.copy()
            vp[j] += h
            vm[j] -= h
            xp, up = (vp, u) if var == "x" else (x, vp)
            xm, um = (vm, u) if var == "x" else (x, vm)
            J[ky][:, j] = (flat_outputs(block, t, xp.copy(), up.copy(), p.copy())
                           - flat_outputs(block, t, xm.copy(), um.copy(), p.copy())) / (2 * h)
            J[kx][:, j] = (flat_derivatives(block, t, xp.copy(), up.copy(), p.copy())
                           - flat_derivatives(block, t, xm.copy(), um.copy(), p.copy())) / (2 * h)
    return J


def check_jacobian(
    block: Block,
    *,
    rng: np.random.Generator | int | None = 0,
    n_samples: int = 5,
    eps: float = 1e-6,
    rtol: float = 1e-5,
    atol: float = 1e-6,
    **sample_kw: Any,
) -> bool:
    """Check the block's analytic :meth:`~blocksim.block.Block.jacobian` against finite differences.

    Every key the block returns must be one of ``dy_dx, dy_du, dx_dx, dx_du``, have the shape
    ``(outputs or states, states or inputs)`` and match central differences to
    ``atol + rtol * scale`` (``scale`` is the largest entry of that matrix, at least 1).
    Samples where the block's values are not finite are skipped.

    Returns:
        ``True`` if the block supplies a Jacobian (and it matched), ``False`` if it does not.

    Raises:
        AssertionError: naming the block, the matrix, the worst entry, both values and the
            sample.
    """
    name = _name(block)
    ny, nx, nu = block.output_size(), block.n_states, block.input_size()
    rows = {"dy_dx": ny, "dy_du": ny, "dx_dx": nx, "dx_du": nx}
    cols = {"dy_dx": nx, "dy_du": nu, "dx_dx": nx, "dx_du": nu}
    supplied = False
    for s in samples(block, _rng(rng), n_samples, **sample_kw):
        J = block.jacobian(s.t, s.x.copy(), s.u.copy(), s.p.copy())
        if J is None:
            return supplied
        supplied = True
        assert isinstance(J, Mapping), (
            f"{name}: jacobian() must return a dict or None, got {type(J).__name__}")
        unknown = set(J) - set(_JACOBIAN_KEYS)
        assert not unknown, (
            f"{name}: jacobian() returned unknown key(s) {sorted(unknown)}; use "
            f"{', '.join(_JACOBIAN_KEYS)}")
        y = flat_outputs(block, s.t, s.x.copy(), s.u.copy(), s.p.copy())
        d = flat_derivatives(block, s.t, s.x.copy(), s.u.copy(), s.p.copy())
        if not (np.all(np.isfinite(y)) and np.all(np.isfinite(d))):
            continue
        fd = finite_difference_jacobian(block, s.t, s.x, s.u, s.p, eps)
        for key, value in J.items():
            M = np.asarray(value, dtype=float)
            if M.ndim < 2 and M.size == rows[key] * cols[key]:
                M = M.reshape(rows[key], cols[key])  # a scalar or a vector for a 1-row matrix
            assert M.shape == (rows[key], cols[key]), (
                f"{name}: jacobian()[{key!r}] has shape {M.shape}, expected "
                f"{(rows[key], cols[key])} ({'outputs' if key[1] == 'y' else 'states'} x "
                f"{'states' if key.endswith('x') else 'inputs'})")
            ref = fd[key]
            if ref.size == 0:
                continue
            scale = max(1.0, float(np.max(np.abs(ref))))
            err = np.abs(M - ref)
            k = np.unravel_index(int(np.argmax(err)), err.shape)
            assert err[k] <= atol + rtol * scale, (
                f"{name}: jacobian()[{key!r}][{k[0]}, {k[1]}] = {M[k]:.10g} but central "
                f"differences give {ref[k]:.10g} (error {err[k]:.3g}, tolerance "
                f"{atol + rtol * scale:.3g}) at {_where(s)}")
    return supplied


@dataclass
class BlockReport:
    """What :func:`check_block` checked."""

    block: str
    n_samples: int
    jacobian_checked: bool
    unused_feedthrough: list[tuple[str, str]] = field(default_factory=list)


def check_block(
    block: Block,
    *,
    seed: int = 0,
    n_samples: int = 8,
    warn_unused: bool = True,
    jacobian_rtol: float = 1e-5,
    jacobian_atol: float = 1e-6,
    **sample_kw: Any,
) -> BlockReport:
    """Run every check on ``block`` with a generator seeded by ``seed``.

    ``sample_kw`` (``t_range``, ``x_nominal``, ``x_scale``, ``u_nominal``, ``u_scale``,
    ``fixed_inputs``, ``p``; see :func:`samples`) shapes where the block is sampled, e.g.
    ``fixed_inputs={"u2": 2.0}`` for a divisor or ``x_scale=0.01 * abs(x_trim)`` for a plant.

    Returns:
        A :class:`BlockReport`.

    Raises:
        AssertionError: from the first check that fails.
    """
    rng = np.random.default_rng(seed)
    check_shapes(block, rng=rng, n_samples=n_samples, **sample_kw)
    check_pure(block, rng=rng, n_samples=n_samples, **sample_kw)
    unused = check_feedthrough(block, rng=rng, n_samples=n_samples, warn_unused=warn_unused,
                               **sample_kw)
    jac = check_jacobian(block, rng=rng, n_samples=n_samples, rtol=jacobian_rtol,
                         atol=jacobian_atol, **sample_kw)
    return BlockReport(_name(block), n_samples, jac, unused)


__all__ = [
    "BlockReport", "FeedthroughWarning", "Sample", "check_block", "check_feedthrough",
    "check_jacobian", "check_pure", "check_shapes", "evaluate_block",
    "finite_difference_jacobian", "flat_derivatives", "flat_outputs", "input_vector",
    "param_vector", "random_inputs", "samples", "split_outputs", "state_vector",
]
