"""The diagram's Jacobian by the chain rule over the execution plan.

Each step of the plan is one kernel call ``y = f(t, x_leaf, u_leaf)``, with ``u_leaf``
gathered from the outputs before it. Walking the steps in order and multiplying each block's
own Jacobian (:meth:`~blocksim.model.block.Block.jacobian`: ``dy_dx, dy_du, dx_dx, dx_du``)
into the Jacobians of its inputs gives ``dY/d[X, d]`` and ``dX'/d[X, d]`` for every output,
every state derivative and every perturbation ``d`` of the analysis points
(:mod:`blocksim.analysis.points`). A block that declares no Jacobian, or leaves a key out, is
differentiated alone by central differences (:func:`blocksim.testing.finite_difference_jacobian`);
:attr:`DiagramJacobian.sources` says which blocks were.

The same walk with every block matrix replaced by ones gives the structural sparsity pattern
of ``dX'/dX`` (:func:`jacobian_pattern`), which scipy's implicit solvers can use.
"""

from __future__ import annotations

from dataclasses import dataclass
from weakref import WeakKeyDictionary

import numpy as np

from blocksim.analysis.coupling import StateJacobian
from blocksim.analysis.points import SIGNAL, Points, injection
from blocksim.errors import DiagramError
from blocksim.model.block import Block
from blocksim.plan import ExecutionPlan, Step
from blocksim.plan.hybrid import held_outputs_into, zero_derivatives_into
from blocksim.testing.jacobians import JACOBIAN_KEYS, finite_difference_jacobian

OUTPUT_KEYS, STATE_KEYS = ("dy_dx", "dy_du"), ("dx_dx", "dx_du")
NO_POINTS = Points((), np.zeros(0, dtype=np.intp), (), np.zeros(0, dtype=np.intp), {})


def declares_jacobian(block: Block) -> bool:
    """Whether the block's class overrides :meth:`Block.jacobian`."""
    return getattr(type(block), "jacobian", None) is not Block.jacobian


@dataclass(frozen=True)
class _PortRows:
    out: slice  # in Y
    rows: slice  # in the block's full output vector
    umask: np.ndarray  # which elements of u the port reads (bool)


