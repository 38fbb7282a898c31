"""The affine maps of a state-space block, shared by the continuous and the discrete one.

``y = C x + D u`` and ``A x + B u`` (the derivative of a continuous system, the next state of
a discrete one), over the flat row-major matrices in ``p`` laid out as
:data:`STATE_SPACE_PARAMS`. Written as loops over ``p``: compiled, this is the fastest form;
on the plain path, for the small systems blocks usually are, it beats reshaping and matrix
products on tiny numpy arrays. In place (:attr:`blocksim.model.block.Block.outputs_into`),
because the sizes depend on the instance: they come from ``len(x)``, ``len(u)`` and
``len(y)``.
"""

from __future__ import annotations

from blocksim.model.params import ANY_SIZE, ParamLayout

#: ``A``, ``B``, ``C``, ``D`` flattened row-major, in that order.
STATE_SPACE_PARAMS = ParamLayout(A=ANY_SIZE, B=ANY_SIZE, C=ANY_SIZE, D=ANY_SIZE)
(P_SS_A,) = STATE_SPACE_PARAMS.offsets()


def state_space_outputs_into(t, x, u, p, y):  # noqa: ANN001, ANN201 - a kernel (numba's subset)
    """``y = C x + D u``."""
    n = len(x)
    m = len(u)
    q = len(y)
    c0 = P_SS_A + n * n + n * m
    d0 = c0 + q * n
    for r in range(q):
        acc = 0.0
        for j in range(n):
            acc += p[c0 + r * n + j] * x[j]
        for j in range(m):
            acc += p[d0 + r * m + j] * u[j]
        y[r] = acc


def state_space_states_into(t, x, u, p, out):  # noqa: ANN001, ANN201 - a kernel
    """``out = A x + B u``: ``x'`` of a continuous system, ``x[k+1]`` of a discrete one."""
    n = len(x)
    m = len(u)
    b0 = P_SS_A + n * n
    for r in range(n):
        acc = 0.0
        for j in range(n):
            acc += p[P_SS_A + r * n + j] * x[j]
        for j in range(m):
            acc += p[b0 + r * m + j] * u[j]
        out[r] = acc


__all__ = ["P_SS_A", "STATE_SPACE_PARAMS", "state_space_outputs_into",
           "state_space_states_into"]
