"""``dX'/dX`` for the implicit solvers, call after call: the blocks' matrices in the sparse
coupling of the right-hand side's signals, and one elimination.

:func:`blocksim.analysis.jacobian.state_jacobian` builds a :class:`StateJacobian`. Its first
call goes through :class:`~blocksim.analysis.jacobian.DiagramJacobian`, which checks every
block's matrices (keys, shapes) and differentiates numerically the blocks that do not declare
theirs. Every later call (scipy's Radau, BDF and LSODA make hundreds a run):

1. takes the signals ``Y`` at ``(t, X)`` from the run's compiled (or generated) ``outputs``
   when the solver loop bound one (:meth:`StateJacobian.with_outputs`), else calls the
   right-hand side's output kernels in schedule order;
2. calls each block's ``jacobian()`` once per leaf (one call serves its output and
   derivative steps) and copies the entries the wiring uses into one value vector, by index
   arrays made once per plan; a block that declares ``constant_jacobian = True`` (the
   Integrator: the same matrices at every point) only at the first call;
3. eliminates the signals, ``A = Gxx + Gxy (I - Gyy)^-1 Gyx``: in one compiled call
   (:func:`blocksim.backends.numba.jacobian.eliminate`) on a compiled run, else with numpy,
   one level of the signal graph at a time.

The engine's own steps (a discrete leaf's held outputs, the zero derivatives of its states)
have constant matrices: their entries are written once.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any
from weakref import WeakKeyDictionary

import numpy as np

from blocksim.plan import ExecutionPlan, Step

#: ``engine(step, x, u) -> dict | None``: the matrices of a step the engine adds
EngineMatrices = Callable[[Step, np.ndarray, np.ndarray], "dict[str, np.ndarray] | None"]

YY, YX, XY, XX = range(4)

#: What a plan's :class:`StateJacobian` objects share (read-only after the first is built).
_SHARED = ("ny", "calls", "B", "R", "C", "V0", "levels")
_STRUCTURES: WeakKeyDictionary[ExecutionPlan, dict[str, Any]] = WeakKeyDictionary()


@dataclass
class _Take:
    """Entries ``dst`` of the value vector copied from the flat (C order) ``key`` matrix."""

    key: str
    src: np.ndarray
    dst: slice | np.ndarray


@dataclass
class _Call:
    """One block's ``jacobian()`` call per evaluation, and where its entries go."""

    leaf: int
    xs: slice
    u: np.ndarray
    pslice: slice
    p: np.ndarray
    fn: Callable[..., Any]
    takes: list[_Take]
    steps: list[tuple[Step, tuple[str, ...]]]  # for a block differentiated numerically
    exact: bool
    constant: bool  # the block declares its matrices the same at every (t, x, u)


def constant_jacobian(block: Any) -> bool:
    """Whether ``block`` declares ``constant_jacobian = True`` on the class that defines its
    ``jacobian()`` (a subclass that redefines ``jacobian()`` must declare it again)."""
    for cls in type(block).__mro__:
        if "jacobian" in vars(cls):
            return bool(vars(cls).get("constant_jacobian", False))
    return False


