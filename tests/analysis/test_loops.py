"""Loop transfers, sensitivities and margins at analysis points, against python-control."""

from __future__ import annotations

import math
from pathlib import Path

import control
import numpy as np
import pytest

import blocksim as bs
from blocksim.analysis.loops import complementary_sensitivity, loop_transfer, sensitivity
from blocksim.analysis.margins import connected_part, loop_margins
from blocksim.files import load_file
from tests.analysis.cases import (
    CI,
    CO,
    HI,
    MARGIN_LOOP,
    MARGIN_REF,
    PI,
    PO,
    freq,
    mimo_pi_loop,
    pvtol_nested,
    unity_loop,
)

ROOT = Path(__file__).resolve().parents[2]
SERVO = ROOT / "diagrams" / "example_servo.toml"
W = np.logspace(-3, 3, 25)


def servo() -> bs.CompiledModel:
    return load_file(SERVO).build(None, {})


def servo_phase_margin() -> float:
    """Analytic: |L(jw)| = 1 for L = 4 / (0.5 s^2 + s): 0.25 w^4 + w^2 - 16 = 0."""
    wc = math.sqrt(2.0 * (math.sqrt(17.0) - 1.0))
    return 180.0 - 90.0 - math.degrees(math.atan(0.5 * wc)), wc


def test_servo_loop_at_the_actuator_output():
    L = loop_transfer(servo(), "sat.y")
    ref = control.tf([4.0], [0.5, 1.0, 0.0])
    np.testing.assert_allclose(freq(L, W), freq(ref, W), rtol=1e-9, atol=0)
    # The same as a transfer function: the structurally connected part is 8 / (s^2 + 2 s).
    tf = control.ss2tf(connected_part(L))
    np.testing.assert_allclose(np.asarray(tf.num[0][0], float) / tf.den[0][0][0],
                               [0.0, 0.0, 8.0][-len(tf.num[0][0]):], atol=1e-9)
    np.testing.assert_allclose(np.asarray(tf.den[0][0], float) / tf.den[0][0][0],
                               [1.0, 2.0, 0.0], atol=1e-9)
    pm, wc = servo_phase_margin()
    m = loop_margins(L)
    assert m.phase_margin == pytest.approx(pm, abs=1e-6)
    assert round(m.phase_margin, 2) == 38.67
    assert m.w_gain == pytest.approx(wc, rel=1e-6)
    assert m.gain_margin == math.inf
    assert m.delay_margin == pytest.approx(math.radians(pm) / wc, rel=1e-6)


def test_servo_sensitivities_and_the_top_level_name():
    model = servo()
    assert bs.loop_transfer is loop_transfer
    L = freq(loop_transfer(model, "sat.y"), W)[0, 0]
    S = freq(sensitivity(model, "sat.y"), W)[0, 0]
    T = freq(complementary_sensitivity(model, "sat.y"), W)[0, 0]
    np.testing.assert_allclose(S, 1.0 / (1.0 + L), rtol=1e-9)
    np.testing.assert_allclose(T, L / (1.0 + L), rtol=1e-9)
    np.testing.assert_allclose(S + T, 1.0, atol=1e-12)


def test_servo_loop_at_other_points_is_the_same_loop():
    # Broken at the error signal or at the motor output the SISO loop is the same L.
    model = servo()
    ref = freq(loop_transfer(model, "sat.y"), W)
    for point in ("err.y", "motor.y", "kp.y"):
        np.testing.assert_allclose(freq(loop_transfer(model, point), W), ref, rtol=1e-9)


