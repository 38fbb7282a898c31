"""Small diagrams with known analytic solutions, shared by the engine tests."""

from __future__ import annotations

import blocksim as bs
from blocksim.library import Gain, Integrator


def decay_diagram(x0: float = 1.0) -> bs.Diagram:
    """``x' = -x`` from an Integrator and a Gain of -1; ``x(t) = x0 exp(-t)``."""
    d = bs.Diagram("decay")
    d.add("x", Integrator(x0=x0))
    d.add("k", Gain(-1.0))
    d.connect("x.y -> k.u")
    d.connect("k.y -> x.u")
    return d


def oscillator_diagram(w: float = 2.0) -> bs.Diagram:
    """Harmonic oscillator ``p'' = -w^2 p`` from two Integrators and a Gain.

    ``p(0) = 1, v(0) = 0``, so ``p = cos(w t)`` and ``v = -w sin(w t)``.
    """
    d = bs.Diagram("oscillator")
    d.add("p", Integrator(x0=1.0))
    d.add("v", Integrator(x0=0.0))
    d.add("k", Gain(-w * w))
    d.connect("v.y -> p.u")
    d.connect("p.y -> k.u")
    d.connect("k.y -> v.u")
    return d
