"""Tests of the pure-numpy AHV model's parameters (layout, values, files, perturbations,
bad values), derived outputs and input checks, and of its generated module (current, no
sympy at run time). Dynamics, Lie derivatives, trim and compiled kernels: test_model.py.
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ahv_blocks import model as am
from ahv_blocks.model import (
    N_PARAMS,
    PARAM_NAMES,
    UNCERTAIN_INDEX,
    UNCERTAIN_MASK,
    UNCERTAIN_PARAMS,
    AHVParams,
    channel_map,
    derivatives,
    derived_outputs,
    perturb_vector,
    trim,
)

REPO = Path(__file__).resolve().parents[2]
GENERATED = REPO / "ahv_blocks" / "_model_generated.py"
V_TRIM, H_TRIM = 4590.0, 33528.0


def test_shape_errors_are_clear():
    p = AHVParams.paper()
    with pytest.raises(ValueError, match=r"x must have shape \(7,\)"):
        derivatives(np.zeros(6), np.zeros(2), p)
    with pytest.raises(ValueError, match=r"u must have shape \(2,\)"):
        derivatives(np.ones(7), np.zeros(3), p)
    with pytest.raises(ValueError, match=r"p must have shape \(26,\)"):
        channel_map(np.ones(7), np.ones(5))
    with pytest.raises(ValueError, match="do not broadcast"):
        channel_map(np.ones((3, 7)), np.ones((4, N_PARAMS)))


def test_derived_outputs():
    p = AHVParams.paper()
    tr = trim(p, V=V_TRIM, h=H_TRIM)
    d = dict(zip(am.DERIVED_NAMES, derived_outputs(tr.x, p, tr.u), strict=True))
    assert d["rho"] == p.rho0  # h = h0
    assert d["qbar"] == pytest.approx(0.5 * p.rho0 * V_TRIM**2, rel=1e-15)
    assert d["T"] * math.cos(tr.alpha) == pytest.approx(d["D"], rel=1e-12)  # V' = 0, gamma = 0
    assert abs(d["M"]) < 1e-6  # q' = 0
    assert d["a_sound"] == pytest.approx(305.63, abs=0.01)  # US76 at 33.528 km
    assert d["Mach"] == pytest.approx(15.02, abs=0.01)
    assert math.isnan(derived_outputs(tr.x, p)[5])  # M needs the elevator
    assert am.speed_of_sound(0.0) == pytest.approx(340.294, abs=1e-3)  # US76 sea level


# ---------------------------------------------------------------------------------------------
# Parameters
# ---------------------------------------------------------------------------------------------


def test_parameter_layout():
    assert PARAM_NAMES[:17] == UNCERTAIN_PARAMS == (
        "m", "s", "cbar", "ce", "Iyy", "CL_a", "CD_a2", "CD_a", "CD_0", "CT_b", "CT_0",
        "CM_a2", "CM_a", "CM_0", "CMq_a2", "CMq_a", "CMq_0",
    )  # fmt: skip
    assert set(PARAM_NAMES) >= {"mu", "R_E", "rho0", "h0", "hs", "zeta", "wn"}
    assert len(PARAM_NAMES) == N_PARAMS == 26 == len(set(PARAM_NAMES))
    assert UNCERTAIN_INDEX.tolist() == list(range(17))
    assert UNCERTAIN_MASK.sum() == 17 and not UNCERTAIN_MASK.flags.writeable
    assert am.uncertain_mask().tolist() == UNCERTAIN_MASK.tolist()
    assert am.available_parameter_sets() == ("classic", "paper")


def test_parameter_values():
    p = AHVParams.paper()
    assert (p.m, p.Iyy, p.s, p.cbar, p.ce) == (50200.0, 8466900.0, 369.0, 28.0, 0.0292)
    assert (p.CT_b, p.CT_0, p.CT_b_hi, p.CT_0_hi) == (0.02576, 0.0, 0.00336, 0.0224)
    assert (p.CMq_a2, p.CMq_a, p.CMq_0) == (-6.796, 0.3015, -0.2289)
    assert (p.zeta, p.wn, p.h0) == (0.7, 5.0, 33528.0)
    c = AHVParams.classic()
    slug, ft = 0.45359237 * 9.80665 / 0.3048, 0.3048
    assert c.m == pytest.approx(9375 * slug, rel=1e-11)
    assert c.Iyy == pytest.approx(7e6 * slug * ft**2, rel=1e-11)
    assert c.s == pytest.approx(3603 * ft**2, rel=1e-12)
    assert c.cbar == pytest.approx(80 * ft, rel=1e-12)
    assert c.mu == pytest.approx(1.39e16 * ft**3, rel=1e-12)
    assert math.isclose(c.R_E, 20903500 * ft, rel_tol=1e-12)
    assert c.rho0 == pytest.approx(0.24325e-4 * slug / ft**3, rel=1e-11) == p.rho0
    assert c.hs == pytest.approx(24000 * ft, rel=1e-12) == p.hs
    # thrust fit is continuous at beta = 1 (only the slope changes)
    assert p.CT_b + p.CT_0 == pytest.approx(p.CT_0_hi + p.CT_b_hi, rel=1e-12)


def test_vector_round_trip():
    p = AHVParams.classic()
    v = p.to_vector()
    assert v.dtype == np.float64 and v.shape == (N_PARAMS,)
    assert AHVParams.from_vector(v) == p
    assert AHVParams.from_mapping(p.to_dict()) == p
    assert AHVParams.named("classic") is AHVParams.classic()  # cached, immutable
    with pytest.raises(ValueError, match="shape"):
        AHVParams.from_vector(v[:-1])


def test_perturbed_semantics():
    p = AHVParams.paper()
    q = p.perturbed(0.1)
    for name in PARAM_NAMES:
        expected = getattr(p, name) * (1.1 if name in UNCERTAIN_PARAMS else 1.0)
        assert getattr(q, name) == expected, name
    r = p.perturbed({"m": -0.15, "CL_a": 0.05})
    assert r.m == p.m * 0.85 and r.CL_a == p.CL_a * 1.05 and r.Iyy == p.Iyy
    assert np.array_equal(q.to_vector(), perturb_vector(p.to_vector(), 0.1))
    batch = perturb_vector(np.tile(p.to_vector(), (3, 1)), np.array([[0.0], [0.1], [-0.1]]))
    assert np.array_equal(batch[1], q.to_vector()) and np.array_equal(batch[0], p.to_vector())
    assert p.perturbed(0.0) == p
    with pytest.raises(ValueError, match=r"unknown AHV parameter 'mass'; did you mean 'm'\?"):
        p.perturbed({"mass": 0.1})
    with pytest.raises(ValueError, match="did you mean 'CL_a'"):
        p.perturbed({"CLa": 0.1})


def test_bad_parameters():
    p = AHVParams.paper()
    with pytest.raises(ValueError, match=r"\bm = -50200\.0 must be > 0"):
        p.replace(m=-50200.0)
    with pytest.raises(ValueError, match=r"\bIyy\b"):
        p.replace(Iyy=0.0)
    with pytest.raises(ValueError, match=r"\bhs = nan is not finite"):
        p.replace(hs=float("nan"))
    for name in ("s", "cbar", "rho0", "wn", "zeta", "R_E", "mu"):
        with pytest.raises(ValueError, match=rf"\b{name} = "):
            p.replace(**{name: -1.0})
    with pytest.raises(ValueError, match="real number"):
        p.replace(m="heavy")
    with pytest.raises(ValueError, match="must be > 0"):
        p.perturbed({"m": -1.0})
    with pytest.raises(ValueError, match="did you mean 'Iyy'"):
        p.replace(Iyyy=1.0)
    with pytest.raises(ValueError, match="did you mean 'paper'"):
        AHVParams.named("papr")
    vec = p.to_vector()
    vec[0] = -1.0
    with pytest.raises(ValueError, match=r"\bm = -1\.0"):
        AHVParams.from_vector(vec)


def test_parameter_files(tmp_path):
    base = tmp_path / "heavy.toml"
    base.write_text('name = "heavy"\nbase = "paper"\n[params]\nm = 60000.0\n')
    heavy = AHVParams.from_file(base)
    assert heavy.m == 60000.0 and heavy.replace(m=50200.0) == AHVParams.paper()
    chained = tmp_path / "chained.toml"
    chained.write_text('base = "heavy.toml"\n[params]\nIyy = 9e6\n')
    assert AHVParams.from_file(chained).m == 60000.0
    bad = tmp_path / "bad.toml"
    bad.write_text('base = "paper"\n[params]\nmasss = 1.0\n')
    with pytest.raises(ValueError, match=r"'masss'; did you mean 'm'\?"):
        AHVParams.from_file(bad)
    partial = tmp_path / "partial.toml"
    partial.write_text("[params]\nm = 1.0\n")
    with pytest.raises(ValueError, match="missing AHV parameters: s, cbar"):
        AHVParams.from_file(partial)
    negative = tmp_path / "negative.toml"
    negative.write_text('base = "classic"\n[params]\nm = -3.0\n')
    with pytest.raises(ValueError, match=r"negative\.toml.*\bm = -3\.0"):
        AHVParams.from_file(negative)
    with pytest.raises(ValueError, match="not found"):
        AHVParams.from_file(tmp_path / "nope.toml")


# ---------------------------------------------------------------------------------------------
# Generated code: regeneration, no sympy at run time, numba
# ---------------------------------------------------------------------------------------------


def test_generated_module_is_current(tmp_path):
    sympy = pytest.importorskip("sympy")
    committed = GENERATED.read_text()
    version = re.search(r"\(sympy ([^)]+)\)", committed.splitlines()[0]).group(1)
    if version != sympy.__version__:
        pytest.skip(f"committed file made with sympy {version}, installed {sympy.__version__}")
    from ahv_blocks.codegen import generate_model

    out = tmp_path / "regenerated.py"
    assert generate_model.main(["--output", str(out)]) == 0
    assert out.read_text() == committed
    assert generate_model.main(["--check", "--output", str(GENERATED)]) == 0


def test_model_does_not_import_sympy():
    code = "import sys, ahv_blocks.model; print('sympy' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "False"
