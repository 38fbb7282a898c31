"""``blocksim check`` loads neither python-control, matplotlib nor scipy's integrators.

Those imports were half of the 13.6 s ``check`` of the 2,000-block chain (an ``LTI`` built from
``num``/``den`` imported python-control, which imports matplotlib; the run settings imported
scipy.integrate). The timing itself is a benchmark (``bench/parts/check_time.py``); these
tests keep the laziness from silently regressing, and check that the LTI realisation made
without python-control is the one python-control gives.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest

from blocksim.errors import DiagramError
from blocksim.library.lti import LTI, control_realisation, tf_realisation

HEAVY = ("control", "matplotlib", "scipy.integrate")

DIAGRAM = """\
wires = ["c.y -> f.u", "f.y -> s.u1", "s.y -> i.u", "i.y -> s.u2", "i.y -> m.u"]

[diagram]
name = "lazy"

[blocks.c]
type = "Constant"
value = 1.0

[blocks.f]
type = "LTI"
num = [1.0]
den = [0.5, 1.0]

[blocks.s]
type = "Sum"
signs = "+-"

[blocks.i]
type = "Integrator"

[blocks.m]
type = "LTI"
A = [[-1.0]]
B = [[1.0]]
C = [[2.0]]

[solver]
method = "RK45"
t_end = 1.0
"""

PROBE = textwrap.dedent("""\
    import json, sys
    from blocksim.cli import main
    code = main(["check", sys.argv[1]])
    heavy = sorted(m for m in sys.modules
                   if m.split(".")[0] in ("control", "matplotlib")
                   or m == "scipy.integrate" or m.startswith("scipy.integrate."))
    print(json.dumps({"code": code, "heavy": heavy}))
""")


def loaded_by(args: list[str], cwd: Path) -> dict:
    proc = subprocess.run([sys.executable, "-c", PROBE, *args], cwd=cwd, capture_output=True,
                          text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_check_imports_no_control_matplotlib_or_scipy_integrate(tmp_path):
    (tmp_path / "lazy.toml").write_text(DIAGRAM)
    got = loaded_by(["lazy.toml"], tmp_path)
    assert got["code"] == 0
    assert got["heavy"] == [], f"blocksim check imported {got['heavy'][:5]}"


def test_analysis_names_are_the_functions_and_load_nothing_heavy():
    # Importing the submodule first used to leave blocksim.analysis.linearize the module.
    probe = ("import sys, json, blocksim.analysis.linearize, blocksim.analysis as a; "
             "from blocksim.analysis import linearize; "
             "heavy = [m for m in ('control', 'matplotlib', 'scipy.integrate', 'scipy.optimize')"
             " if m in sys.modules]; "
             "print(json.dumps([callable(a.linearize), a.linearize is linearize, "
             "type(linearize).__name__, heavy]))")
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout.strip().splitlines()[-1]) == [True, True, "function", []]


CASES = [([1.0], [1.0, 1.4, 1.0]), ([0.0, 1.0], [1.0, 1.4, 1.0]), ([2.0, 3.0], [0.0, 4.0, 5.0]),
         ([0.0, 0.0], [1.0, 2.0]), ([3.0], [2.0]), ([1.0, 2.0, 3.0], [4.0, 5.0, 6.0]),
         ([1e-15, 1.0, 2.0], [1.0, 3.0, 2.0]), ([5.0], [1.0, 0.0, 0.0, 0.0]),
         ([1.0, 2.0], [1.0, 2.0, 3.0, 4.0, 5.0])]


@pytest.mark.parametrize(("num", "den"), CASES)
def test_the_realisation_is_the_one_python_control_gives(num, den):
    import control

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # scipy's "badly conditioned" for a tiny lead
        ref = control_realisation(control.tf(num, den))
    got = tf_realisation(num, den)
    for a, b in zip(ref, got, strict=True):
        assert a.shape == b.shape and np.array_equal(a, b)


def test_random_transfer_functions_realise_as_python_control_does():
    import control

    rng = np.random.default_rng(12)
    for _ in range(60):
        k = int(rng.integers(1, 6))
        num, den = rng.normal(size=int(rng.integers(1, k + 1))), rng.normal(size=k)
        if rng.random() < 0.3:
            num[0] = 0.0
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ref = control_realisation(control.tf(num, den))
        for a, b in zip(ref, tf_realisation(num, den), strict=True):
            assert a.shape == b.shape and np.array_equal(a, b), (num, den)


def test_bad_transfer_functions_are_refused_by_name():
    with pytest.raises(DiagramError, match="improper"):
        LTI(num=[1.0, 2.0, 3.0], den=[1.0, 1.0])
    with pytest.raises(DiagramError, match="den must have a nonzero coefficient"):
        LTI(num=[1.0], den=[0.0, 0.0])
    with pytest.raises(DiagramError, match="square"):
        LTI(A=[[1.0, 2.0]], B=[1.0], C=[1.0, 1.0])


def test_a_control_system_still_builds_the_same_block():
    import control

    a = LTI(control.tf([1.0, 2.0], [1.0, 3.0, 2.0]), n_derivatives=0)
    b = LTI(num=[1.0, 2.0], den=[1.0, 3.0, 2.0])
    assert np.array_equal(a.params["A"], b.params["A"])
    assert np.array_equal(a.params["C"], b.params["C"])
    assert a.config()["A"] == b.config()["A"]