class DiagramJacobian:
    """The Jacobian of a compiled plan's outputs and derivatives at analysis points.

    Build once per plan and points, call at ``(t, X, P)``. ``exact=False`` differentiates
    every block numerically (for comparison); ``pattern=True`` gives the structural pattern
    instead of values (every block matrix full, except the inputs an output does not read).
    """

    def __init__(self, plan: ExecutionPlan, points: Points = NO_POINTS, *, exact: bool = True,
                 eps: float = 1e-6):
        self.plan = plan
        self.points = points
        self.eps = eps
        lay = plan.layout
        self.n, self.m = lay.n_states, points.n_inputs
        self.exact = {li for li, b in enumerate(lay.blocks) if exact and declares_jacobian(b)}
        inj = injection(plan, points, np.zeros(self.m))
        self.zero = inj
        self.keep = inj.keep[:, None]
        self.port_keep = {li: v[:, None] for li, v in inj.port_keep.items()}
        self.sig_cols = np.zeros((lay.n_outputs, self.m))
        self.port_cols: dict[int, np.ndarray] = {}
        k = 0
        for pl in points.inputs:
            for j, i in enumerate(pl.index):
                if pl.kind == SIGNAL:
                    self.sig_cols[i, k + j] += 1.0
                else:
                    cols = self.port_cols.setdefault(
                        pl.leaf, np.zeros((lay.gather[pl.leaf].size, self.m)))
                    cols[i, k + j] += 1.0
            k += pl.index.size
        self.rows = {step.index: self._port_rows(step) for step in plan.output_steps}
        self.used: set[int] = set()

    def _port_rows(self, step: Step) -> list[_PortRows]:
        lay, blk = self.plan.layout, step.block
        base = lay.leaf_out[step.leaf].start
        out = []
        for p in step.ports:
            o = lay.out_offset[(step.leaf, p)]
            sz = blk.output_ports[p].size
            # A held-output step (a discrete leaf between hits) reads no input.
            mask = np.zeros(step.u.size, dtype=bool)
            for q in blk.reads(p) if step.u.size else ():
                mask[blk.input_slice(q)] = True
            out.append(_PortRows(slice(o, o + sz), slice(o - base, o - base + sz), mask))
        return out

    @property
    def sources(self) -> dict[str, list[str]]:
        """``{"exact": [...], "finite_differences": [...]}``: the blocks differentiated by
        their own Jacobian and numerically, among those the last call used."""
        lay = self.plan.layout
        used = sorted(self.used)
        return {"exact": [lay.leaves[i] for i in used if i in self.exact],
                "finite_differences": [lay.leaves[i] for i in used if i not in self.exact]}

    def block_matrices(self, step: Step, t: float, x: np.ndarray, u: np.ndarray,
                       p: np.ndarray, keys: tuple[str, ...] = JACOBIAN_KEYS
                       ) -> dict[str, np.ndarray]:
        """The matrices ``keys`` of one block at one point: its own where it declares them,
        the rest by central differences."""
        engine = engine_matrices(step, x, u)
        if engine is not None:
            return engine
        blk, li = step.block, step.leaf
        shapes = {"dy_dx": (blk.output_size(), x.size), "dy_du": (blk.output_size(), u.size),
                  "dx_dx": (x.size, x.size), "dx_du": (x.size, u.size)}
        J: dict[str, np.ndarray] = {}
        if li in self.exact:
            got = blk.jacobian(t, x.copy(), u.copy(), p.copy())
            for key, M in (got or {}).items():
                if key not in JACOBIAN_KEYS:
                    raise DiagramError(f"block {step.label!r}: jacobian() returned unknown key "
                                       f"{key!r}; use {', '.join(JACOBIAN_KEYS)}")
                A = np.asarray(M, dtype=float)
                if A.size == 0 and 0 in shapes[key]:
                    A = A.reshape(shapes[key])
                if A.shape != shapes[key]:
                    raise DiagramError(f"block {step.label!r}: jacobian()[{key!r}] has shape "
                                       f"{A.shape}, expected {shapes[key]}")
                J[key] = A
            if got is None:
                self.exact.discard(li)
        missing = [k for k in keys if k not in J and 0 not in shapes[k]]
        if missing:
            fd = finite_difference_jacobian(blk, t, x, u, p, self.eps)
            J.update({k: fd[k] for k in missing})
            self.exact.discard(li)
        for k in keys:
            if k not in J:
                J[k] = np.zeros(shapes[k])
        return J

    def __call__(self, t: float, X: np.ndarray, P: np.ndarray, d: np.ndarray | None = None,
                 *, pattern: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """``(dY_src/dv, dX'/dv)`` at (t, X) with ``v = [X, d]``: ``n + m`` columns, the
        states then the perturbations of the points' inputs (at ``d``, default zero)."""
        lay = self.plan.layout
        inj = self.zero if d is None else injection(self.plan, self.points, d)
        n, nv = self.n, self.n + self.m
        Y = np.zeros(lay.n_outputs)
        JY = np.zeros((lay.n_outputs, nv))
        JYs = np.zeros((lay.n_outputs, nv))
        JdX = np.zeros((n, nv))
        keep = self.keep[:, 0]
        self.used = set()

        def u_of(step: Step) -> tuple[np.ndarray, np.ndarray]:
            li = step.leaf
            u, Ju = Y[step.u], JY[step.u]
            if step.u.size != lay.gather[li].size:  # a step the engine added: no input
                return u, Ju
            if li in self.port_keep:
                u, Ju = u * self.port_keep[li][:, 0], Ju * self.port_keep[li]
            if li in inj.port_add:
                u = u + inj.port_add[li]
            if li in self.port_cols:
                Ju = Ju.copy()
                Ju[:, n:] += self.port_cols[li]
            return u, Ju

        def matrices(step: Step, x: np.ndarray, u: np.ndarray,
                     keys: tuple[str, ...]) -> dict[str, np.ndarray]:
            engine = engine_matrices(step, x, u)
            if engine is not None:
                return engine
            self.used.add(step.leaf)
            if pattern:
                ny = step.block.output_size()
                return {"dy_dx": np.ones((ny, x.size)), "dy_du": np.ones((ny, u.size)),
                        "dx_dx": np.ones((x.size, x.size)), "dx_du": np.ones((x.size, u.size))}
            return self.block_matrices(step, t, x, u, P[step.p], keys)

        for step in self.plan.output_steps:
            x = X[step.x]
            u, Ju = u_of(step)
            if not pattern:
                y = np.asarray(step.full_kernel(t, x, u, P[step.p]), dtype=float).reshape(-1)
            J = matrices(step, x, u, OUTPUT_KEYS)
            for pr in self.rows[step.index]:
                Jp = J["dy_du"][pr.rows][:, pr.umask] @ Ju[pr.umask]
                Jp[:, step.x] += J["dy_dx"][pr.rows]
                JYs[pr.out] = Jp
                JY[pr.out] = Jp * self.keep[pr.out] + np.concatenate(
                    [np.zeros((Jp.shape[0], n)), self.sig_cols[pr.out]], axis=1)
                if not pattern:
                    Y[pr.out] = y[pr.rows] * keep[pr.out] + inj.signal_add[pr.out]
        for step in self.plan.derivative_steps:
            x = X[step.x]
            u, Ju = u_of(step)
            J = matrices(step, x, u, STATE_KEYS)
            JdX[step.x] = J["dx_du"] @ Ju
            JdX[step.x, step.x] += J["dx_dx"]
        return JYs, JdX


def point_jacobian(plan: ExecutionPlan, t: float, X: np.ndarray, P: np.ndarray,
                   points: Points = NO_POINTS, *, d: np.ndarray | None = None,
                   exact: bool = True, eps: float = 1e-6
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                              dict[str, list[str]]]:
    """``A, B, C, D`` of the map from the points' inputs (and the states) to their outputs
    (and the derivatives) at ``(t, X, P)``, and the Jacobian sources (see
    :attr:`DiagramJacobian.sources`)."""
    dj = DiagramJacobian(plan, points, exact=exact, eps=eps)
    JYs, JdX = dj(t, np.asarray(X, dtype=float), P, d)
    n = dj.n
    C = JYs[points.outputs]
    return JdX[:, :n], JdX[:, n:], C[:, :n], C[:, n:], dj.sources


def engine_matrices(step: Step, x: np.ndarray, u: np.ndarray) -> dict[str, np.ndarray] | None:
    """The matrices of a step the engine adds for hybrid time, or ``None`` for a block's own
    step: a discrete leaf's held outputs between hits (``y = x_held``: identity, no input)
    and the zero derivatives of its discrete states and held outputs. Its block's own
    ``jacobian()`` describes its live outputs and would have the wrong sizes here."""
    if step.kernel is held_outputs_into:
        n = x.size
        return {"dy_dx": np.eye(n), "dy_du": np.zeros((n, u.size)),
                "dx_dx": np.zeros((0, n)), "dx_du": np.zeros((0, u.size))}
    if step.kernel is zero_derivatives_into:
        n = x.size
        return {"dy_dx": np.zeros((0, n)), "dy_du": np.zeros((0, u.size)),
                "dx_dx": np.zeros((n, n)), "dx_du": np.zeros((n, u.size))}
    return None


def jacobian_pattern(plan: ExecutionPlan) -> np.ndarray:
    """The structural pattern of ``dX'/dX`` (bool, ``n x n``) the wiring implies."""
    dj = DiagramJacobian(plan)
    lay = plan.layout
    _, JdX = dj(0.0, np.zeros(lay.n_states), np.zeros(lay.n_params), pattern=True)
    return JdX[:, :lay.n_states] != 0.0


def state_jacobian(plan: ExecutionPlan, P: np.ndarray, *, sparse: bool = False
                   ) -> StateJacobian:
    """``jac(t, x) -> dX'/dX`` for parameter vector ``P``: what scipy's Radau, BDF and LSODA
    take as ``jac`` (a CSC matrix with ``sparse``).

    Every block the derivatives depend on should declare its Jacobian (:func:`all_exact`).
    The first call goes through :class:`DiagramJacobian`, which checks each block's matrices
    (and differentiates the others). The later calls, which the implicit solvers make
    hundreds of times a run, write each block's matrices into the sparse coupling of the
    right-hand side's signals, ``Y = Gyy Y + Gyx X`` and ``X' = Gxy Y + Gxx X``, by index
    arrays made once, and eliminate ``Y``: ``A = Gxx + Gxy (I - Gyy)^-1 Gyx``
    (:class:`~blocksim.analysis.coupling.StateJacobian`; a solver loop binds the run's
    compiled outputs and elimination with its ``with_outputs``).
    """
    return StateJacobian(plan, P, DiagramJacobian(plan), engine_matrices, OUTPUT_KEYS,
                         STATE_KEYS, sparse=sparse)


#: scipy's solvers that use a Jacobian.
IMPLICIT = ("Radau", "BDF", "LSODA")
_SOLVER_INFO: WeakKeyDictionary[ExecutionPlan, tuple[np.ndarray, bool]] = WeakKeyDictionary()


def solver_jacobian(plan: ExecutionPlan, P: np.ndarray, method: str) -> dict[str, object]:
    """What an implicit scipy solver gets: ``{"jac": fn}`` when every block the derivatives
    depend on declares its Jacobian (``fn`` returns a CSC matrix for Radau and BDF when the
    pattern is sparse, else an array), otherwise ``{"jac_sparsity": pattern}`` for Radau and
    BDF when the graph's pattern is sparse (scipy then groups its difference columns), else
    nothing."""
    if method not in IMPLICIT or plan.layout.n_states == 0:
        return {}
    known = _SOLVER_INFO.get(plan)
    if known is None:  # the plan's alone: found once per plan
        known = _SOLVER_INFO[plan] = (jacobian_pattern(plan), all_exact(plan))
    pattern, exact = known
    sparse = method != "LSODA" and pattern.mean() <= 0.5 and pattern.shape[0] >= 8
    if exact:
        return {"jac": state_jacobian(plan, P, sparse=sparse)}
    return {"jac_sparsity": pattern} if sparse else {}


def all_exact(plan: ExecutionPlan) -> bool:
    """Whether every block the derivatives depend on declares its Jacobian."""
    leaves = {s.leaf for s in plan.rhs_output_steps} | {s.leaf for s in plan.derivative_steps}
    return all(declares_jacobian(plan.layout.blocks[li]) for li in leaves)


__all__ = ["IMPLICIT", "NO_POINTS", "DiagramJacobian", "all_exact", "declares_jacobian",
           "jacobian_pattern", "point_jacobian", "solver_jacobian", "state_jacobian"]
