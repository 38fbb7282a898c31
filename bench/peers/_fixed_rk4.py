"""Classic fixed-step RK4 as a ``scipy.integrate.OdeSolver``, for the peers that integrate
through ``solve_ivp`` only (bdsim, python-control): ``solve_ivp(..., method=FixedRK4,
first_step=dt)`` is how their users get a fixed-step RK4 run.

Four RHS evaluations per step, as in every other RK4 of the benchmark: the derivative at the
end of a step is kept as the first stage of the next (and serves the dense output). Step ends
are computed from the step index (``t0 + n h``), so the grid does not drift by round-off.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import DenseOutput, OdeSolver


class FixedRK4(OdeSolver):
    """RK4 with the constant step ``first_step`` (required); the last step ends on ``t_bound``."""

    def __init__(self, fun, t0, y0, t_bound, vectorized=False, first_step=None, **extraneous):
        if first_step is None or not first_step > 0:
            raise ValueError("FixedRK4 needs first_step = the fixed step (> 0)")
        # extraneous: rtol/atol/max_step that callers pass to every method; RK4 ignores them.
        super().__init__(fun, t0, y0, t_bound, vectorized, support_complex=False)
        self.h = float(first_step)
        self.t_start = float(t0)
        self.steps = 0  # not self.n: OdeSolver keeps the system size there
        self.f = self.fun(self.t, self.y)
        self.y_old: np.ndarray | None = None
        self.f_old: np.ndarray | None = None

    def _step_impl(self):
        t, y, h = self.t, self.y, self.h
        t_new = self.t_start + (self.steps + 1) * h * self.direction
        if self.direction * (t_new - self.t_bound) > -1e-9 * h:
            t_new = self.t_bound
        hs = t_new - t
        k1 = self.f
        k2 = self.fun(t + 0.5 * hs, y + 0.5 * hs * k1)
        k3 = self.fun(t + 0.5 * hs, y + 0.5 * hs * k2)
        k4 = self.fun(t + hs, y + hs * k3)
        self.y_old, self.f_old = y, k1
        self.y = y + hs / 6.0 * (k1 + 2.0 * (k2 + k3) + k4)
        self.t = t_new
        self.f = self.fun(t_new, self.y)
        self.steps += 1
        return True, None

    def _dense_output_impl(self):
        assert self.y_old is not None and self.f_old is not None
        return _Hermite(self.t_old, self.t, self.y_old, self.y, self.f_old, self.f)


class _Hermite(DenseOutput):
    """Cubic Hermite interpolation over one step (exact at both ends)."""

    def __init__(self, t_old, t, y0, y1, f0, f1):
        super().__init__(t_old, t)
        self.h = t - t_old
        self.y0, self.y1, self.f0, self.f1 = y0, y1, f0, f1

    def _call_impl(self, t):
        s = (np.asarray(t) - self.t_old) / self.h
        h00 = 2 * s**3 - 3 * s**2 + 1
        h10 = s**3 - 2 * s**2 + s
        h01 = -2 * s**3 + 3 * s**2
        h11 = s**3 - s**2
        if np.ndim(s) == 0:
            return (h00 * self.y0 + h10 * self.h * self.f0 + h01 * self.y1
                    + h11 * self.h * self.f1)
        return (np.outer(self.y0, h00) + np.outer(self.f0, h10 * self.h)
                + np.outer(self.y1, h01) + np.outer(self.f1, h11 * self.h))


class FixedRK4Ode:
    """Classic RK4 with the ``scipy.integrate.ode`` interface that SimuPy's
    ``BlockDiagram.simulate(integrator_class=...)`` requires (``set_integrator(dt=...)``,
    ``set_initial_value``, ``set_solout``, ``integrate``, ``successful``, ``t``, ``y``).

    The solout callback is called after every step, as ``ode``'s dopri5 does; returning -1
    from it stops the integration there (SimuPy's event handling).
    """

    def __init__(self, f):
        self.f = f
        self.dt = 0.0
        self.t = 0.0
        self.t_start = 0.0
        self.steps = 0
        self.y = np.zeros(0)
        self._solout = None
        self._ok = True

    def set_integrator(self, dt: float = 0.0, **ignored):
        """``dt``: the fixed step (required, > 0); other options are ignored."""
        if not dt > 0:
            raise ValueError("FixedRK4Ode needs dt > 0")
        self.dt = float(dt)
        return self

    def set_initial_value(self, y, t: float = 0.0):
        self.y = np.asarray(y, dtype=float).reshape(-1).copy()
        self.t = self.t_start = float(t)
        self.steps = 0
        return self

    def set_solout(self, solout):
        self._solout = solout

    def successful(self) -> bool:
        return self._ok

    def integrate(self, t_target: float):
        f, h = self.f, self.dt
        snap = 1e-9 * h  # a mesh time within round-off of a step end is that step end
        while self.t < t_target - snap:
            t, y = self.t, self.y
            t_new = self.t_start + (self.steps + 1) * h
            if t_new > t_target - snap:
                t_new = t_target
            hs = t_new - t
            k1 = np.asarray(f(t, y)).reshape(-1)
            k2 = np.asarray(f(t + 0.5 * hs, y + 0.5 * hs * k1)).reshape(-1)
            k3 = np.asarray(f(t + 0.5 * hs, y + 0.5 * hs * k2)).reshape(-1)
            k4 = np.asarray(f(t + hs, y + hs * k3)).reshape(-1)
            self.y = y + hs / 6.0 * (k1 + 2.0 * (k2 + k3) + k4)
            self.t = t_new
            self.steps += 1
            if self._solout is not None and self._solout(self.t, self.y) == -1:
                break
        return self.y
