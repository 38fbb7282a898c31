"""Batch forms of the AHV blocks' kernels (see :mod:`blocksim.batch.forms`).

The kernels of these blocks branch on values (is a disturbance acting? is ``B`` singular? has
the disturbance switched on?) or solve linear systems, so the engine cannot run them on rows
unchanged. Their batch forms here call the same generated model functions
(:mod:`ahv_blocks._model_generated` works on rows: ``x`` of shape (7, N)), replace each branch
by a mask over the variants and each solve by one batched solve. The engine checks every form
against its kernel on a probe before it uses it.
"""

from __future__ import annotations

import numpy as np

from blocksim.batch import register_batch_form

from . import _model_generated as G
from . import model as M
from .decoupling import Decoupling
from .disturbances import ChannelDisturbance, UncertaintySchedule
from .plant import N_P, N_UNC, ChannelLinearization, LumpedDisturbance, Plant


def _rows(values: tuple, n: int) -> np.ndarray:
    """A generated function's tuple of rows (or constants) as an array (len, n)."""
    out = np.empty((len(values), n))
    for i, v in enumerate(values):
        out[i] = v
    return out


def _matrices(flat: tuple, n: int, k: int) -> np.ndarray:
    """A row-major k x k matrix given as k*k rows over the batch: shape (n, k, k)."""
    return _rows(flat, n).T.reshape(n, k, k)


# -- the plant ------------------------------------------------------------------------------------
def _true_params(u: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Rows of the true parameters ``p0 (1 + delta)`` (Plant._true_params over a batch).

    ``mode`` and ``uncertain`` fix the block's input layout, so all variants share them.
    """
    p0 = p[2:2 + N_P]
    if p[1][0] < 0.5:
        return p0
    k = 9 if p[0][0] > 0.5 else 2
    pt = p0.copy()
    pt[:N_UNC] = p0[:N_UNC] * (1.0 + u[k:k + N_UNC])
    return pt


def _xdot(t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Plant._xdot over a batch: the channel-level disturbance solved for the variants on
    which it acts."""
    n = x.shape[1]
    f = _rows(G.rhs(x, u, _true_params(u, p)), n)
    mode = p[0][0]
    if mode > 1.5:
        return f + u[2:9]
    if mode > 0.5:
        d = u[2:9]
        cols = np.flatnonzero(np.any(d != 0.0, axis=0))
        if cols.size:
            J = _matrices(G.channel_jacobian(x[:, cols], p[2:2 + N_P][:, cols]), cols.size, 7)
            f[:, cols] += np.linalg.solve(J, d[:, cols].T[..., None])[..., 0].T
    return f


def _plant_outputs(t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> tuple:
    mach = x[0] / M.speed_of_sound(x[4])
    return (*x, *G.aero(x, u, _true_params(u, p)), mach, *_xdot(t, x, u, p))


def _plant_state_outputs(t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> tuple:
    return (*x, x[0] / M.speed_of_sound(x[4]))


register_batch_form(Plant.outputs, _plant_outputs)
register_batch_form(Plant.derivatives, _xdot)
register_batch_form(Plant.state_outputs, _plant_state_outputs)


# -- channel linearisation and its ground truth ------------------------------------------------
def _channel_terms(t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> tuple:
    return G.channel_terms(u, p)


def _lumped(t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
    n = u.shape[1]
    xs = u[0:7]
    J = _matrices(G.channel_jacobian(xs, p), n, 7)
    ct = _rows(G.channel_terms(xs, p), n)
    b0, b1 = u[14], u[15]
    top_v = ct[7] + ct[9] * b0 + ct[10] * b1
    top_h = ct[8] + ct[11] * b0 + ct[12] * b1
    nominal = np.stack([ct[1], ct[2], top_v, ct[4], ct[5], ct[6], top_h])
    return np.einsum("nij,jn->in", J, u[7:14]) - nominal


register_batch_form(ChannelLinearization.outputs, _channel_terms)
register_batch_form(LumpedDisturbance.outputs, _lumped)


# -- decoupling -----------------------------------------------------------------------------------
def _condition_rows(b00: np.ndarray, b01: np.ndarray, b10: np.ndarray,
                    b11: np.ndarray) -> np.ndarray:
    """:func:`ahv_blocks.decoupling.condition_2x2` over rows (inf where singular)."""
    fro2 = b00 * b00 + b01 * b01 + b10 * b10 + b11 * b11
    det = np.abs(b00 * b11 - b01 * b10)
    disc = np.sqrt(np.maximum(fro2 * fro2 - 4.0 * det * det, 0.0))
    smax2 = 0.5 * (fro2 + disc)
    with np.errstate(divide="ignore", invalid="ignore"):
        smin2 = det * det / smax2
        cond = np.sqrt(smax2 / smin2)
    return np.where(det == 0.0, np.inf, cond)


def _decouple(t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> tuple:
    b00, b01, b10, b11 = u[4], u[5], u[6], u[7]
    r0 = u[0] - u[2]
    r1 = u[1] - u[3]
    det = b00 * b11 - b01 * b10
    ok = _condition_rows(b00, b01, b10, b11) <= p[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        return (np.where(ok, (b11 * r0 - b01 * r1) / det, np.nan),
                np.where(ok, (b00 * r1 - b10 * r0) / det, np.nan))


register_batch_form(Decoupling.outputs, _decouple)


# -- disturbance and uncertainty schedules --------------------------------------------------------
def _disturbance_into(t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray,
                      y: np.ndarray) -> None:
    on = t >= p[0]
    for i in range(7):
        acc = 0.0
        for j in range(2):
            k = 2 * i + j
            acc = acc + p[2 + k] * np.sin(p[16 + k] * t + p[30 + k])
        y[i] = np.where(on, p[1] * acc, 0.0)


def _uncertainty_into(t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray,
                      y: np.ndarray) -> None:
    on = t >= p[2]
    a = p[0] * 0.01 * np.sin(p[1] * t + p[3])
    for i in range(N_UNC):
        y[i] = np.where(on, p[21 + i] + a * p[4 + i], 0.0)


register_batch_form(ChannelDisturbance.outputs_into, _disturbance_into)
register_batch_form(UncertaintySchedule.outputs_into, _uncertainty_into)
