"""The block test harness (blocksim.testing): evaluation, and that each check catches faults."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from blocksim import Block, Port
from blocksim.library import Gain, Integrator, Sum
from blocksim.testing import (
    FeedthroughWarning,
    check_block,
    check_feedthrough,
    check_jacobian,
    check_pure,
    check_shapes,
    evaluate_block,
    finite_difference_jacobian,
)


# -- blocks used as specimens ---------------------------------------------------------------
class TD(Block):
    """A tracking differentiator (two states, outputs read the state only), with a Jacobian."""

    def __init__(self, G: float = 5.0, a1: float = 3.0, a2: float = 3.0, b1: float = 1.0,
                 b2: float = 1.0):
        super().__init__(inputs={"r": Port()},
                         outputs={"x1": Port(reads=()), "x2": Port(reads=())},
                         n_states=2, params={"G": G, "a1": a1, "a2": a2, "b1": b1, "b2": b2})

    @staticmethod
    def outputs(t, x, u, p):
        return x[0], x[1]

    @staticmethod
    def derivatives(t, x, u, p):
        G, a1, a2, b1, b2 = p[0], p[1], p[2], p[3], p[4]
        return x[1], -G * G * (a1 * np.arcsinh(b1 * (x[0] - u[0])) + a2 * np.arcsinh(b2 * x[1] / G))

    def jacobian(self, t, x, u, p):
        G, a1, a2, b1, b2 = p
        s1 = a1 * b1 / np.sqrt(1 + (b1 * (x[0] - u[0])) ** 2)
        s2 = a2 * b2 / G / np.sqrt(1 + (b2 * x[1] / G) ** 2)
        return {"dy_dx": np.eye(2), "dy_du": np.zeros((2, 1)),
                "dx_dx": np.array([[0.0, 1.0], [-G * G * s1, -G * G * s2]]),
                "dx_du": np.array([[0.0], [G * G * s1]])}


class HiddenFeedthrough(Block):
    """Declares that ``y`` reads nothing, but uses ``u``: the fault check_feedthrough exists for."""

    def __init__(self):
        super().__init__(inputs={"u": Port()}, outputs={"y": Port(reads=())}, n_states=1)

    @staticmethod
    def outputs(t, x, u, p):
        return (x[0] + 0.5 * u[0],)

    @staticmethod
    def derivatives(t, x, u, p):
        return (u[0],)


class PartlyHidden(Block):
    """Two inputs; ``y`` declares it reads ``a`` only but also uses ``b``."""

    def __init__(self):
        super().__init__(inputs={"a": Port(), "b": Port((2,))}, outputs={"y": Port(reads=("a",))})

    @staticmethod
    def outputs(t, x, u, p):
        return (u[0] + 1e-3 * u[2],)


class OverDeclared(Block):
    """Declares that ``y`` reads ``u`` but never uses it: legal, but reported as a warning."""

    def __init__(self):
        super().__init__(inputs={"u": Port()}, outputs={"y": Port()}, n_states=1, x0=[2.0])

    @staticmethod
    def outputs(t, x, u, p):
        return (3.0 * x[0],)

    @staticmethod
    def derivatives(t, x, u, p):
        return (u[0] - x[0],)


class WrongOutputSize(Block):
    """Declares a (2,) output and returns three numbers."""

    def __init__(self):
        super().__init__(inputs={"u": Port()}, outputs={"y": Port((2,))})

    @staticmethod
    def outputs(t, x, u, p):
        return u[0], 2 * u[0], 3 * u[0]


class WrongStateSize(Block):
    """Declares two states and returns one derivative."""

    def __init__(self):
        super().__init__(outputs={"y": Port(reads=())}, n_states=2)

    @staticmethod
    def outputs(t, x, u, p):
        return (x[0],)

    @staticmethod
    def derivatives(t, x, u, p):
        return (-x[0],)


class WrongJacobian(Block):
    """``y = 3 u`` but the Jacobian says 2."""

    def __init__(self, reported: float = 2.0, key: str = "dy_du", shape: tuple = (1, 1)):
        super().__init__(inputs={"u": Port()}, outputs={"y": Port()})
        self._reported, self._key, self._shape = reported, key, shape

    @staticmethod
    def outputs(t, x, u, p):
        return (3.0 * u[0],)

    def jacobian(self, t, x, u, p):
        return {self._key: np.full(self._shape, self._reported)}


class WrongStateJacobian(TD):
    """The TD with a sign error in one entry of ``dx_dx``."""

    def jacobian(self, t, x, u, p):
        J = super().jacobian(t, x, u, p)
        J["dx_dx"] = J["dx_dx"].copy()
        J["dx_dx"][1, 1] *= -1.0
        return J


class WritesIntoInput(Block):
    """Scales its input in place (would corrupt the engine's buffers)."""

    def __init__(self):
        super().__init__(inputs={"u": Port((2,))}, outputs={"y": Port((2,))})

    @staticmethod
    def outputs(t, x, u, p):
        u *= 2.0
        return u


class Counter(Block):
    """Keeps hidden Python-side state: a different answer on every call."""

    def __init__(self):
        super().__init__(outputs={"y": Port(reads=())})
        self._n = [0]
        n = self._n

        def out(t, x, u, p):
            n[0] += 1
            return (float(n[0]),)

        self._out = out

    def output_function(self):
        return self._out


class BadFlag(Block):
    """A bool port that outputs 0.5."""

    def __init__(self):
        super().__init__(outputs={"on": Port(dtype="bool", reads=())})

    @staticmethod
    def outputs(t, x, u, p):
        return (0.5,)


class AlwaysNaN(Block):
    """Never finite: the feedthrough check cannot say anything and must say so."""

    def __init__(self):
        super().__init__(inputs={"u": Port()}, outputs={"y": Port(reads=())})

    @staticmethod
    def outputs(t, x, u, p):
        return (np.nan,)


# -- evaluate_block ---------------------------------------------------------------------------
def test_evaluate_block_returns_outputs_by_port_with_declared_shapes():
    y, dx = evaluate_block(Gain([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]), u={"u": [1.0, -1.0]})
    assert set(y) == {"y"}
    assert y["y"].shape == (3,)
    np.testing.assert_array_equal(y["y"], [-1.0, -1.0, -1.0])
    assert dx.shape == (0,)

    y, dx = evaluate_block(Integrator(x0=np.arange(6.0).reshape(2, 3)), u=np.ones(6))
    assert y["y"].shape == (2, 3)
    np.testing.assert_array_equal(y["y"], np.arange(6.0).reshape(2, 3))
    np.testing.assert_array_equal(dx, np.ones(6))


def test_evaluate_block_state_inputs_params_and_time():
    td = TD()
    y, dx = evaluate_block(td, t=3.0, x=[1.0, 2.0], u={"r": 0.5})
    assert y["x1"].shape == () and float(y["x1"]) == 1.0 and float(y["x2"]) == 2.0
    expected = -25.0 * (3 * np.arcsinh(0.5) + 3 * np.arcsinh(2.0 / 5.0))
    np.testing.assert_allclose(dx, [2.0, expected], rtol=1e-15)
    # Parameter override by name, then a full flat parameter vector.
    _, dx2 = evaluate_block(td, x=[1.0, 2.0], u=[0.5], p={"G": 2.0})
    assert dx2[1] == pytest.approx(-4.0 * (3 * np.arcsinh(0.5) + 3 * np.arcsinh(1.0)))
    _, dx3 = evaluate_block(td, x=[1.0, 2.0], u=[0.5], p=[2.0, 3.0, 3.0, 1.0, 1.0])
    np.testing.assert_array_equal(dx2, dx3)


def test_evaluate_block_missing_ports_are_zero_and_scalars_broadcast():
    s = Sum("+-", shape=3)
    y, _ = evaluate_block(s, u={"u1": 2.0})
    np.testing.assert_array_equal(y["y"], [2.0, 2.0, 2.0])
    y, _ = evaluate_block(s, u={"u1": [1.0, 2.0, 3.0], "u2": [1.0, 1.0, 1.0]})
    np.testing.assert_array_equal(y["y"], [0.0, 1.0, 2.0])


def test_evaluate_block_default_state_is_x0():
    y, _ = evaluate_block(Integrator(x0=4.5))
    assert float(y["y"]) == 4.5


def test_evaluate_block_rejects_bad_arguments_with_value_error():
    with pytest.raises(ValueError, match=r"no input port 'uu'.*'u'"):
        evaluate_block(Gain(2.0), u={"uu": 1.0})
    with pytest.raises(ValueError, match="3 elements"):
        evaluate_block(Gain(2.0, shape=2), u={"u": [1.0, 2.0, 3.0]})
    with pytest.raises(ValueError, match="x has 3 elements"):
        evaluate_block(TD(), x=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="no parameter 'gamma'"):
        evaluate_block(TD(), p={"gamma": 1.0})
    with pytest.raises(ValueError, match="u has 2 elements"):
        evaluate_block(Gain(2.0), u=[1.0, 2.0])


def test_evaluate_block_reports_wrong_output_size():
    with pytest.raises(AssertionError, match=r"returned 3 element\(s\).*have 2 in total"):
        evaluate_block(WrongOutputSize(), u={"u": 1.0})


# -- the checks pass on a correct block -------------------------------------------------------
def test_correct_block_passes_every_check():
    report = check_block(TD())
    assert report.jacobian_checked
    assert report.unused_feedthrough == []


def test_finite_difference_jacobian_of_a_linear_block_is_exact():
    g = Gain([[1.0, 2.0], [3.0, 4.0]])
    J = finite_difference_jacobian(g, 0.0, np.zeros(0), np.array([0.3, -0.7]), g.param_vector())
    np.testing.assert_allclose(J["dy_du"], [[1.0, 2.0], [3.0, 4.0]], rtol=1e-9)
    assert J["dy_dx"].shape == (2, 0) and J["dx_du"].shape == (0, 2)


# -- the checks catch faults ---------------------------------------------------------------------
def test_feedthrough_check_catches_output_using_undeclared_input():
    with pytest.raises(AssertionError) as err:
        check_feedthrough(HiddenFeedthrough())
    msg = str(err.value)
    assert "output 'y'" in msg and "input 'u'" in msg and "reads=()" in msg
    with pytest.raises(AssertionError):
        check_block(HiddenFeedthrough())


def test_feedthrough_check_catches_one_hidden_input_among_several():
    with pytest.raises(AssertionError, match=r"output 'y' is declared not to read input 'b'"):
        check_feedthrough(PartlyHidden())


def test_over_declared_feedthrough_is_a_warning_not_a_failure():
    with pytest.warns(FeedthroughWarning, match=r"output 'y' is declared to read input 'u'"):
        unused = check_feedthrough(OverDeclared())
    assert unused == [("y", "u")]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # warn_unused=False must not warn at all
        assert check_feedthrough(OverDeclared(), warn_unused=False) == [("y", "u")]
        report = check_block(OverDeclared(), warn_unused=False)
    assert report.unused_feedthrough == [("y", "u")]


def test_shape_check_catches_wrong_output_size():
    with pytest.raises(AssertionError, match=r"WrongOutputSize.*returned 3.*have 2"):
        check_shapes(WrongOutputSize())
    with pytest.raises(AssertionError):
        check_block(WrongOutputSize())


def test_shape_check_catches_wrong_derivative_size():
    with pytest.raises(AssertionError, match=r"derivative function returned 1.*declares 2"):
        check_shapes(WrongStateSize())


def test_shape_check_catches_non_boolean_value_on_bool_port():
    with pytest.raises(AssertionError, match="bool output 'on'"):
        check_shapes(BadFlag())


def test_jacobian_check_catches_wrong_value():
    with pytest.raises(AssertionError) as err:
        check_jacobian(WrongJacobian())
    msg = str(err.value)
    assert "dy_du" in msg and "= 2" in msg and "give 3" in msg
    with pytest.raises(AssertionError):
        check_block(WrongJacobian())


def test_jacobian_check_catches_one_wrong_entry_of_a_state_matrix():
    with pytest.raises(AssertionError, match=r"\['dx_dx'\]\[1, 1\]"):
        check_jacobian(WrongStateJacobian())


def test_jacobian_check_catches_wrong_shape_and_unknown_key():
    with pytest.raises(AssertionError, match=r"shape \(2, 2\), expected \(1, 1\)"):
        check_jacobian(WrongJacobian(3.0, shape=(2, 2)))
    with pytest.raises(AssertionError, match="unknown key"):
        check_jacobian(WrongJacobian(3.0, key="dydu"))


def test_jacobian_check_accepts_a_correct_jacobian_and_reports_absence():
    assert check_jacobian(WrongJacobian(3.0)) is True
    assert check_jacobian(OverDeclared()) is False


def test_purity_check_catches_in_place_writes_and_hidden_state():
    with pytest.raises(AssertionError, match="modified its argument u in place"):
        check_pure(WritesIntoInput())
    with pytest.raises(AssertionError, match="not repeatable"):
        check_pure(Counter())
    with pytest.raises(AssertionError):
        check_block(Counter())


def test_feedthrough_check_refuses_to_pass_silently_when_nothing_is_finite():
    with pytest.raises(AssertionError, match="no sample gave finite outputs"):
        check_feedthrough(AlwaysNaN())


def test_checks_are_deterministic_for_a_seed():
    # The same seed gives the same samples, so a failure is reproducible.
    msgs = []
    for _ in range(2):
        with pytest.raises(AssertionError) as err:
            check_block(HiddenFeedthrough(), seed=7)
        msgs.append(str(err.value))
    assert msgs[0] == msgs[1]


class BareScalar(Block):
    """Returns a bare float: outside the "tuples/arrays out" contract the compiled plan needs."""

    def __init__(self):
        super().__init__(inputs={"u": Port()}, outputs={"y": Port()}, n_states=1)

    @staticmethod
    def outputs(t, x, u, p):
        return 2.0 * u[0]

    @staticmethod
    def derivatives(t, x, u, p):
        return -x[0]


def test_shape_check_catches_bare_scalar_returns():
    with pytest.raises(AssertionError, match=r"output function returned a bare scalar.*\(value,\)"):
        check_shapes(BareScalar())

    class BareDerivative(BareScalar):
        @staticmethod
        def outputs(t, x, u, p):
            return (2.0 * u[0],)

    with pytest.raises(AssertionError, match="derivative function returned a bare scalar"):
        check_block(BareDerivative())


class FarFromZero(Block):
    """Defined only for x > 100 and r > 0 (a plant near a trim far from the origin)."""

    def __init__(self):
        super().__init__(inputs={"r": Port()}, outputs={"y": Port(reads=())}, n_states=1,
                         x0=[200.0])

    @staticmethod
    def outputs(t, x, u, p):
        return (np.sqrt(x[0] - 100.0),)

    @staticmethod
    def derivatives(t, x, u, p):
        return (np.log(u[0]) - x[0],)


def test_sampling_around_nominal_state_and_inputs():
    from blocksim.testing import samples

    rng = np.random.default_rng(0)
    pts = samples(FarFromZero(), rng, 4, x_scale=0.0, u_nominal={"r": 5.0}, u_scale=0.0)
    assert all(s.x[0] == 200.0 and s.u[0] == 5.0 for s in pts)
    pts = samples(FarFromZero(), rng, 50, x_scale=10.0, u_nominal={"r": 5.0}, u_scale=0.5)
    xs = np.array([s.x[0] for s in pts])
    assert xs.min() > 150.0 and xs.max() < 250.0 and xs.std() > 1.0  # centred on x0 = 200
    report = check_block(FarFromZero(), x_scale=10.0, u_nominal={"r": 5.0}, u_scale=0.5)
    assert report.unused_feedthrough == []
    with pytest.raises(ValueError, match="u_nominal names no input port 'rr'"):
        check_block(FarFromZero(), u_nominal={"rr": 5.0})
