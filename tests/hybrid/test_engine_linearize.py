"""Linearisation of sampled diagrams: a purely discrete single-rate diagram gives a
``control.StateSpace`` with ``dt``; a mixed or multi-rate one is refused, its blocks named."""

from __future__ import annotations

import numpy as np
import pytest

import blocksim as bs
from blocksim.analysis import linearize
from blocksim.errors import DiagramError
from blocksim.model.block import Block
from blocksim.model.ports import Port
from blocksim.model.sample import discrete


class DSS1(Block):
    """``x[k+1] = a x + b u``, ``y = c x + d u``."""

    def __init__(self, a: float, b: float, c: float, d: float, Ts: float):
        super().__init__(inputs={"u": Port()}, outputs={"y": Port()}, n_states=1,
                         params={"a": a, "b": b, "c": c, "d": d})
        self.sample_time = discrete(Ts)

    @staticmethod
    def outputs(t, x, u, p):
        return (p[2] * x[0] + p[3] * u[0],)

    @staticmethod
    def update(t, x, u, p):
        return (p[0] * x[0] + p[1] * u[0],)


class Lag(Block):
    def __init__(self):
        super().__init__(inputs={"u": Port()}, outputs={"y": Port(reads=())}, n_states=1)

    @staticmethod
    def outputs(t, x, u, p):
        return (x[0],)

    @staticmethod
    def derivatives(t, x, u, p):
        return (u[0] - x[0],)


def chain(second_period: float = 0.1) -> bs.Diagram:
    d = bs.Diagram("chain")
    d.add("f", DSS1(0.5, 1.0, 2.0, 0.25, 0.1))
    d.add("g", DSS1(0.9, 0.1, 1.0, 0.0, second_period))
    d.expose_input("r", "f.u")
    d.connect("f.y", "g.u")
    return d


def test_a_discrete_single_rate_diagram_linearises_with_dt():
    sys_ = linearize(chain(), inputs=["r"], outputs=["g.y", "f.y"])
    assert sys_.dt == 0.1
    assert list(sys_.state_labels) == ["f.x[0]", "g.x[0]"]
    # x_f' = 0.5 x_f + r; x_g' = 0.9 x_g + 0.1 (2 x_f + 0.25 r); y_g = x_g; y_f = 2 x_f + r/4
    np.testing.assert_allclose(sys_.A, [[0.5, 0.0], [0.2, 0.9]], atol=1e-9)
    np.testing.assert_allclose(sys_.B, [[1.0], [0.025]], atol=1e-9)
    np.testing.assert_allclose(sys_.C, [[0.0, 1.0], [2.0, 0.0]], atol=1e-9)
    np.testing.assert_allclose(sys_.D, [[0.0], [0.25]], atol=1e-9)


def test_mixed_and_multi_rate_diagrams_are_refused_naming_the_blocks():
    with pytest.raises(DiagramError, match=r"period 0.1 s.*: f; .*period 0.2 s.*: g"):
        linearize(chain(0.2), inputs=["r"], outputs=["g.y"])
    d = chain()
    d.add("plant", Lag())
    d.connect("g.y", "plant.u")
    with pytest.raises(DiagramError, match=r"continuous: plant"):
        linearize(d, inputs=["r"], outputs=["plant.y"])