class StateJacobian:
    """``jac(t, x) -> dX'/dX`` of a plan at one parameter vector (see the module docstring).

    ``diagram``: the plan's :class:`~blocksim.analysis.jacobian.DiagramJacobian`;
    ``engine``: :func:`~blocksim.analysis.jacobian.engine_matrices`; ``sparse``: return
    scipy CSC matrices (what Radau and BDF take for a sparse pattern).
    """

    def __init__(self, plan: ExecutionPlan, P: np.ndarray, diagram: Any,
                 engine: EngineMatrices, output_keys: tuple[str, ...],
                 state_keys: tuple[str, ...], *, sparse: bool = False):
        self.plan, self.P, self.dj, self.engine = plan, np.array(P, dtype=float), diagram, engine
        self.output_keys, self.state_keys = output_keys, state_keys
        self.sparse = sparse
        self.n = plan.layout.n_states
        self.checked = False
        self.outputs: Callable[[float, np.ndarray], np.ndarray] | None = None
        self.compiled: Any = None
        # The structure depends on the plan alone: built once per plan, shared read-only.
        shared = _STRUCTURES.get(plan)
        if shared is None:
            self._build()
            shared = {k: getattr(self, k) for k in _SHARED}
            _STRUCTURES[plan] = shared
        self.__dict__.update(shared)
        self.calls = [replace(c, p=self.P[c.pslice].copy(), exact=True) for c in shared["calls"]]
        self.live = self.calls  # the calls each evaluation makes (after the first)
        self.V = self.V0.copy()
        self.Z = np.zeros((self.ny, self.n))

    # -- structure, once ------------------------------------------------------------------
    def _build(self) -> None:
        plan, dj = self.plan, self.dj
        lay = plan.layout
        order: list[int] = []  # the right-hand side's signals, in schedule order
        for step in plan.rhs_output_steps:
            for pr in dj.rows[step.index]:
                order.extend(range(pr.out.start, pr.out.stop))
        pos = np.full(lay.n_outputs, -1, dtype=np.intp)
        pos[order] = np.arange(len(order))
        self.ny = ny = len(order)
        rows: list[list[np.ndarray]] = [[] for _ in range(4)]
        cols: list[list[np.ndarray]] = [[] for _ in range(4)]
        srcs: list[list[tuple[int, str, np.ndarray]]] = [[] for _ in range(4)]
        const: list[list[np.ndarray]] = [[] for _ in range(4)]
        calls: dict[tuple[int, int, int], int] = {}
        self.calls: list[_Call] = []

        def add(kind: int, r: np.ndarray, c: np.ndarray, call: int, key: str,
                src: np.ndarray, value: np.ndarray | None = None) -> None:
            if r.size == 0:
                return
            rows[kind].append(r)
            cols[kind].append(c)
            srcs[kind].append((call, key, src))
            const[kind].append(np.full(r.size, np.nan) if value is None else value)

        def call_of(step: Step, keys: tuple[str, ...]) -> int:
            key = (step.leaf, step.x.start, step.x.stop)
            if key not in calls:
                calls[key] = len(self.calls)
                blk = step.block
                self.calls.append(_Call(step.leaf, step.x, lay.gather[step.leaf], step.p,
                                        np.zeros(0), blk.jacobian, [], [], True,
                                        constant_jacobian(blk)))
            self.calls[calls[key]].steps.append((step, keys))
            return calls[key]

        for step in plan.rhs_output_steps:
            xz, uz = np.zeros(step.x.stop - step.x.start), np.zeros(step.u.size)
            eng = self.engine(step, xz, uz)
            ci = -1 if eng is not None else call_of(step, self.output_keys)
            for pr in dj.rows[step.index]:
                br = np.arange(pr.rows.start, pr.rows.stop)
                yrow = pos[np.arange(pr.out.start, pr.out.stop)]
                nu, nx = step.u.size, step.x.stop - step.x.start
                ucols = np.nonzero(pr.umask)[0]
                ucols = ucols[pos[step.u[ucols]] >= 0]  # inputs computed before, in the rhs
                r = np.repeat(yrow, ucols.size)
                src = (np.repeat(br, ucols.size) * nu + np.tile(ucols, br.size))
                c = np.tile(pos[step.u[ucols]], br.size)
                vals = None if eng is None else np.take(eng["dy_du"], src)
                add(YY, r, c, ci, "dy_du", src, vals)
                xcols = np.arange(nx)
                r = np.repeat(yrow, nx)
                src = np.repeat(br, nx) * nx + np.tile(xcols, br.size)
                c = np.tile(xcols + step.x.start, br.size)
                vals = None if eng is None else np.take(eng["dy_dx"], src)
                add(YX, r, c, ci, "dy_dx", src, vals)
        for step in plan.derivative_steps:
            nx, nu = step.x.stop - step.x.start, step.u.size
            eng = self.engine(step, np.zeros(nx), np.zeros(nu))
            ci = -1 if eng is not None else call_of(step, self.state_keys)
            xr = np.arange(nx)
            ucols = np.nonzero(pos[step.u] >= 0)[0]
            src = np.repeat(xr, ucols.size) * nu + np.tile(ucols, nx)
            vals = None if eng is None else np.take(eng["dx_du"], src)
            add(XY, np.repeat(xr + step.x.start, ucols.size), np.tile(pos[step.u[ucols]], nx),
                ci, "dx_du", src, vals)
            src = np.repeat(xr, nx) * nx + np.tile(xr, nx)
            vals = None if eng is None else np.take(eng["dx_dx"], src)
            add(XX, np.repeat(xr + step.x.start, nx), np.tile(xr + step.x.start, nx), ci,
                "dx_dx", src, vals)

        # Gyy sorted by row (stable), so that the forward substitution can run entry by entry.
        R = [np.concatenate(r).astype(np.int64) if r else np.zeros(0, np.int64) for r in rows]
        C = [np.concatenate(c).astype(np.int64) if c else np.zeros(0, np.int64) for c in cols]
        K = [np.concatenate(v) if v else np.zeros(0) for v in const]
        offs = [np.concatenate([[0], np.cumsum([s.size for _, _, s in sk])]).astype(np.intp)
                for sk in srcs]
        perm = np.argsort(R[YY], kind="stable")
        inv = np.empty_like(perm)
        inv[perm] = np.arange(perm.size)
        R[YY], C[YY], K[YY] = R[YY][perm], C[YY][perm], K[YY][perm]
        self.B = np.concatenate([[0], np.cumsum([r.size for r in R])]).astype(np.int64)
        self.R, self.C = np.concatenate(R), np.concatenate(C)
        self.V0 = np.concatenate(K)  # engine entries; NaN where a block's call writes
        self.V0[np.isnan(self.V0)] = 0.0
        for kind, sk in enumerate(srcs):
            base = int(self.B[kind])
            for j, (ci, key, src) in enumerate(sk):
                if ci < 0:
                    continue
                dst = np.arange(offs[kind][j], offs[kind][j + 1])
                if kind == YY:
                    dst = inv[dst]
                dst = dst + base
                self.calls[ci].takes.append(_Take(key, src, _as_slice(dst)))
        # For the numpy elimination: dense blocks and the levels of the signal graph.
        depth = np.zeros(ny, dtype=np.intp)
        for r, c in zip(self.R[:self.B[1]].tolist(), self.C[:self.B[1]].tolist(), strict=True):
            depth[r] = max(depth[r], depth[c] + 1)
        self.levels = [np.nonzero(depth == k)[0] for k in range(1, int(depth.max(initial=0)) + 1)]

    # -- binding ----------------------------------------------------------------------------
    def with_outputs(self, outputs: Callable[[float, np.ndarray], np.ndarray],
                     compiled: bool = False) -> StateJacobian:
        """This Jacobian taking the signals from a run's ``outputs(t, X) -> Y`` (all of
        them, in the layout's order) instead of calling the output kernels; ``compiled``: a
        compiled run, whose Jacobian eliminates in one compiled call as well. Returns a new
        object (this one is unchanged)."""
        new = object.__new__(StateJacobian)
        new.__dict__.update(self.__dict__)
        new.outputs = outputs
        new.Z = np.zeros_like(self.Z)
        new.V = self.V.copy()
        new.compiled = _compiled_eliminate() if compiled else None
        return new

    # -- evaluation -------------------------------------------------------------------------
    def __call__(self, t: float, x: np.ndarray) -> Any:
        """``dX'/dX`` at ``(t, x)`` (a CSC matrix if ``sparse``)."""
        if not self.checked:
            A = self.dj(t, x, self.P)[1][:, :self.n]
            for call in self.calls:
                call.exact = call.leaf in self.dj.exact
            # Declared constant (and checked just now): their entries written once, here.
            fixed = [c for c in self.calls if c.exact and c.constant]
            self.write(fixed, t, x, self.signals(t, x))
            self.live = [c for c in self.calls if not (c.exact and c.constant)]
            self.checked = True
        else:
            A = self.evaluate(t, x)
        if self.sparse:
            from scipy.sparse import csc_matrix

            return csc_matrix(A)
        return A

    def signals(self, t: float, x: np.ndarray) -> np.ndarray:
        """All outputs ``Y`` at ``(t, x)`` that the right-hand side computes."""
        if self.outputs is not None:
            return self.outputs(t, x)
        Y = np.zeros(self.plan.layout.n_outputs)
        P = self.P
        for step in self.plan.rhs_output_steps:
            y = np.asarray(step.full_kernel(t, x[step.x].copy(), Y[step.u], P[step.p]),
                           dtype=float).reshape(-1)
            for pr in self.dj.rows[step.index]:
                Y[pr.out] = y[pr.rows]
        return Y

    def evaluate(self, t: float, x: np.ndarray) -> np.ndarray:
        """``dX'/dX`` at ``(t, x)`` by the blocks' matrices (trusted: checked by the first
        call) and one elimination."""
        # The engine's and the constant blocks' entries stay; every other one is rewritten.
        self.write(self.live, t, x, self.signals(t, x))
        if self.compiled is not None:
            return self.compiled(self.V, self.R, self.C, self.B, self.n, self.ny, self.Z)
        return self._eliminate_numpy(self.V)

    def write(self, calls: list[_Call], t: float, x: np.ndarray, Y: np.ndarray) -> None:
        """The entries of ``calls`` at ``(t, x)`` (signals ``Y``) into the value vector."""
        V = self.V
        for call in calls:
            xl, u = x[call.xs].copy(), Y[call.u]
            if call.exact:
                J = call.fn(t, xl, u, call.p)
            else:
                J = {}
                for step, keys in call.steps:
                    J.update(self.dj.block_matrices(step, t, xl, u, call.p, keys))
            for tk in call.takes:
                M = J[tk.key]
                V[tk.dst] = M.take(tk.src) if type(M) is np.ndarray else np.take(M, tk.src)

    def _eliminate_numpy(self, V: np.ndarray) -> np.ndarray:
        n, ny, B, R, C = self.n, self.ny, self.B, self.R, self.C

        def dense(kind: int, shape: tuple[int, int]) -> np.ndarray:
            a, b = B[kind], B[kind + 1]
            return np.bincount(R[a:b] * shape[1] + C[a:b], V[a:b],
                               shape[0] * shape[1]).reshape(shape)

        Gxx = dense(XX, (n, n))
        if ny == 0:
            return Gxx
        G, Z = dense(YY, (ny, ny)), dense(YX, (ny, n))
        for rows in self.levels:  # forward substitution, one level at a time
            Z[rows] += G[rows] @ Z
        return Gxx + dense(XY, (n, ny)) @ Z


def _as_slice(idx: np.ndarray) -> slice | np.ndarray:
    """``idx`` as a slice when it is a contiguous run (a cheaper assignment)."""
    if idx.size and np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size)):
        return slice(int(idx[0]), int(idx[0]) + idx.size)
    return idx


def _compiled_eliminate() -> Any:
    """The compiled elimination, or ``None`` without numba (the numpy one runs then)."""
    try:
        from blocksim.backends.numba.jacobian import eliminate
        return eliminate()
    except ImportError:
        return None


__all__ = ["StateJacobian", "constant_jacobian"]
