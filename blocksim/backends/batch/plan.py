"""The batched plain path: a model's execution plan over N variants at once.

The model's execution plan (:mod:`blocksim.plan`: the steps every backend compiles), with
every signal a row of N values: ``Y`` has shape (n_outputs, N), the state vector the solver
sees is ``X`` of shape (n_states, N) flattened row-major (element ``i * N + j`` is state ``i``
of variant ``j``). Each call evaluates one block for all variants (:mod:`.forms` chooses how).
Like the single plan, the right-hand side is generated straight-line Python: the buffers, the
gather indices and each call's form are fixed when the plan is built, and a step does no
look-ups or validation. Parameters are baked in per batch (a plan serves one batch).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from blocksim.backends.batch.forms import (
    P_MIXED,
    Form,
    choose_form,
    loop_call,
    mixed_params,
    store_rows,
)
from blocksim.plan import Step
from blocksim.plan.hybrid import zero_derivatives_into

if TYPE_CHECKING:
    from blocksim.compile import CompiledModel


def _probes(model: CompiledModel, t0: float, X0: np.ndarray, PB: np.ndarray,
            n_exact: int = 4, seed: int = 7) -> tuple[list[tuple[float, np.ndarray]],
                                                       list[np.ndarray]]:
    """Two probe points for every block: the run's initial point and a random one near it.

    Returns ``[(t, X)]`` (X of shape (n_states, N)) and, per probe, ``Y`` (n_outputs, N), the
    signals at that point. The exact evaluation is made for ``n_exact`` variants and tiled
    over the batch (any ``(t, x, u, p)`` is a valid point for a pure kernel).
    """
    n = X0.shape[1]
    k = min(n, n_exact)
    cols = np.arange(n) % k
    Ys = []
    for j in range(k):
        try:
            with np.errstate(all="ignore"):
                Y, _ = model.evaluate(t0, X0[:, j].copy(), PB[:, j].copy())
        except Exception:  # noqa: BLE001 - a failing point: the run itself will report it
            Y = np.zeros(model.n_outputs)
        Ys.append(Y)
    Y0 = np.stack(Ys, axis=1)[:, cols] if model.n_outputs else np.zeros((0, n))
    rng = np.random.default_rng(seed)

    def near(a: np.ndarray) -> np.ndarray:
        r1 = rng.uniform(-1.0, 1.0, a.shape)
        r2 = rng.uniform(-1.0, 1.0, a.shape)
        return np.where(np.isfinite(a), a * (1.0 + 0.1 * r1) + 0.1 * r2, 0.5 + r2)

    X1 = near(X0)
    Y1 = near(Y0)
    t1 = t0 + 0.37
    return [(t0, X0.copy()), (t1, X1)], [Y0, Y1]


class BatchPlan:
    """A compiled model's plain-path plan over a batch of N variants.

    Args:
        model: the compiled model (its schedule and kernels are used, its ``P`` is not).
        PB: the variants' parameter vectors, shape (n_params, N).
        t0, X0: the run's start time and initial states (n_states, N); the probes that choose
            each kernel's batch form are made there and near there.

    Attributes:
        n: the batch size.
        forms: ``"leaf.kind"`` -> the form used (``"registered"``, ``"vectorized"``, ``"loop"``).
        looped: the leaves at least one of whose kernels runs once per variant.
        source_code: the generated plan.
    """

    def __init__(self, model: CompiledModel, PB: np.ndarray, t0: float, X0: np.ndarray):
        self.model = model
        self.n = int(PB.shape[1])
        self.PB = np.ascontiguousarray(PB, dtype=float)
        self.Y = np.zeros((model.n_outputs, self.n))
        self.forms: dict[str, str] = {}
        self._generate(t0, np.asarray(X0, dtype=float))

    def _generate(self, t0: float, X0: np.ndarray) -> None:
        m = self.model
        N = self.n
        PB = self.PB
        probe_points, probe_Y = _probes(m, t0, X0, PB)
        env: dict[str, Any] = {"Y": self.Y, "take": np.take, "st": store_rows, "lp": loop_call,
                               "NX": m.n_states, "NB": N}
        looped: set[int] = set()

        def x_expr(step: Step) -> str:
            s = step.x
            if s.stop == s.start:
                env.setdefault("E0", np.zeros((0, N)))
                return "E0"
            return f"X[{s.start}:{s.stop}]"

        def u_expr(step: Step) -> str:
            idx, li = step.u, step.leaf
            if idx.size == 0:
                env.setdefault("E0", np.zeros((0, N)))
                return "E0"
            if not step.reads:
                env[f"Z{li}"] = np.zeros((idx.size, N))
                return f"Z{li}"
            a = step.u_contiguous
            if a is not None:
                return f"Y[{a}:{a + idx.size}]"
            env[f"G{li}"] = idx
            env[f"U{li}"] = np.zeros((idx.size, N))
            return f"take(Y, G{li}, 0, U{li})"

        def probe_args(step: Step) -> list[tuple[float, np.ndarray, np.ndarray]]:
            return [(t, X[step.x], Yp[step.u]) for (t, X), Yp in zip(probe_points, probe_Y,
                                                                     strict=True)]

        def form_for(step: Step) -> tuple[Form, str]:
            li = step.leaf
            form = choose_form(step.kernel, scalar=step.scalar, into=step.into,
                               n_out=step.n_values, probes=probe_args(step), pb=PB[step.p],
                               registered=step.block.batch_form(step.kernel))
            self.forms[f"{step.label}.{step.kind}"] = form.kind
            name = f"p{len(env)}"
            if form.kind == "loop":
                looped.add(li)
                pb = PB[step.p]
                env[name] = [pb[:, j].tolist() if step.scalar else pb[:, j].copy()
                             for j in range(N)]
            elif form.p_style == P_MIXED:
                env[name] = mixed_params(PB[step.p])
            else:
                env[name] = PB[step.p]
            return form, name

        def call_lines(step: Step, target: str, key: str) -> tuple[list[str], str]:
            """Lines evaluating ``step`` for the batch; returns them and the expression
            holding the values (rows) when they are not written to ``target`` directly."""
            form, pname = form_for(step)
            env[f"f{key}"] = form.fn
            full_args = f"t, {x_expr(step)}, {u_expr(step)}, {pname}"
            n_out = step.n_values
            if form.kind == "loop":
                env[f"B{key}"] = np.zeros((n_out, N))
                return [f"    lp(f{key}, {step.scalar}, {step.into}, {n_out}, {full_args}, "
                        f"B{key})"], f"B{key}"
            if step.into:
                if target:
                    return [f"    f{key}({full_args}, {target})"], ""
                env[f"B{key}"] = np.zeros((n_out, N))
                return [f"    f{key}({full_args}, B{key})"], f"B{key}"
            return [f"    _r = f{key}({full_args})"], "_r"

        out_lines: list[str] = []
        rhs_lines: list[str] = []
        for step in m.plan.output_steps:
            n_full = step.n_full
            target = f"Y[{step.dst}:{step.dst + n_full}]" if step.whole else ""
            lines, held = call_lines(step, target, f"o{step.index}")
            if held:
                if step.whole:
                    if held == "_r":
                        lines.append(f"    st(Y, {step.dst}, _r)")
                    else:
                        lines.append(f"    {target} = {held}")
                else:
                    for stor in step.stores:
                        lines.append(f"    st(Y, {stor.dst}, {held}[{stor.src}:"
                                     f"{stor.src + stor.size}])")
            out_lines += lines
            if step.in_rhs:
                rhs_lines += lines
        der_lines: list[str] = []
        for step in m.plan.derivative_steps:
            s = step.x
            target = f"dX[{s.start}:{s.stop}]"
            if step.kernel is zero_derivatives_into:  # discrete states, held outputs
                der_lines.append(f"    {target} = 0.0")  # one fill, not a loop over rows
                continue
            lines, held = call_lines(step, target, f"d{step.index}")
            if held == "_r":
                lines.append(f"    st(dX, {s.start}, _r)")
            elif held:
                lines.append(f"    {target} = {held}")
            der_lines += lines
        self.looped = [m.leaves[li] for li in sorted(looped)]
        src = ["def outputs(t, Xf):", "    X = Xf.reshape(NX, NB)", *out_lines,
               "    return Y", "",
               "def rhs(t, Xf, dXf):", "    X = Xf.reshape(NX, NB)", "    dX = dXf.reshape(NX, NB)",
               *rhs_lines, *der_lines, "    return dXf", ""]
        self.source_code = "\n".join(src)
        code = compile(self.source_code, f"<blocksim batch plan of {m.name!r}>", "exec")
        exec(code, env)  # our own generated source, built only from integers and names
        self._outputs = env["outputs"]
        self._rhs = env["rhs"]
        self._env = env

    # -- the calls the integrators make (flat vectors, element i * N + j) -----------------------
    def rhs_into(self, t: float, X: np.ndarray, dX: np.ndarray) -> np.ndarray:
        """``dX = x'(t, X)`` for every variant, in place (flat, row-major (n_states, N))."""
        with np.errstate(all="ignore"):  # a NaN is found by the integrator, not as a warning
            return self._rhs(t, X, dX)

    def rhs(self, t: float, X: np.ndarray) -> np.ndarray:
        """``x'(t, X)`` as a new flat array (what scipy's solvers want)."""
        return self.rhs_into(t, X, np.empty(X.size))

    def outputs(self, t: float, X: np.ndarray) -> np.ndarray:
        """All outputs at ``(t, X)``, flat row-major (n_outputs, N); a view of the buffer."""
        with np.errstate(all="ignore"):
            return self._outputs(t, X).reshape(-1)


__all__ = ["BatchPlan"]