def test_servo_cli_prints_the_loop_and_margins(capsys, tmp_path):
    from blocksim.cli.main import main

    code = main(["linearize", str(SERVO), "--loop", "sat.y", "--margins"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "L(s) = (8) / (s^2 + 2 s)" in out
    assert "phase margin  38.6683 deg at 2.49924 rad/s" in out
    assert "gain margin   inf" in out and "delay margin" in out and "disk margin" in out


def test_cli_matrices_with_an_opening(capsys):
    from blocksim.cli.main import main

    code = main(["linearize", str(SERVO), "--inputs", "sat.y", "--outputs", "motor.y",
                 "--open", "err.y"])
    out = capsys.readouterr().out
    assert code == 0 and "(open: err.y)" in out
    # The loop is cut: only the motor's own poles (0, -2) and the logged integral's (0).
    poles = out.split("poles:")[1]
    assert "-2" in poles and "2.82843" not in poles


def test_cli_bode_figure(capsys, tmp_path):
    from blocksim.cli.main import main

    bode = tmp_path / "bode.png"
    assert main(["linearize", str(SERVO), "--loop", "sat.y", "--bode", str(bode)]) == 0
    assert f"Bode plot saved to {bode}" in capsys.readouterr().out
    assert bode.stat().st_size > 1000


def test_nyquist_figure(tmp_path):
    from blocksim.analysis.margins import nyquist_figure

    L = loop_transfer(servo(), "sat.y")
    out = nyquist_figure([L], tmp_path / "n.png", np.logspace(-2, 2, 100))
    assert out.stat().st_size > 1000


def test_singular_value_figure(tmp_path):
    from blocksim.analysis.margins import sigma_figure

    d, _, _ = mimo_pi_loop()
    L = loop_transfer(d.build(), "c.y")
    out = sigma_figure([L], tmp_path / "s.png", np.logspace(-2, 2, 100))
    assert out.stat().st_size > 1000


def test_cli_refuses_unknown_points_with_exit_2(capsys):
    from blocksim.cli.main import main

    assert main(["linearize", str(SERVO), "--loop", "sat.yy", "--margins"]) == 2
    err = capsys.readouterr().err
    assert "sat.yy" in err and "did you mean 'y'" in err and "Traceback" not in err
    assert main(["linearize", str(SERVO), "--loop", "sat.y", "--open", "kp.q"]) == 2


# -- python-control's own cases -----------------------------------------------------------------
def test_pvtol_nested_outer_loop_equals_python_control():
    """examples/pvtol-nested.py: L = Co Hi Po and its margins (``margin(L)`` there)."""
    d = pvtol_nested().build()
    L = loop_transfer(d, "co.y")
    ref = CO * HI * PO
    np.testing.assert_allclose(freq(L, W), freq(ref, W), rtol=1e-8)
    mine = np.array(control.stability_margins(L), dtype=float)
    theirs = np.array(control.stability_margins(ref), dtype=float)
    np.testing.assert_allclose(mine, theirs, rtol=1e-8)


def test_pvtol_nested_inner_loop_with_the_outer_loop_open():
    """The inner design loop Li = Pi Ci: broken at ci.y with co.y opened too."""
    d = pvtol_nested().build()
    Li = loop_transfer(d, "ci.y", openings=["co.y"])
    ref = PI * CI
    np.testing.assert_allclose(freq(Li, W), freq(ref, W), rtol=1e-8)
    np.testing.assert_allclose(np.array(control.stability_margins(Li), dtype=float),
                               np.array(control.stability_margins(ref), dtype=float), rtol=1e-8)
    # With the outer loop closed the loop at ci.y is another one (and still exact).
    Lc = loop_transfer(d, "ci.y")
    assert not np.allclose(freq(Lc, W), freq(ref, W), rtol=1e-3)
    # Si = feedback(1, Li) of the example, with the outer loop open.
    Si = sensitivity(d, "ci.y", openings=["co.y"])
    # |Si| falls to 1e-8 at low frequency, where 1 / (1 + Li) loses digits: absolute 1e-12.
    np.testing.assert_allclose(freq(Si, W), freq(control.feedback(1, ref), W), rtol=1e-8,
                               atol=1e-12)


def test_margin_test_fixture_loop():
    """margin_test.py's third-order-times-resonance loop, closed by unity feedback."""
    d = unity_loop(MARGIN_LOOP).build()
    L = loop_transfer(d, "k.y")
    np.testing.assert_allclose(freq(L, W), freq(MARGIN_LOOP, W), rtol=1e-8)
    mine = np.array(control.stability_margins(L), dtype=float)
    np.testing.assert_allclose(mine, np.array(control.stability_margins(MARGIN_LOOP),
                                              dtype=float), rtol=1e-8)
    np.testing.assert_allclose(mine, MARGIN_REF, rtol=1e-4, atol=1e-4)  # printed to 4 digits
    m = loop_margins(L)
    assert m.gain_margin == pytest.approx(mine[0], rel=1e-12)
    assert m.w_gain == pytest.approx(mine[4], rel=1e-12)


def test_interconnect_implicit_mimo_loop():
    """interconnect_test.py::test_interconnect_implicit with dim = 2: the loop at the plant
    input is C P, the closed loop feedback(P C, I); the 2 x 2 loop's disk margins equal
    python-control's on its own L."""
    d, P, Cs = mimo_pi_loop()
    model = d.build()
    L = loop_transfer(model, "c.y")
    assert (L.ninputs, L.noutputs) == (2, 2)
    np.testing.assert_allclose(freq(L, W), freq(Cs * P, W), rtol=1e-8, atol=1e-12)
    Lo = loop_transfer(model, "p.y")  # at the plant output: P C
    np.testing.assert_allclose(freq(Lo, W), freq(P * Cs, W), rtol=1e-8, atol=1e-12)
    T = bs.linearize(model, inputs=["r.y"], outputs=["p.y"])  # a perturbation of r.y
    np.testing.assert_allclose(freq(T, W), freq(control.feedback(P * Cs, np.eye(2)), W),
                               rtol=1e-8, atol=1e-12)
    w = np.logspace(-2, 2, 60)
    mine = loop_margins(L, omega=w)
    # The structured norm lies between the spectral radius and the largest singular value of
    # S - I/2, at every frequency; at the worst one it is attained by a unitary diagonal.
    resp = freq(L, w)
    rho, sig = [], []
    for i in range(w.size):
        Mi = np.linalg.inv(np.eye(2) + resp[:, :, i]) - 0.5 * np.eye(2)
        rho.append(max(abs(np.linalg.eigvals(Mi))))
        sig.append(np.linalg.norm(Mi, 2))
    assert 1 / max(sig) - 1e-9 <= mine.disk_margin <= 1 / max(rho) + 1e-9
    assert mine.inputs == 2 and 0 < mine.disk_phase_margin < 90
    # One channel at a time, the other closed: an element of the vector signal.
    L0 = loop_transfer(model, "c.y[0]")
    assert (L0.ninputs, L0.noutputs) == (1, 1)
    Sfull = control.feedback(np.eye(2), Cs * P)  # (I + L)^-1 at the plant input
    s0 = freq(Sfull, W)[0, 0]
    np.testing.assert_allclose(1.0 / (1.0 + freq(L0, W)[0, 0]), s0, rtol=1e-7)


def test_structured_norm_is_mu_for_two_loops():
    from blocksim.analysis.margins import disk_margins, structured_norm

    rng = np.random.default_rng(3)
    M = rng.normal(size=(2, 2)) + 1j * rng.normal(size=(2, 2))
    # mu of two complex scalar blocks: the largest spectral radius of M diag(1, e^{i th}).
    from scipy.optimize import minimize_scalar

    def rho(a: float) -> float:
        return -max(abs(np.linalg.eigvals(M @ np.diag([1.0, np.exp(1j * a)]))))

    th = np.linspace(0.0, 2 * np.pi, 721)
    a0 = th[int(np.argmin([rho(a) for a in th]))]
    lower = -minimize_scalar(rho, bounds=(a0 - 0.01, a0 + 0.01), method="bounded",
                             options={"xatol": 1e-12}).fun
    assert structured_norm(M) == pytest.approx(lower, rel=1e-7)
    assert structured_norm(M) < np.linalg.norm(M, 2)
    # Decoupled loops: the MIMO disk margin is the smaller of the two SISO ones.
    L1, L2 = control.tf([4.0], [0.5, 1.0, 0.0]), control.tf([2.0], [1.0, 3.0, 2.0, 0.0])
    L = control.ss(control.append(control.ss(L1), control.ss(L2)))
    w = np.logspace(-2, 2, 80)
    siso = min(control.disk_margins(L1, w)[0], control.disk_margins(L2, w)[0])
    assert disk_margins(L, w)[0] == pytest.approx(siso, rel=1e-7)


def test_loop_point_must_be_a_signal():
    with pytest.raises(bs.DiagramError, match="block input port"):
        loop_transfer(servo(), "motor.u")
    with pytest.raises(bs.DiagramError, match="unknown analysis point 'nope.y'"):
        loop_transfer(servo(), "nope.y")
