"""Diagrams of python-control's own examples and tests, built from blocksim blocks."""

from __future__ import annotations

import control
import numpy as np

import blocksim as bs
from blocksim.library import LTI, Expression, Gain, Integrator, Step, Sum

# examples/pvtol-nested.py: planar VTOL, inner (roll) and outer (lateral) loops.
M, J, R, G, C = 4.0, 0.0475, 0.25, 9.8, 0.05
PI = control.tf([R], [J, 0, 0])  # inner loop process (roll)
PO = control.tf([1], [M, C, 0])  # outer loop process (position)
CI = 200 * control.tf([1, 2], [1, 50])  # lead compensator, inner
CO = -2 * control.tf([1, 0.3], [1, 10])  # lead compensator, outer
HI = control.parallel(control.feedback(CI, PI), -M * G * control.feedback(CI * PI, 1))


def ring(n: int) -> bs.Diagram:
    """n integrators in a ring through an expression each: a sparse Jacobian whose
    Expression blocks are differenced."""
    d = bs.Diagram("ring")
    for k in range(n):
        d.add(f"i{k}", Integrator(x0=0.1 * k))
        d.add(f"f{k}", Expression("-x + 0.5*sin(v)", inputs={"x": 1, "v": 1}))
    for k in range(n):
        d.connect(f"i{k}.y -> f{k}.x")
        d.connect(f"i{(k - 1) % n}.y -> f{k}.v")
        d.connect(f"f{k}.y -> i{k}.u")
    return d


def pvtol_nested() -> bs.Diagram:
    """``r -> (+-) -> Co -> v1 -> (+-) -> Ci -> u1 -> Pi -> theta``; force ``u1 - m g theta``
    drives ``Po -> x``, fed back to the outer sum."""
    d = bs.Diagram("pvtol_nested")
    d.add("r", Step(t_step=1.0))
    d.add("eo", Sum("+-"))
    d.add("co", LTI(CO))
    d.add("ei", Sum("+-"))
    d.add("ci", LTI(CI))
    d.add("pi", LTI(PI))
    d.add("mg", Gain(-M * G))
    d.add("force", Sum("++"))
    d.add("po", LTI(PO))
    for w in ("r.y -> eo.u1", "po.y -> eo.u2", "eo.y -> co.u", "co.y -> ei.u1",
              "pi.y -> ei.u2", "ei.y -> ci.u", "ci.y -> pi.u", "pi.y -> mg.u",
              "ci.y -> force.u1", "mg.y -> force.u2", "force.y -> po.u"):
        d.connect(w)
    return d


# margin_test.py's fixture: a lightly damped loop with three gain crossovers (its
# stability_margins reference: gm 2.2716, pm 97.5941, sm 0.5591, wpc 10.0053, wgc 0.0850,
# wms 9.9918).
S = control.TransferFunction.s
MARGIN_LOOP = ((8.75 * (4 * S**2 + 0.4 * S + 1)) / ((100 * S + 1) * (S**2 + 0.22 * S + 1))
               / (S**2 / 10.0**2 + 2 * 0.04 * S / 10.0 + 1))
MARGIN_REF = (2.2716, 97.5941, 0.5591, 10.0053, 0.0850, 9.9918)


def unity_loop(plant, ctrl_gain: float = 1.0) -> bs.Diagram:
    """``r -> (+-) -> k -> u -> plant -> y``, unity negative feedback."""
    d = bs.Diagram("unity")
    d.add("r", Step(t_step=1.0))
    d.add("e", Sum("+-"))
    d.add("k", Gain(ctrl_gain))
    d.add("plant", LTI(plant))
    for w in ("r.y -> e.u1", "plant.y -> e.u2", "e.y -> k.u", "k.y -> plant.u"):
        d.connect(w)
    return d


# interconnect_test.py::test_interconnect_implicit: a 2 x 2 plant P under a PI controller in
# each channel, unity negative feedback. The random plant and gains of the test are fixed here.
P_A = np.array([[-1.0, 0.4], [-0.3, -2.0]])
P_B = np.array([[1.0, 0.2], [0.0, 1.0]])
P_C = np.array([[1.0, 0.0], [0.3, 1.0]])
KP, KI = 3.0, 2.0


def pi_controller(dim: int) -> control.StateSpace:
    """The test's controller, ``kp`` in every entry plus ``ki / s`` on the diagonal, as state
    space (``x' = e``, ``u = ki x + kp 1 1' e``: no MIMO tf conversion without slycot)."""
    return control.ss(np.zeros((dim, dim)), np.eye(dim), KI * np.eye(dim),
                      KP * np.ones((dim, dim)))


def mimo_pi_loop() -> tuple[bs.Diagram, control.StateSpace, control.StateSpace]:
    """The diagram, P and C (as state space)."""
    P = control.ss(P_A, P_B, P_C, np.zeros((2, 2)))
    Cs = pi_controller(2)
    d = bs.Diagram("mimo_pi")
    d.add("r", Step(t_step=1.0, final=[0.0, 0.0]))
    d.add("e", Sum("+-", shape=2))
    d.add("c", LTI(A=Cs.A, B=Cs.B, C=Cs.C, D=Cs.D))
    d.add("p", LTI(A=P_A, B=P_B, C=P_C, D=np.zeros((2, 2))))
    for w in ("r.y -> e.u1", "p.y -> e.u2", "e.y -> c.u", "c.y -> p.u"):
        d.connect(w)
    return d, P, Cs


def freq(sys, w: np.ndarray) -> np.ndarray:
    """The frequency response at ``w`` as an array ``(outputs, inputs, len(w))``."""
    return np.asarray(sys(1j * w)).reshape(sys.noutputs, sys.ninputs, w.size)
